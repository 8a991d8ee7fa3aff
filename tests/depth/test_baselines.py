"""Constrained inverse filtering, eq. (41)-(62) (dfdcal.depth.baselines)."""

import numpy as np
import pytest

import dfdcal.depth.baselines as baselines
import dfdcal.depth.runtime as runtime
import _tables as T


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    return runtime.load_table(T.write(tmp_path_factory.mktemp("t") / "table.h5"))


def _spectra(n=16, P=3, seed=0):
    rng = np.random.default_rng(seed)
    I1 = rng.normal(size=(P, n, n)) + 1j * rng.normal(size=(P, n, n))
    f = np.fft.fftfreq(n)
    rho2 = f[None, :] ** 2 + f[:, None] ** 2
    mask = np.broadcast_to(rho2 <= 0.3**2, (P, n, n)).copy()
    return I1, rho2, mask


@pytest.mark.parametrize("lam", [0.01, 1.0, 100.0])
def test_exact_quadratic_ratio_is_recovered(lam):
    """I2 = I1 (a rho^2 + b): the data and the quadratic agree, so any lambda returns (a, b)."""
    I1, rho2, mask = _spectra()
    I2 = I1 * (-30.0 * rho2 + 2.4)
    a, b = baselines.quadratic_fit(I1, I2, rho2, mask, lam)
    np.testing.assert_allclose(a, -30.0, rtol=1e-9)
    np.testing.assert_allclose(b, 2.4, rtol=1e-9)


def test_woodbury_equals_dense_eq51_eq52():
    """The closed form equals eq. (51)-(52) with the dense matrices [C] = I - Q (Q'Q)^-1 Q'."""
    I1, rho2, mask = _spectra(n=8, P=2, seed=1)
    rng = np.random.default_rng(2)
    I2 = I1 * (1 - 20 * rho2) + 0.3 * (rng.normal(size=I1.shape) + 1j * rng.normal(size=I1.shape))
    a, b = baselines.quadratic_fit(I1, I2, rho2, mask, 0.7)
    for p in range(2):
        sel = mask[p]
        Q = np.stack([rho2[sel], np.ones(sel.sum())], axis=1)
        C = np.eye(len(Q)) - Q @ np.linalg.inv(Q.T @ Q) @ Q.T          # eq. (50)
        Id = np.diag(I1[p][sel])
        lam = 0.7 * np.mean(np.abs(I1[p][sel]) ** 2)
        H3 = np.linalg.solve(Id.conj().T @ Id + lam * C.T @ C, Id.conj().T @ I2[p][sel])  # (51)
        A = np.linalg.inv(Q.T @ Q) @ Q.T @ H3                         # eq. (52)
        assert a[p] == pytest.approx(A[0].real, rel=1e-9)
        assert b[p] == pytest.approx(A[1].real, rel=1e-9)


def test_eq62_inverts_eq7(table):
    """R2 from eq. (7) at a depth, put through eq. (62), gives the depth back."""
    d = np.array([0.9, 0.92, 0.95])
    r2 = np.array([baselines._blur2_px(table, x) for x in d])
    np.testing.assert_allclose(baselines._distance(table, r2), d, rtol=1e-12)


def test_plane_depth_roughly_right_and_gain_invariant(table):
    """Noise-free plane: the baseline is a coarse estimator (the paper: 6.8 % of distance);
    the median is within 10 %. Scaling image 2 changes nothing (zero crossing of eq. 60)."""
    i1, i2 = T.plane_pair(0.92, shape=(96, 96))
    r = baselines.inverse_filter_depth(table, i1, i2, window=48)
    assert r.depth.shape == i1.shape
    assert np.nanmedian(r.depth) == pytest.approx(0.92, rel=0.10)
    r2 = baselines.inverse_filter_depth(table, i1, 2.4 * i2, window=48)
    np.testing.assert_allclose(r.depth, r2.depth, rtol=1e-9, equal_nan=True)


def test_table_method_beats_the_baseline(table):
    i1, i2, truth = T.slanted_pair(shape=(96, 200))
    base = baselines.inverse_filter_depth(table, i1, i2, window=48)
    ours = runtime.estimate_depth(table, i1, i2, window=T.WINDOW)

    def rms(r):
        ok = np.isfinite(r.depth)
        return np.sqrt(np.mean(((r.depth[ok] - truth[ok]) / truth[ok]) ** 2))

    assert rms(ours) < 0.5 * rms(base)


def test_flat_images_give_no_depth(table):
    z = np.zeros((80, 80))
    with np.errstate(all="raise"):
        r = baselines.inverse_filter_depth(table, z, z, window=48)
    assert np.all(np.isnan(r.depth)) and np.all(r.confidence == 0)


def test_bad_inputs(table):
    i1, i2 = T.plane_pair(0.92, shape=(40, 40))
    with pytest.raises(ValueError, match="same size"):
        baselines.inverse_filter_depth(table, i1, i2[:, 1:])
    with pytest.raises(ValueError, match="window"):
        baselines.inverse_filter_depth(table, i1, i2, window=64)
