"""The trade-offs of eq. (81): the explicit weights and the solver that applies them.

``Regularization`` holds the explicit weights lambda_smooth (smoothness, [C_C] of eq. 80),
lambda_tail (tail weight, [T_D]), the tail power and the solver (dfdcal.table.solvers).
Section I-B-3 of the paper leaves them to the user; the defaults were chosen by the
runtime's depth error on simulated slanted scenes, not by the eq.-(82) residual
(benchmarks/h3_regularization.py, docs/h3-regularization.md).

Their automatic choice by the L-curve is :mod:`dfdcal.table.lcurve`.
"""

from __future__ import annotations

from dataclasses import dataclass

#: "lift": 1-D solve + inverse-Abel lift; "radial": 2-D solve over circularly symmetric
#: kernels; "2d": 2-D solve over all k^2 pixels (dfdcal.table.solvers).
SOLVERS = ("lift", "radial", "2d")
#: Chosen by the depth error on a simulated slanted scene (docs/h3-regularization.md).
DEFAULT_SOLVER = "radial"

#: Defaults chosen by the depth error on a simulated slanted scene, not by the residual
#: (benchmarks/h3_regularization.py, docs/h3-regularization.md).
DEFAULT_LAMBDA_SMOOTH = 1e-3
DEFAULT_LAMBDA_TAIL = 1e-2
DEFAULT_TAIL_POWER = 2.0

@dataclass(frozen=True)
class Regularization:
    """The explicit trade-offs of eq. (81) (section I-B-3: they stay the user's choice).

    ``method`` names the solver (one of ``SOLVERS``; the table's /regularization ``method``)."""

    lambda_smooth: float = DEFAULT_LAMBDA_SMOOTH
    lambda_tail: float = DEFAULT_LAMBDA_TAIL
    tail_power: float = DEFAULT_TAIL_POWER
    method: str = DEFAULT_SOLVER

    def __post_init__(self):
        if not (self.lambda_smooth >= 0 and self.lambda_tail >= 0):
            raise ValueError(f"lambdas must be >= 0, got {self.lambda_smooth}, {self.lambda_tail}")
        if not self.tail_power > 0:
            raise ValueError(f"tail_power must be positive, got {self.tail_power}")
        if self.method not in SOLVERS:
            raise ValueError(f"method must be one of {', '.join(SOLVERS)}, got {self.method!r}")

    def attrs(self) -> dict:
        """What the table's /regularization group records (docs/table-format.md)."""
        return {"lambda_smooth": float(self.lambda_smooth), "lambda_tail": float(self.lambda_tail),
                "tail_power": float(self.tail_power), "method": self.method,
                "smooth_operator": ("circulant second difference [1, -2, 1]" if self.method == "lift"
                                    else "circulant 2-D Laplacian (5-point) on the k x k kernel"),
                "tail_operator": f"diagonal w(r) = (r / c)^{self.tail_power:g}, c = k // 2",
                "lambda_scaling": "relative: l = lambda * tr(A'A) / tr(B'B) for B = C, T"}
