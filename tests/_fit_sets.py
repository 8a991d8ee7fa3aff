"""Shared inputs of the fit tests: MeasurementSets whose LSFs are lens.psf(d, f).lsf(x, angle)
of a known lens plus Gaussian noise of known lsf_sigma (dfdcal.simulate.measurements)."""

import numpy as np

from dfdcal.optics.camera import REFERENCE_CAMERA as NOMINAL
from dfdcal.optics.camera import Camera, inverse_spaced
from dfdcal.optics.families import blur_radius_px, family_lens, get_family
from dfdcal.optics.lens import GaussianLens, ThinLens
from dfdcal.simulate.measurements import simulate_measurements

PITCH = NOMINAL.pixel_pitch_m
# truth off the nominal camera: F +1 %, focus +2 %, f-numbers -2.5 % / +2.3 %
TRUE_CAM = Camera(0.0505, 1.02, PITCH, (1.95, 1.33))
DISTANCES = inverse_spaced(0.80, 0.95, 5)

# small pixels at f/8 and f/5.6: Airy radius 1.22 lambda f / p = 1.8 px, comparable to the blur
DIFF_NOMINAL = Camera(0.025, 1.0, 3e-6, (8.0, 5.6))
DIFF_TRUE = family_lens(get_family("diffraction"), [0.0252, 1.01, 7.8, 5.7], 3e-6)

#: family -> (generating lens, nominal camera of the manifest)
CASES = {
    "pillbox": (ThinLens(TRUE_CAM), NOMINAL),
    "gauss": (GaussianLens(TRUE_CAM), NOMINAL),
    "pillbox-gauss": (ThinLens(TRUE_CAM, sigma_px=0.6, sigma_per_px=0.04), NOMINAL),
    "diffraction": (DIFF_TRUE, DIFF_NOMINAL),
}


def small_set(lens, nominal=NOMINAL, distances=DISTANCES, edges=3, seed=0):
    return simulate_measurements(lens, distances, nominal=nominal, edges_per_capture=edges,
                                 noise=0.002, seed=seed)


def radii(theta, distances, pitch=PITCH):
    return np.array([blur_radius_px(theta[0], theta[1], theta[2 + i], distances, pitch)
                     for i in (0, 1)])
