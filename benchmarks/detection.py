"""Chart detection and edge measurement on the stress corpus, against the simulator's truth.

    python benchmarks/detection.py [--seeds 3] [--out docs/detection.md]

Renders (dfdcal.simulate.stress) a 70 x 52.5 mm chart of 2 x 2 rectangles seen by a camera
unlike the paper's (35 mm, f/4 and f/2.8, 4.5 um pixels, focused at 2 m; 400 x 320 px),
through two lenses outside the fitted PSF families (a bright-rim pillbox; rim + growing
Gaussian), in every stress of the corpus: blur, covered markers, rotation over the full
circle, tilt, the chart partly out of frame, uneven light, noise, JPEG, colour, clutter.
Per case: the detection rate (or the one-line reason), the rms of the rectangle corners
against the true pose, the edges used of those in view, and the MTF error against the
truth (the true PSF's OTF sliced along each edge's normal at the edge's own depth). Writes
the tables into the markdown page and the figures into docs/img/.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np

import dfdcal.plots  # noqa: F401  (selects the Agg backend)
from dfdcal.io.chartspec import load_spec
from dfdcal.measure.capture import CaptureImage, measure_chart_edges
from dfdcal.measure.chart import ChartDesign, write_chart
from dfdcal.measure.detect import ChartNotFound, detect_chart
from dfdcal.measure.sharpness import mtf50
from dfdcal.optics.camera import Camera
from dfdcal.optics.lens import AberratedLens, RimLens
from dfdcal.simulate.chart import load_chart
from dfdcal.simulate.stress import StressCase as C
from dfdcal.simulate.stress import depth_at, stress_capture, true_mtf

ROOT = Path(__file__).resolve().parents[1]
CAM = Camera(focal_length_m=0.035, focus_distance_m=2.0, pixel_pitch_m=4.5e-6,
             f_numbers=(4.0, 2.8))
LENSES = {"rim": RimLens(CAM), "aberrated": AberratedLens(CAM)}
SHAPE = (320, 400)
DESIGN_DISTANCE_M = 1.8
MARKER = "<!-- tables: benchmarks/detection.py -->"


def corpus():
    """(group, case) pairs: each stress alone, about the same base pose."""
    out = []
    for d in (1.98, 1.9, 1.8, 1.7, 1.6):
        for f in (4.0, 2.8):
            out.append(("blur", C(f"D={d} f/{f:g}", d, f)))
    for k in range(4):
        out.append(("markers covered", C(f"{k} covered", 1.98, 4.0, occluded=k)))
    for a in range(0, 360, 30):
        out.append(("rotation", C(f"{a} deg", 1.8, 4.0, rotation_deg=float(a + 7))))
    for t in (10.0, 20.0, 25.0):
        out.append(("tilt", C(f"{t:g} deg about x", 1.8, 4.0, tilt_deg=(t, 0.0))))
        out.append(("tilt", C(f"{t:g} deg about y", 1.8, 4.0, tilt_deg=(0.0, t))))
    for dx, dy in ((60, 0), (120, 0), (0, 90), (-90, -70), (200, 0)):
        out.append(("out of frame", C(f"offset ({dx}, {dy}) px", 1.8, 4.0,
                                      offset_px=(float(dx), float(dy)))))
    for r in (1.5, 2.0, 3.0):
        out.append(("light", C(f"ratio {r:g}:1", 1.8, 4.0, light_ratio=r)))
    for fw in (5000.0, 2000.0, 1000.0):
        out.append(("noise", C(f"full well {fw:g} e-", 1.8, 2.8, full_well_e=fw)))
    for q in (95, 85, 70):
        out.append(("jpeg", C(f"quality {q}", 1.8, 4.0, jpeg_quality=q)))
    out.append(("colour", C("warm light, longitudinal colour", 1.8, 4.0, colour=True)))
    for n in (4, 8, 16):
        out.append(("clutter", C(f"{n} dark rectangles", 1.75, 2.8, clutter=n)))
    return out


def run_case(case, lens, spec, raster, seed):
    img, H = stress_capture(case, raster, spec, lens, SHAPE, np.random.default_rng(seed),
                            n_frames=2, supersample=3)
    rects = {}
    for r in spec["rectangles"]:
        P = np.asarray(r["corners_mm"], float)
        q = cv2.perspectiveTransform(P.reshape(-1, 1, 2), H).reshape(-1, 2)
        if np.all((q >= 0) & (q <= (SHAPE[1] - 1, SHAPE[0] - 1))):
            rects[r["id"]] = (P, q)
    rec = {"R": abs(float(CAM.blur_radius_px(case.distance_m, case.f_number))),
           "visible": len(rects)}
    try:
        det = detect_chart(img, spec, float(CAM.magnification(case.distance_m)
                                            / CAM.pixel_pitch_m * 1e-3))
    except ChartNotFound as e:
        return {**rec, "found": False, "reason": str(e)}
    err = np.concatenate([det.to_px(P) - q for P, q in rects.values()]) if rects else None
    rec.update(found=True, markers=len(det.marker_ids), n_rects=det.n_rects,
               right=det.n_rects == len(rects) and err is not None,
               rms=float(np.sqrt(np.mean(np.sum(err**2, 1)))) if err is not None else np.nan)
    analyses = measure_chart_edges(CaptureImage(img, None, np.zeros(img.shape, bool), 1), spec, det)
    in_view = [a for e, a in zip(spec["edges"], analyses) if e["rect"] in rects]
    mtf_err, m50_err = [], []
    for a in analyses:
        m = a.measurement
        if not m.used:
            continue
        depth = float(depth_at(case, spec, CAM, SHAPE, m.center_xy_px)[0])
        k = m.freq_cy_per_px <= 0.5
        ang = np.radians(m.angle_deg)
        mtf_err.append(float(np.max(np.abs(m.mtf[k] - true_mtf(case, lens, depth,
                                                                m.freq_cy_per_px[k], ang)))))
        f = np.linspace(0, 1, 4001)
        m50_err.append(100 * (a.mtf50 / mtf50(f, true_mtf(case, lens, depth, f, ang)) - 1))
    rec.update(in_view=len(in_view), used=sum(a.measurement.used for a in in_view),
               mtf_err=max(mtf_err) if mtf_err else np.nan,
               mtf50_err=float(np.median(np.abs(m50_err))) if m50_err else np.nan)
    return rec


def table(results):
    lines = ["| group | case | lens | found | right pose | markers decoded | corner rms [px] "
             "| edges used / in view | max MTF error | median abs MTF50 error [%] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    reasons = []
    for (group, case, lname), recs in results.items():
        found = [r for r in recs if r["found"]]
        right = [r for r in found if r["right"]]
        fmt = lambda v, p=2: "-" if not len(v) or np.all(np.isnan(v)) else f"{np.nanmax(v):.{p}f}"  # noqa: E731
        lines.append(
            f"| {group} | {case.name} | {lname} | {len(found)}/{len(recs)} | {len(right)}/{len(found)} "
            f"| {', '.join(str(r['markers']) for r in found) or '-'} "
            f"| {fmt([r['rms'] for r in found])} "
            f"| {sum(r['used'] for r in found)}/{sum(r['in_view'] for r in found)} "
            f"| {fmt([r['mtf_err'] for r in found], 3)} | {fmt([r['mtf50_err'] for r in found], 1)} |")
        reasons += [f"- {group}, {case.name}, {lname}: {r['reason']}" for r in recs if not r["found"]]
    return lines, sorted(set(reasons))


def figures(results, img_dir):
    img_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for lname, mk in (("rim", "o"), ("aberrated", "s")):
        pts = [(r["R"], r["mtf_err"]) for (g, c, ln), recs in results.items() if ln == lname
               for r in recs if r["found"] and np.isfinite(r.get("mtf_err", np.nan))]
        ax[0].plot(*np.array(pts).T, mk, alpha=0.6, label=f"{lname} lens")
        rot = [(c.rotation_deg, r["rms"]) for (g, c, ln), recs in results.items()
               if ln == lname and g == "rotation" for r in recs if r["found"]]
        if rot:
            ax[1].plot(*np.array(rot).T, mk, alpha=0.6, label=f"{lname} lens")
    ax[0].set_xlabel("blur radius R at the chart centre [px]")
    ax[0].set_ylabel("max |MTF - true MTF| over used edges, f <= 0.5 cy/px")
    ax[0].set_title("MTF error, lenses outside the fitted families")
    ax[1].set_xlabel("chart rotation about the optical axis [deg]")
    ax[1].set_ylabel("corner rms vs true pose [px]")
    ax[1].set_title("detection accuracy over the full circle")
    for a in ax:
        a.legend()
        a.grid(alpha=0.3)
    fig.tight_layout()
    path = img_dir / "detection_corpus.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "docs" / "detection.md"))
    args = ap.parse_args(argv)
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        design = ChartDesign(70.0, 52.5, 7.0, float(CAM.pixel_pitch_m / CAM.magnification(
            DESIGN_DISTANCE_M) * 1e3), DESIGN_DISTANCE_M, 5.0, 300)
        write_chart(tmp, design)
        spec = load_spec(Path(tmp) / "chart.yaml")
        raster = load_chart(Path(tmp) / spec["png"])
        results = {}
        for group, case in corpus():
            for lname, lens in LENSES.items():
                results[(group, case, lname)] = [run_case(case, lens, spec, raster, seed)
                                                 for seed in range(args.seeds)]
            print(f"{group}: {case.name} ({time.time() - t0:.0f} s)", file=sys.stderr)
    lines, reasons = table(results)
    all_recs = [r for recs in results.values() for r in recs]
    found = [r for r in all_recs if r["found"]]
    wrong = [r for r in found if not r["right"] or r["rms"] > 0.3]
    summary = [f"{len(all_recs)} captures ({args.seeds} seeds), chart found in {len(found)}, "
               f"wrong pose or corner rms > 0.3 px in {len(wrong)}; worst corner rms "
               f"{np.nanmax([r['rms'] for r in found]):.3f} px; edges used "
               f"{sum(r['used'] for r in found)} of {sum(r['in_view'] for r in found)} in view; "
               f"MTF error max {np.nanmax([r['mtf_err'] for r in found]):.3f}, median "
               f"{np.nanmedian([r['mtf_err'] for r in found]):.3f}; {time.time() - t0:.0f} s."]
    fig = figures(results, Path(args.out).parent / "img")
    text = "\n".join(summary + [""] + lines + ["", "Failures (one line each, as reported):", ""]
                     + (reasons or ["- none"])
                     + ["", f"![MTF error and corner rms]({fig.parent.name}/{fig.name})"])
    print(text)
    page = Path(args.out)
    head = page.read_text().split(MARKER)[0] if page.exists() else ""
    page.write_text(head + MARKER + "\n\n" + text + "\n")


if __name__ == "__main__":
    main()
