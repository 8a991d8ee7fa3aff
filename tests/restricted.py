"""Restricted convolution (eq. 17): the kernel's borders never leave the local region.

For a region i1 of length N and a kernel of length k, the restricted ("valid")
convolution has N - k + 1 samples. Written as a matrix product (eq. 63),
[i1_T] h3 = i2, with one row per output sample holding i1 reversed (eq. 65); in the
noise-free case h3 follows exactly from eq. (64), as in the paper's example (eq. 65-68).
"""

from __future__ import annotations

import numpy as np


def restricted_matrix(i1: np.ndarray, k: int) -> np.ndarray:
    """The (N - k + 1) x k Toeplitz matrix [i1_T] of eq. (63)/(65) for a 1-D region."""
    i1 = np.asarray(i1, dtype=float)
    n_out = i1.size - k + 1
    if n_out < 1:
        raise ValueError(f"region of {i1.size} samples is shorter than the kernel ({k})")
    rows = np.arange(n_out)[:, None] + (k - 1) - np.arange(k)[None, :]
    return i1[rows]


def restricted_convolve(i1: np.ndarray, h: np.ndarray) -> np.ndarray:
    """i1 [conv] h, eq. (17)/(19): convolution restricted to full overlap."""
    return restricted_matrix(i1, len(h)) @ np.asarray(h, dtype=float)


def solve_noise_free(i1: np.ndarray, i2: np.ndarray, k: int) -> np.ndarray:
    """h3 = [i1_T]^-1 i2, eq. (64) (least squares when the system is overdetermined)."""
    return np.linalg.lstsq(restricted_matrix(i1, k), np.asarray(i2, dtype=float), rcond=None)[0]
