"""Model choice between the fitted families: BIC at the MAP, WAIC from the posterior.

The paper asks that depth from defocus not hinge on one defocus-operator model (Ens &
Lawrence 1993, sec. I-B-2); `dfdcal fit --model auto` fits every parametric family and keeps
the lowest BIC = k ln N - 2 ln L_max (Schwarz 1978), N the number of LSF samples. For the
chosen family WAIC (Watanabe 2010; Gelman, Hwang & Vehtari 2014) is reported as well.
"""

from __future__ import annotations

import math

import numpy as np

from dfdcal.fit.likelihood import Likelihood
from dfdcal.fit.optimize import MapResult

#: Posterior draws WAIC is computed from (a random subset: each draw costs one model
#: evaluation over every sample).
WAIC_DRAWS = 200


def bic(k: int, n: int, log_like: float) -> float:
    """Bayesian information criterion k ln N - 2 ln L_max (Schwarz 1978)."""
    return k * math.log(n) - 2.0 * log_like


def waic(lik: Likelihood, samples, max_samples=WAIC_DRAWS, seed=0) -> float:
    """WAIC = -2 (lppd - p_waic) from posterior samples (Watanabe; Gelman et al. 2014)."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(samples), size=min(max_samples, len(samples)), replace=False)
    ll = lik.pointwise_log_like(samples[idx, :-1], samples[idx, -1])
    top = ll.max(axis=0)
    lppd = np.sum(top + np.log(np.mean(np.exp(ll - top), axis=0)))
    return float(-2.0 * (lppd - np.sum(np.var(ll, axis=0, ddof=1))))


def compare(fits: dict[str, tuple[Likelihood, MapResult]]) -> tuple[list[dict], str]:
    """One comparison row per family (k counts the noise scale; WAIC left NaN) and the family
    of lowest BIC."""
    n = next(iter(fits.values()))[0].n_points
    rows = []
    for name, (_, mp) in fits.items():
        k = len(mp.theta) + 1
        rows.append({"family": name, "n_params": k, "log_likelihood": mp.log_like,
                     "bic": bic(k, n, mp.log_like), "waic": np.nan})
    best_bic = min(r["bic"] for r in rows)
    for r in rows:
        r["delta_bic"] = r["bic"] - best_bic
    return rows, min(rows, key=lambda r: r["bic"])["family"]


def describe(rows: list[dict]) -> list[str]:
    """One report line per comparison row."""
    return [f"{r['family']:>14}: ln L = {r['log_likelihood']:.1f}, k = {r['n_params']}, "
            f"BIC = {r['bic']:.1f} (dBIC {r['delta_bic']:+.1f})" for r in rows]
