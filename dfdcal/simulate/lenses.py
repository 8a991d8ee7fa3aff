"""Named simulated lenses: the radial models of dfdcal.optics.lens and the pupil lenses.

The pupil variants (dfdcal.simulate.pupil) are the independent ground truth that fitted PSF
families are tested against (issue 11): spherical aberration of both signs and two
strengths, longitudinal colour (alone and with spherical aberration), a Gaussian-ish (apodized) lens and an aberration-free one.
Coefficients are given at the camera's larger aperture and scale with the stop
(:class:`~dfdcal.simulate.pupil.PupilLens`). Every name is a `dfdcal simulate --psf` choice.
"""

from __future__ import annotations

from dfdcal.optics.camera import Camera
from dfdcal.optics.lens import LENS_KINDS, Lens, make_lens
from dfdcal.simulate.pupil import PupilLens

#: Longitudinal colour of the 'lca' variant: 20 um of focus shift per 100 nm, i.e. 40 um
#: over 450-650 nm, a blur-radius spread of about 40 um / (2 N) = 15 um at f/1.3 (an
#: uncorrected doublet's secondary spectrum is ~F/2000 = 25 um for 50 mm; this is stronger
#: on purpose, so colour matters at the pixel scale).
LCA_UM_PER_100NM = 20.0
#: Apodization sd (pupil radii) of the 'apodized' variant: the defocused PSF is a Gaussian
#: of sd 0.5 R truncated at R, close to Pentland's sigma = R / 2 (dfdcal.optics.lens.GaussianLens).
APODIZATION = 0.5

#: name -> PupilLens keyword arguments (W040 in waves at 550 nm at the larger aperture).
PUPIL_VARIANTS = {
    "pupil": {},
    "sa+0.5": {"w040_waves": 0.5},
    "sa-0.5": {"w040_waves": -0.5},
    "sa+1.5": {"w040_waves": 1.5},
    "sa-1.5": {"w040_waves": -1.5},
    "lca": {"lca_um_per_100nm": LCA_UM_PER_100NM},
    "apodized": {"apodization": APODIZATION},
    "sa+0.5+lca": {"w040_waves": 0.5, "lca_um_per_100nm": LCA_UM_PER_100NM},
}
#: Every simulated lens name (`dfdcal simulate --psf`): radial models, then pupil lenses.
SIMULATED_LENSES = LENS_KINDS + tuple(PUPIL_VARIANTS)


def simulated_lens(camera: Camera, name: str, sigma_px: float = 0.5) -> Lens:
    """A simulated lens by name: one of dfdcal.optics.lens.LENS_KINDS (``sigma_px`` is the
    pillbox-gauss Gaussian) or of PUPIL_VARIANTS (a PupilLens, family = its name)."""
    if name in PUPIL_VARIANTS:
        return PupilLens(camera, family=name, **PUPIL_VARIANTS[name])
    if name in LENS_KINDS:
        return make_lens(camera, name, sigma_px)
    raise ValueError(f"unknown lens {name!r}; choose one of {', '.join(SIMULATED_LENSES)}")
