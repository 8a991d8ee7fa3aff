"""Test fixtures for the depth runtime: small h3 tables written per docs/table-format.md
and textured scenes rendered with the true PSFs.

h1/h2 are ThinLens PSF kernels; h3 is a regularized spatial least-squares solution of
h1 (x) h3 = h2 on a k x k support (eq. 78-81 in 2-D, Tikhonov on the Laplacian).
"""

from __future__ import annotations

import datetime

import h5py
import numpy as np
from scipy.signal import fftconvolve

from dfdcal.lens import ThinLens
from dfdcal.optics import REFERENCE_CAMERA, inverse_spaced
from dfdcal.runtime import FORMAT, table_id

LENS = ThinLens(REFERENCE_CAMERA, sigma_px=0.5)
#: A short range near focus keeps kernels (and tests) small: R1 2.9-6.1 px, R2 4.4-9.4 px.
NEAR, FAR = 0.90, 0.95


def conv_matrix(h1: np.ndarray, k: int) -> np.ndarray:
    """Matrix of h3 (k x k, raveled) -> full convolution h1 (x) h3."""
    m = h1.shape[0]
    s = m + k - 1
    A = np.zeros((s, s, k, k))
    for u in range(k):
        for v in range(k):
            A[u:u + m, v:v + m, u, v] = h1
    return A.reshape(s * s, k * k)


def solve_h3(h1: np.ndarray, h2: np.ndarray, k: int, lam: float = 1e-3) -> np.ndarray:
    A = conv_matrix(h1, k)
    pad = (k - 1) // 2
    b = np.pad(h2, pad).ravel()
    L = np.zeros((k, k, k, k))
    for u in range(k):
        for v in range(k):
            L[u, v, u, v] = -4
            for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                if 0 <= u + du < k and 0 <= v + dv < k:
                    L[u, v, u + du, v + dv] = 1
    L = L.reshape(k * k, k * k)
    AtA = A.T @ A
    scale = np.trace(AtA) / np.trace(L.T @ L)
    h3 = np.linalg.solve(AtA + lam * scale * L.T @ L, A.T @ b).reshape(k, k)
    return h3 / h3.sum()


def build_kernels(lens=LENS, near=NEAR, far=FAR, entries=16, k=15, m=25):
    depths = np.sort(inverse_spaced(near, far, entries))
    f1, f2 = lens.camera.f_numbers
    h1s, h2s, h3s = [], [], []
    for d in depths:
        h1 = lens.psf(d, f1).kernel(m)
        h2 = lens.psf(d, f2).kernel(m)
        h1, h2 = h1 / h1.sum(), h2 / h2.sum()
        h1s.append(h1)
        h2s.append(h2)
        h3s.append(solve_h3(h1, h2, k))
    return depths, np.array(h3s), np.array(h1s), np.array(h2s)


def write_table(path, depths, h3, h1, h2, camera=REFERENCE_CAMERA, **overrides):
    """Write a table following the spec; ``overrides`` replace root attributes."""
    h3, h1, h2 = (np.asarray(a, np.float32) for a in (h3, h1, h2))
    depths = np.asarray(depths, np.float64)
    kw = dict(compression="gzip", shuffle=True, fletcher32=True)
    with h5py.File(path, "w") as f:
        attrs = {"format": FORMAT, "format_version": "1.0", "dfdcal_version": "test",
                 "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                 "table_id": table_id(depths, h3, h1, h2), "source_sha256": "0" * 64}
        attrs.update(overrides)
        f.attrs.update(attrs)
        f.create_dataset("depth_m", data=depths, **kw)
        f.create_dataset("h3", data=h3, **kw)
        f.create_dataset("h1", data=h1, **kw)
        f.create_dataset("h2", data=h2, **kw)
        f.create_dataset("h3_profile", data=h3.sum(axis=1), **kw)
        f.create_dataset("residual", data=np.zeros(len(depths), np.float32), **kw)
        g = f.create_group("camera")
        g.attrs.update({"focal_length_m": camera.focal_length_m,
                        "focus_distance_m": camera.focus_distance_m,
                        "pixel_pitch_m": camera.pixel_pitch_m,
                        "f_number_1": camera.f_numbers[0], "f_number_2": camera.f_numbers[1]})
        f.create_group("regularization").attrs.update({"lambda_smooth": 1e-3, "kernel_size": h3.shape[-1]})
        f.create_group("provenance").attrs.update({"family": "pillbox-gauss", "command_line": ""})
    return path


def texture(shape, seed=0):
    """Random texture with features of a few pixels, values in [0.1, 0.9]."""
    rng = np.random.default_rng(seed)
    t = fftconvolve(rng.random((shape[0] + 8, shape[1] + 8)), np.ones((3, 3)) / 9, mode="valid")
    t = t[:shape[0], :shape[1]]
    return 0.1 + 0.8 * (t - t.min()) / (t.max() - t.min())


def render_plane(tex, depth_m, lens=LENS, f_number=2.0, m=31):
    """Fronto-parallel plane at depth_m: the texture convolved with the PSF ('same', reflect)."""
    h = lens.psf(depth_m, f_number).kernel(m)
    h /= h.sum()
    p = m // 2
    return fftconvolve(np.pad(tex, p, mode="reflect"), h, mode="valid")
