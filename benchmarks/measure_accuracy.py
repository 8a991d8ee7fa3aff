"""Accuracy of `dfdcal measure` (slanted-edge LSF/MTF) against known PSFs.

    python benchmarks/measure_accuracy.py [--seeds 4] [--out docs/measure-accuracy.md]

Sweeps blur radius, PSF family, edge angle and noise on exact edge images
(dfdcal.simulate.edges.edge_image exposed by dfdcal.simulate.sensor.expose: shot + read noise,
16 bit, 4 frames), then runs the whole pipeline (chart detection + measurement) on a simulated
calibration set of the shipped chart at the reference camera's 11 calibration distances and
both f-numbers. Prints the tables and writes them into the markdown page.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dfdcal.optics.lens import ThinLens
from dfdcal.measure.capture import measure_manifest
from dfdcal.measure.edge import lsf_mtf, measure_edge
from dfdcal.simulate.edges import edge_image
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE
from dfdcal.optics.plan import plan_range
from dfdcal.optics.psf import Gaussian, Mixture, Pillbox, Ring, pillbox_gauss
from dfdcal.simulate import Sensor, expose, simulate_calibration

ROOT = Path(__file__).resolve().parents[1]
SHAPE = (300, 400)
CENTRE = (200.3, 150.6)
ROWS = 160


def family(name, R):
    if name == "pillbox+gauss":
        return pillbox_gauss(R, 0.5)
    if name == "gaussian":
        return Gaussian(R / 2)
    return Mixture((Pillbox(R), Ring(R)), (0.6, 0.4))


def true_mtf50(psf, angle):
    f = np.linspace(0, 1.0, 100001)
    return f[np.argmax(psf.mtf(f, angle) < 0.5)]


def run_edge(psf, R, slant_deg, full_well, seed):
    normal = slant_deg
    sensor = Sensor(full_well_e=full_well)
    irr = np.clip(edge_image(SHAPE, psf, normal, CENTRE, 0.02, 0.9), 0, None)
    frames = expose(irr, 2.0, sensor, np.random.default_rng(seed), 4)
    lin = np.array(frames, float) / sensor.white_level_dn
    th = np.radians(normal)
    u = np.array([-np.sin(th), np.cos(th)])
    c = np.asarray(CENTRE)
    res = measure_edge(lin.mean(0), lin.var(0, ddof=1) / 4, None, c - u * ROWS / 2,
                       c + u * ROWS / 2, 2.25 * max(R, 2) + 4)
    m = res.measurement
    if not m.used:
        return None
    ang = np.radians(m.angle_deg)
    k = m.freq_cy_per_px <= 0.5
    rms_err = 100 * (res.rms_width_px / np.sqrt(psf.lsf_variance_px2()) - 1)
    mtf_err = float(np.max(np.abs(m.mtf[k] - psf.mtf(m.freq_cy_per_px[k], ang))))
    t50 = true_mtf50(psf, ang)
    mtf50_err = 100 * (res.mtf50 / t50 - 1)
    # what a generic tool does: a Hamming window over the whole region
    ham = np.hamming(m.x_px.size)
    f, mtf_h = lsf_mtf(m.lsf * ham)
    i = np.argmax(mtf_h < 0.5)
    h50 = f[i - 1] + (mtf_h[i - 1] - 0.5) / (mtf_h[i - 1] - mtf_h[i]) * (f[i] - f[i - 1])
    return rms_err, mtf_err, mtf50_err, 100 * (h50 / t50 - 1)


def summarize(rows):
    a = np.array([r for r in rows if r is not None])
    if not a.size:
        return "rejected", "", "", "", ""
    return (f"{a[:, 0].mean():+.2f} ± {a[:, 0].std():.2f}", f"{np.abs(a[:, 0]).max():.2f}",
            f"{a[:, 1].max():.4f}", f"{a[:, 2].mean():+.2f} ± {a[:, 2].std():.2f}",
            f"{a[:, 3].mean():+.1f}")


HEAD = ("| rms width error [%] (mean ± sd) | max abs rms error [%] | max MTF error to 0.5 cy/px "
        "| MTF50 error [%] | MTF50 error with a full-region Hamming window [%] |")
SEP = "|---|---|---|---|---|"


def sweep(seeds):
    out = []
    t0 = time.time()
    out.append("### Blur radius and PSF family (slant 5°, full well 20 000 e-, 4 frames, "
               f"{ROWS} rows)\n")
    out.append("| PSF | R [px] " + HEAD + "\n|---|---" + SEP)
    for fam in ("pillbox+gauss", "gaussian", "rim"):
        for R in (1, 2, 3, 5, 8, 12, 16, 20, 25):
            psf = family(fam, R)
            s = summarize([run_edge(psf, R, 5.0, 20000, k) for k in range(seeds)])
            out.append(f"| {fam} | {R} | " + " | ".join(s) + " |")
    out.append("\n### Edge angle (pillbox+gauss, full well 20 000 e-)\n")
    out.append("| slant [°] | R [px] " + HEAD + "\n|---|---" + SEP)
    for R in (2, 20):
        for slant in (2.0, 5.0, 10.0, 14.0, 20.0, 26.6, 35.0, 95.0):
            s = summarize([run_edge(family("pillbox+gauss", R), R, slant, 20000, k)
                           for k in range(seeds)])
            out.append(f"| {slant:g} | {R} | " + " | ".join(s) + " |")
    out.append("\n### Noise (pillbox+gauss, slant 5°; light level 0.9 x 0.34 of the full well "
               "at f/2)\n")
    out.append("| full well [e-] | R [px] " + HEAD + "\n|---|---" + SEP)
    for R in (2, 20):
        for fw in (2000, 5000, 20000, 80000):
            s = summarize([run_edge(family("pillbox+gauss", R), R, 5.0, fw, k)
                           for k in range(seeds)])
            out.append(f"| {fw} | {R} | " + " | ".join(s) + " |")
    print(f"edge sweeps: {time.time() - t0:.0f} s", file=sys.stderr)
    return out


def raster_variance_px2(distance_m, dpi=300):
    """Edge variance the chart raster adds in the simulator: the antialiased dot (box,
    d^2/12) resampled bilinearly (triangle, d^2/6), d = dot size in sensor pixels."""
    cam = REFERENCE_CAMERA
    dot_px = 25.4 / dpi / (cam.pixel_pitch_m * 1e3 / float(cam.magnification(distance_m)))
    return dot_px**2 / 4


def pipeline():
    """The shipped chart through the simulator at the plan's calibration distances."""
    t0 = time.time()
    lens = ThinLens(REFERENCE_CAMERA, sigma_px=0.5)
    dists = plan_range(REFERENCE_CAMERA, *REFERENCE_RANGE).calibration_distances_m
    chart = ROOT / "targets" / "reference-100x75" / "chart.yaml"
    out = ["\n### Whole pipeline: shipped chart, simulator, 11 calibration distances x 2 "
           "f-numbers (ThinLens sigma 0.5 px, 4 frames, vignetting 0.1)\n",
           "The true rms width includes the 300-dpi chart raster as the simulator renders it "
           "(dot^2/4, 0.03-0.04 px^2).\n",
           "| capture | R [px] | located by | edges used | rms error [%] median / max | "
           "max MTF error | MTF50 error [%] median |", "|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        man = simulate_calibration(tmp, chart, lens, dists, n_frames=4, seed=11, vignetting=0.1,
                                   progress=lambda d, t, w: print(f"simulate {d}/{t} {w}",
                                                                  file=sys.stderr))
        res = measure_manifest(man)
    for cm, rep in zip(res.measurements.captures, res.reports):
        psf = lens.psf(cm.distance_m, cm.f_number)
        R = abs(REFERENCE_CAMERA.blur_radius_px(cm.distance_m, cm.f_number))
        used = [e for e in cm.edges if e.used]
        truth = np.sqrt(psf.lsf_variance_px2() + raster_variance_px2(cm.distance_m))
        rms = [100 * (e.extra["rms_width_px"] / truth - 1) for e in used]
        mtf = [np.max(np.abs(e.mtf[e.freq_cy_per_px <= 0.5] - psf.mtf(
            e.freq_cy_per_px[e.freq_cy_per_px <= 0.5], np.radians(e.angle_deg)))) for e in used]
        m50 = [100 * (e.extra["mtf50_cy_per_px"] / true_mtf50(psf, np.radians(e.angle_deg)) - 1)
               for e in used]
        how = rep.located_by.split(",")[0]
        out.append(f"| {cm.name} | {R:.1f} | {how} | {len(used)}/{len(cm.edges)} | "
                   f"{np.median(rms):+.2f} / {np.max(np.abs(rms)):.2f} | {np.max(mtf):.4f} | "
                   f"{np.median(m50):+.2f} |")
    print(f"pipeline: {time.time() - t0:.0f} s", file=sys.stderr)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "docs" / "measure-accuracy.md"))
    args = ap.parse_args(argv)
    tables = sweep(args.seeds) + pipeline()
    text = "\n".join(tables)
    print(text)
    page = Path(args.out)
    marker = "<!-- tables: benchmarks/measure_accuracy.py -->"
    if page.exists() and marker in page.read_text():
        head = page.read_text().split(marker)[0]
        page.write_text(head + marker + "\n\n" + text + "\n")
    else:
        page.write_text(marker + "\n\n" + text + "\n")


if __name__ == "__main__":
    main()
