"""Simulated campaigns: the files a camera session would leave, with their ground truth.

- :func:`simulate_calibration`: chart captures at every distance and f-number (noisy frames
  under ``cal/``), the captures manifest ``manifest.yaml`` that `dfdcal measure` reads, and
  ``truth.json`` (true blur radius, LSF variance and homography of every capture);
- :func:`simulate_pair`: the two averaged images (f_1, f_2) of a scene, in memory;
- :func:`simulate_scene`: a named scene's image1.png, image2.png, depth_true.tiff, scene.yaml.

Image formation: chart geometry (:mod:`dfdcal.simulate.chart`), scatter-model defocus
(:mod:`dfdcal.simulate.render`), radiometry and noise (:mod:`dfdcal.simulate.sensor`).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import yaml

from dfdcal.io.atomic import output_dir
from dfdcal.io.depthmaps import map_metadata, write_map
from dfdcal.io.images import write_image
from dfdcal.io.manifest import CaptureSpec, dump_manifest
from dfdcal.optics.lens import Lens
from dfdcal.progress import Progress, report
from dfdcal.simulate.chart import load_chart, render_chart
from dfdcal.simulate.render import render_scene
from dfdcal.simulate.scenes import scene_truth
from dfdcal.simulate.sensor import Sensor, expose


def read_chart_spec(chart_yaml) -> tuple[Path, tuple[float, float], dict]:
    """(png path, (width_mm, height_mm), spec) of a chart.yaml written by `dfdcal target`
    (read and checked by dfdcal.measure.chart, the one place that knows the chart format)."""
    from dfdcal.io.chartspec import load_spec

    spec = load_spec(chart_yaml)
    return (Path(spec["_dir"]) / spec["png"], (float(spec["width_mm"]), float(spec["height_mm"])),
            spec)


def simulate_calibration(out_dir, chart_yaml, lens: Lens, distances_m, f_numbers=None,
                         sensor: Sensor = Sensor(), n_frames: int = 4, seed: int = 0,
                         image_shape=(480, 640), progress: Progress | None = None,
                         **render_kw) -> Path:
    """Render the chart at every distance and f-number and write a calibration set.

    Parameters
    ----------
    out_dir : path
        Receives ``cal/<stem>_<i>.png`` (``n_frames`` noisy frames per capture),
        ``manifest.yaml`` and ``truth.json``.
    chart_yaml : path
        chart.yaml written by `dfdcal target`.
    lens : Lens
        The simulated lens (its camera goes into the manifest).
    distances_m, f_numbers : sequence of float
        Capture distances; f-numbers default to the camera's (f_1, f_2).
    sensor : Sensor
        Noise, bit depth and response of the frames (:func:`dfdcal.simulate.sensor.expose`).
    progress : callable, optional
        ``progress(done, total, stem)`` after each capture (dfdcal.progress).
    **render_kw
        Passed to :func:`dfdcal.simulate.chart.render_chart` (pose, supersample, vignetting).

    Returns
    -------
    Path
        The manifest.
    """
    out_dir = output_dir(out_dir)
    (out_dir / "cal").mkdir(exist_ok=True)
    png, size, _ = read_chart_spec(chart_yaml)
    chart = load_chart(png)
    cam = lens.camera
    f_numbers = tuple(f_numbers or cam.f_numbers)
    rng = np.random.default_rng(seed)
    captures, truth = [], []
    jobs = [(float(d), float(f)) for d in distances_m for f in f_numbers]
    for done, (d, f) in enumerate(jobs, 1):
        img, H = render_chart(chart, size, lens, d, f, image_shape, **render_kw)
        stem = f"d{d:.4f}_f{f:g}"
        for i, frame in enumerate(expose(img, f, sensor, rng, n_frames)):
            write_image(out_dir / f"cal/{stem}_{i:02d}.png", frame)
        captures.append(CaptureSpec(stem, (f"cal/{stem}_*.png",), d, f))
        truth.append({"name": stem, "distance_m": d, "f_number": f,
                      "blur_radius_px": abs(float(cam.blur_radius_px(d, f))),
                      "lsf_variance_px2": lens.psf(d, f).lsf_variance_px2(),
                      "homography": H.tolist()})
        report(progress, done, len(jobs), stem)
    target = Path(chart_yaml).resolve()
    manifest = out_dir / "manifest.yaml"
    dump_manifest(manifest, cam, captures, target=target, response=sensor.response,
                  black_level=sensor.black_level_dn, white_level=sensor.white_level_dn)
    (out_dir / "truth.json").write_text(json.dumps(
        {"lens": repr(lens), "sensor": asdict(sensor), "captures": truth}, indent=1))
    return manifest


def simulate_pair(radiance, depth, lens: Lens, sensor: Sensor, rng, n_frames: int = 4,
                  occluders=(), vignetting: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The two images (f_1 then f_2) of a scene, each the mean of ``n_frames`` noisy frames
    in DN (float), as the paper averaged 16 frames (sec. III)."""
    out = []
    for f in lens.camera.f_numbers:
        irr = render_scene(radiance, depth, lens, f, occluders=occluders, vignetting=vignetting)
        out.append(np.mean([fr.astype(float) for fr in expose(irr, f, sensor, rng, n_frames)], axis=0))
    return out[0], out[1]


def simulate_scene(out_dir, kind: str, lens: Lens, sensor: Sensor = Sensor(), n_frames: int = 4,
                   seed: int = 0, image_shape=(480, 640), vignetting: float = 0.0,
                   near_m: float = 0.80, far_m: float = 0.95) -> dict:
    """Write image1.png (f_1), image2.png (f_2), depth_true.tiff and scene.yaml of the scene
    ``kind`` (:data:`dfdcal.simulate.scenes.SCENES`); return their paths by key."""
    out_dir = output_dir(out_dir)
    radiance, depth, occ, truth = scene_truth(kind, image_shape, seed, near_m, far_m)
    i1, i2 = simulate_pair(radiance, depth, lens, sensor, np.random.default_rng(seed), n_frames,
                           occ, vignetting)
    paths = {"image1": out_dir / "image1.png", "image2": out_dir / "image2.png",
             "depth_true": out_dir / "depth_true.tiff", "scene": out_dir / "scene.yaml"}
    for key, img in (("image1", i1), ("image2", i2)):
        write_image(paths[key], np.rint(img).astype(sensor.dtype))
    write_map(paths["depth_true"], truth, map_metadata("depth", "m"))
    cam = lens.camera
    paths["scene"].write_text(yaml.safe_dump({
        "scene": kind, "lens": repr(lens), "image1": "image1.png", "image2": "image2.png",
        "f_number_1": cam.f_numbers[0], "f_number_2": cam.f_numbers[1],
        "depth_true": "depth_true.tiff", "frames_averaged": n_frames,
        "sensor": asdict(sensor), "vignetting": vignetting}, sort_keys=False))
    return paths
