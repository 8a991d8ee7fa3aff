"""Where the `smooth` model's depth error comes from: its kernels against a lens's true PSFs.

For a lens variant of benchmarks/lens_models.py (its cached measurements and psf.h5 files),
every model is reduced to one number per distance D: the depth bias its kernel pair
(K1, K2) at D implies for a scene of 1/f spectrum. A scene at true depth D' gives images
I_a = K_a^true(D') S; the runtime's equalization criterion picks the entry D where
K1(D) I2 - K2(D) I1 vanishes (Ens & Lawrence 1993, eq. 72 in the Fourier domain), so to
first order D - D' = <e, g> / <g, g>, with e = K1 K2^true - K2 K1^true at D and
g = K1^true dK2^true/dD - K2^true dK1^true/dD, the inner product summed over the 2-D
frequencies of the kernels weighted by |S|^2 ~ 1/f^2. The true kernels are the lens's own
pixel-integrated ones (what the oracle table is built from).

Models compared (rows), all at the calibration distances and half-way between them:

- smooth: the psf.h5 of `dfdcal fit --model smooth` (the penalty chosen by CV);
- smooth lam=L: the same data refitted at another penalty (both apertures);
- noise-free: the same surface machinery fed the true edge OTFs (the lens's LSF, eq. 74-77)
  at the calibration settings: interpolation and reduced-frequency terms without noise;
- radial: the true edge OTF used directly as a radial 2-D OTF (the LSF -> 2-D step alone);
- truncated: the true optical OTF cut at the measured band, the separable pixel box
  (radially symmetric lenses only);
- smooth, true above / below Nyquist: the smooth lens with the true edge OTF above /
  below 0.5 cy/px, which splits its error between the band the images sample and the
  band that reaches the kernels only by aliasing;
- the family: the best parametric fit.

    python benchmarks/smooth_diagnosis.py rim [--cache DIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.lens_models import FAR, NEAR, variant_dir  # noqa: E402
from dfdcal.fit.measured import MEASURED_RHO  # noqa: E402
from dfdcal.io.psffile import read_psf_file  # noqa: E402
from dfdcal.optics.camera import REFERENCE_CAMERA  # noqa: E402
from dfdcal.optics.families import MeasuredPSF, lsf_to_otf, rms_width_px  # noqa: E402
from dfdcal.optics.surface import SmoothLens, fit_surface  # noqa: E402
from dfdcal.simulate.lenses import simulated_lens  # noqa: E402

#: Kernel size (px) and FFT size of the comparison: the reference camera's widest blur
#: (R ~ 20 px at 0.8 m, f/1.3) fits with room.
KERNEL, FFT = 71, 128
#: Step (m) of the numerical derivative of the true kernels in depth.
STEP_M = 1e-3
#: The sensor's Nyquist frequency (cy/px).
NYQUIST = 0.5
#: LSF grid of the true edge OTFs (the measured LSFs' 1/4 px).
LSF_X = np.arange(-40.0, 40.0 + 1e-9, 0.25)


def transfer(psf) -> np.ndarray:
    k = psf.kernel(KERNEL)
    return np.fft.rfft2(k / k.sum(), s=(FFT, FFT))


def weights() -> np.ndarray:
    fy, fx = np.fft.fftfreq(FFT)[:, None], np.fft.rfftfreq(FFT)[None, :]
    f2 = fx**2 + fy**2
    w = np.where(f2 > 0, 1.0 / np.maximum(f2, 1e-12), 0.0)
    w[:, 1:-1] *= 2.0                        # rfft: the half-plane's mirrored columns
    return w


def true_pair(lens, d, f_numbers):
    return [transfer(lens.psf(d, f)) for f in f_numbers]


def bias_mm(model, truth, d, f_numbers, w) -> float:
    m1, m2 = (transfer(model.psf(d, f)) for f in f_numbers)
    t1, t2 = true_pair(truth, d, f_numbers)
    p1, p2 = true_pair(truth, d + STEP_M, f_numbers)
    q1, q2 = true_pair(truth, d - STEP_M, f_numbers)
    g = t1 * (p2 - q2) / (2 * STEP_M) - t2 * (p1 - q1) / (2 * STEP_M)
    e = m1 * t2 - m2 * t1
    return 1e3 * float(np.sum(w * np.real(e * np.conj(g))) / np.sum(w * np.abs(g) ** 2))


def true_edge_otf(truth, d, f, rho):
    psf = truth.psf(d, f)
    return lsf_to_otf(LSF_X, psf.lsf(LSF_X), rho)


def refit(lens: SmoothLens, psf_file, means, lam=None) -> SmoothLens:
    t = psf_file.smooth
    u = 1.0 / t.distances_m
    lams = t.lam if lam is None else (lam, lam)
    surfaces = tuple(fit_surface(u[t.f_index == a], means[t.f_index == a],
                                 t.weight[t.f_index == a], float(lams[a]), t.nu)
                     for a in (0, 1))
    return SmoothLens(lens.camera, surfaces, lens.rho, lens.distances_m, lens.f_index,
                      lens.supports_px, lens.nominal_f_numbers, high_band=lens.high_band)


class Radial:
    """The true edge OTF as a radial 2-D OTF (the smooth and measured models' 2-D step)."""

    def __init__(self, truth):
        self.truth = truth

    def psf(self, d, f):
        return MeasuredPSF(MEASURED_RHO, true_edge_otf(self.truth, d, f, MEASURED_RHO),
                           self.truth.psf(d, f).support_px() + 2.0)


class Spliced:
    """``model``'s edge OTF on one side of NYQUIST, the true lens's on the other."""

    def __init__(self, model, truth, model_below: bool):
        self.model, self.truth, self.below = model, truth, model_below

    def psf(self, d, f):
        own = self.model.psf(d, f).otf(MEASURED_RHO)
        true = true_edge_otf(self.truth, d, f, MEASURED_RHO)
        low = MEASURED_RHO <= NYQUIST
        return MeasuredPSF(MEASURED_RHO, np.where(low == self.below, own, true),
                           self.truth.psf(d, f).support_px() + 2.0)


class _Cut(MeasuredPSF):
    pixel_aperture = True


class Truncated:
    """The true optical OTF tabulated on the measured band, with the separable pixel box."""

    def __init__(self, truth):
        self.truth = truth

    def psf(self, d, f):
        p = self.truth.psf(d, f)
        return _Cut(MEASURED_RHO, p.otf(MEASURED_RHO), p.support_px() + 2.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variant")
    ap.add_argument("--cache", type=Path, default=ROOT / "benchmarks" / ".cache" / "lens_models")
    ap.add_argument("--lams", default="1e-3,1,100,1e4")
    args = ap.parse_args(argv)
    work = variant_dir(args.cache, args.variant, 64, 0)
    truth = simulated_lens(REFERENCE_CAMERA, args.variant)
    pf = read_psf_file(work / "psf_smooth.h5")
    smooth = pf.lens
    t = pf.smooth
    fam = pf.family_config["camera_family"]
    f_numbers = truth.camera.f_numbers
    models = {"smooth": smooth}
    for lam in (float(v) for v in args.lams.split(",")):
        models[f"lam={lam:g}"] = refit(smooth, pf, t.means(), lam)
    # noise-free data: the true edge OTFs at each setting's reduced frequencies
    width = rms_width_px(smooth.camera.blur_radius_px(t.distances_m, t.f_numbers))
    nominal = np.asarray(truth.camera.f_numbers)[t.f_index]
    clean = np.array([true_edge_otf(truth, d, f, t.nu / w)
                      for d, f, w in zip(t.distances_m, nominal, width)])
    clean = np.where(t.nu[None, :] <= MEASURED_RHO[-1] * width[:, None], clean, 0.0)
    models["noise-free"] = refit(smooth, pf, clean)
    models["noise-free lam=1e4"] = refit(smooth, pf, clean, 1e4)
    models["radial"] = Radial(truth)
    if hasattr(truth.psf(1.0, f_numbers[0]), "otf"):
        models["truncated"] = Truncated(truth)
    models["smooth, true above Nyquist"] = Spliced(smooth, truth, True)
    models["smooth, true below Nyquist"] = Spliced(smooth, truth, False)
    if smooth.high_band is not None:                # the family's MAP, as smooth has it
        models[fam] = smooth.high_band
    cal = np.unique(t.distances_m)
    cal = cal[(cal >= NEAR - 0.02) & (cal <= FAR + 0.02)]
    mids = 0.5 * (cal[1:] + cal[:-1])
    d_all = np.sort(np.concatenate([cal, mids]))
    w = weights()
    print(f"{args.variant}: lam {t.lam}, camera {fam}; bias (mm) at calibration distances (c) "
          "and half-way (m)")
    print("model".ljust(28) + " ".join(f"{d:.3f}{'c' if d in cal else 'm'}" for d in d_all)
          + "   rms_c  rms_m")
    for name, model in models.items():
        b = []
        for d in d_all:
            try:
                b.append(bias_mm(model, truth, d, f_numbers, w))
            except ValueError:
                b.append(np.nan)
        b = np.array(b)
        isc = np.isin(d_all, cal)
        print(name[:27].ljust(28) + " ".join(f"{v:+6.2f}" for v in b)
              + f"   {np.sqrt(np.nanmean(b[isc]**2)):.2f}  {np.sqrt(np.nanmean(b[~isc]**2)):.2f}",
              flush=True)


if __name__ == "__main__":
    main()

