"""The MAP-only `--model auto` fit of every generating family, shared by the fit tests."""

import pytest
from _fit_sets import CASES, small_set

from dfdcal.fit.run import fit_measurements


@pytest.fixture(scope="session", params=list(CASES))
def auto_fit(request):
    lens, nominal = CASES[request.param]
    out = fit_measurements(small_set(lens, nominal), model="auto", n_steps=0)
    return request.param, lens, nominal, out
