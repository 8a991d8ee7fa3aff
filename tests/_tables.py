"""Shared fixtures for the runtime/baseline tests: small h3 tables built and written by the
project's own producers (dfdcal.table.build, dfdcal.io.table) and simulated image pairs."""

from __future__ import annotations

import functools

import numpy as np

import dfdcal.table.build as h3
import dfdcal.simulate as simulate
import dfdcal.io.table as tableio
from dfdcal.optics.lens import ThinLens
from dfdcal.optics.camera import REFERENCE_CAMERA

LENS = ThinLens(REFERENCE_CAMERA, sigma_px=0.5)
#: A short range near focus keeps kernels (and tests) small: R1 2.9-6.1 px, R2 4.4-9.4 px.
NEAR, FAR = 0.90, 0.95
ENTRIES = 16
WINDOW = 41


@functools.lru_cache(maxsize=None)
def table_object(entries: int = ENTRIES):
    return h3.build_table(LENS, NEAR, FAR, entries=entries)


def write(path, entries: int = ENTRIES):
    tableio.write_table(path, table_object(entries))
    return path


def slanted_pair(shape=(80, 200), left=0.945, right=0.905, seed=0, vignetting=0.1):
    """(image1, image2, true depth) of a textured plane receding across the image,
    averaged noisy frames (simulate.Sensor defaults) with aperture-dependent vignetting."""
    depth = simulate.slanted_plane_depth(shape, left, right)
    tex = simulate.text_texture(shape, seed=seed, letter_px=20)
    i1, i2 = simulate.simulate_pair(tex, depth, LENS, simulate.Sensor(),
                                    np.random.default_rng(seed), n_frames=4, vignetting=vignetting)
    return i1, i2, depth


def plane_pair(depth_m, shape=(72, 72), seed=0):
    """Noise-free fronto-parallel textured plane at depth_m."""
    depth = np.full(shape, float(depth_m))
    tex = simulate.text_texture(shape, seed=seed, letter_px=20)
    f1, f2 = REFERENCE_CAMERA.f_numbers
    return (simulate.render_scene(tex, depth, LENS, f1),
            (f1 / f2) ** 2 * simulate.render_scene(tex, depth, LENS, f2))
