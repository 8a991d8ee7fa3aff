"""The trade-offs of eq. (81) and the L-curve choice of lambda_smooth."""

import numpy as np
import pytest

from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE
from dfdcal.optics.lens import ThinLens
from dfdcal.table.build import depth_grid
from dfdcal.table.lcurve import choose_lambda_lcurve
from dfdcal.table.regularization import DEFAULT_SOLVER, SOLVERS, Regularization

LENS = ThinLens(REFERENCE_CAMERA, 0.5)
NEAR, FAR = REFERENCE_RANGE


def test_auto_lambda_picks_an_interior_lcurve_corner_and_says_why():
    choice = choose_lambda_lcurve(LENS, depth_grid(NEAR, FAR, 8, "inverse"), 21,
                                  grid=np.logspace(-5, 1, 13), n_probe=3)
    assert choice.grid[0] < choice.lambda_smooth < choice.grid[-1]
    text = choice.explain()
    assert f"{choice.lambda_smooth:.3g}" in text and "L-curve" in text


@pytest.mark.parametrize("kwargs, match", [({"lambda_smooth": -1.0}, "lambdas must be >= 0"),
                                           ({"lambda_tail": -1e-3}, "lambdas must be >= 0"),
                                           ({"tail_power": 0.0}, "tail_power must be positive"),
                                           ({"method": "fft"}, "method must be one of")])
def test_invalid_trade_offs_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Regularization(**kwargs)


def test_the_recorded_attributes_name_the_solver_and_its_operators():
    assert Regularization().method == DEFAULT_SOLVER in SOLVERS
    lift, radial = Regularization(method="lift").attrs(), Regularization(method="radial").attrs()
    assert "second difference" in lift["smooth_operator"] and "2-D" in radial["smooth_operator"]
    assert radial["tail_operator"] == "diagonal w(r) = (r / c)^2, c = k // 2"
