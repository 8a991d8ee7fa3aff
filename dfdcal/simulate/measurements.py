"""Synthetic measurement sets: the LSFs of a known lens plus noise of known lsf_sigma.

What `dfdcal measure` would report for a perfect slanted-edge measurement of ``lens`` at each
(distance, f-number), without rendering images: the tests and benchmarks/fit_coverage.py fit
these to check that `dfdcal fit` recovers the lens and that its credible intervals cover.
"""

from __future__ import annotations

import numpy as np

from dfdcal.io.measurements import CaptureMeasurement, EdgeMeasurement, MeasurementSet
from dfdcal.optics.camera import Camera

#: LSF sample spacing (px): the 4x supersampled bins of `dfdcal measure`.
SAMPLE_PX = 0.25
#: Half-width of the sampled strip: this many blur radii plus STRIP_MARGIN_PX.
STRIP_RADII = 2.5
STRIP_MARGIN_PX = 6.0
#: Edge-normal angles (degrees) of the near-vertical and near-horizontal edges, and the sd of
#: their random tilt.
VERTICAL_DEG, HORIZONTAL_DEG, ANGLE_SD_DEG = 5.0, 95.0, 1.0


def simulate_measurements(lens, distances_m, nominal: Camera | None = None, edges_per_capture=8,
                          noise=0.002, shift_sd_px=0.03, seed=0) -> MeasurementSet:
    """A MeasurementSet whose LSFs come straight from ``lens`` (lens.psf(d, f).lsf(x, angle))
    plus Gaussian noise of known lsf_sigma: noise * sqrt(0.5 + ESF), larger on the bright
    side as for photon noise. Half the edges are near-vertical (normal ~5 deg), half
    near-horizontal (~95 deg); each has a random centre offset of sd ``shift_sd_px``.
    ``nominal`` is the camera written to the set (default: the lens's own camera)."""
    rng = np.random.default_rng(seed)
    cam = lens.camera
    nominal = nominal or cam
    ms = MeasurementSet(camera=nominal, chart_id="synthetic")
    for fi, f in enumerate(cam.f_numbers):
        for d in distances_m:
            R = abs(float(cam.blur_radius_px(d, f)))
            half = np.ceil(STRIP_RADII * R + STRIP_MARGIN_PX)
            x = np.arange(-half, half + SAMPLE_PX / 2, SAMPLE_PX)
            psf = lens.psf(d, f)
            cap = CaptureMeasurement(f"d{d:.4f}_f{nominal.f_numbers[fi]:g}", float(d),
                                     float(nominal.f_numbers[fi]), n_frames=4, images=[])
            for k in range(edges_per_capture):
                vertical = k % 2 == 0
                angle = (VERTICAL_DEG if vertical else HORIZONTAL_DEG) + rng.normal(0, ANGLE_SD_DEG)
                shift = rng.normal(0, shift_sd_px)
                true = psf.lsf(x - shift, np.radians(angle))
                esf = np.cumsum(true) * SAMPLE_PX
                sigma = noise * np.sqrt(0.5 + np.clip(esf, 0, 1))
                y = true + sigma * rng.normal(size=x.size)
                cap.edges.append(EdgeMeasurement(
                    x, y, sigma, esf, np.zeros(1), np.ones(1), angle, (0.0, 0.0),
                    "vertical" if vertical else "horizontal"))
            ms.captures.append(cap)
    return ms
