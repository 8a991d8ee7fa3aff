"""Simulated captures: what a thin-lens camera records of a chart or a textured 3-D scene.

Image formation, in order:

1. Geometry: a plane at distance D_o is imaged with magnification D_i / D_o (chief ray
   through the lens centre), so a chart of known physical size lands on a known pixel
   footprint. At the reference camera a 640 x 480 sensor (12 um) sees about 117 x 88 mm
   at 0.80 m and 139 x 104 mm at 0.95 m.
2. Defocus: every scene point spreads with its *own* PSF (the scatter model). Depth maps
   are rendered in layers uniform in 1/D (blur is affine in 1/D, eq. 7) with soft
   (linear-in-1/D) layer weights; occluders are composited back to front with their blurred
   coverage. The PSF comes from a pluggable ``Lens`` (dfdcal.optics.lens), pixel aperture included.
3. Radiometry: optional vignetting that grows with the aperture, exposure proportional to
   1/f^2 (the larger aperture is brighter), photon shot noise, read noise, the camera
   response, quantization to 8 or 16 bit, clipping at the white level.

Charts are rendered ``supersample`` times finer than the pixels and block-averaged, so the
point sampling of sharp printed edges does not add blur of its own (1/(12 s^2) px^2).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from scipy.signal import fftconvolve

from dfdcal.errors import InputError
from dfdcal.io.images import write_image
from dfdcal.optics.lens import Lens
from dfdcal.io.manifest import CaptureSpec, dump_manifest
from dfdcal.optics.camera import Camera, inverse_spaced
from dfdcal.optics.psf import RadialPSF

#: Largest step in blur radius (px, at the larger aperture) between rendering layers.
LAYER_STEP_PX = 0.25


@dataclass(frozen=True)
class Scaled(RadialPSF):
    """A PSF expressed in units ``factor`` times finer than pixels: H_s(rho) = H(factor rho)."""

    base: RadialPSF
    factor: int

    def otf(self, rho):
        return self.base.otf(self.factor * np.asarray(rho, float))

    def support_px(self):
        return self.base.support_px() * self.factor

    def variance_px2(self):
        return self.base.variance_px2() * self.factor**2


def psf_kernel(psf: RadialPSF, supersample: int = 1) -> np.ndarray:
    """Unit-sum kernel covering the PSF, sampled at 1/supersample px (sample-integrated)."""
    scaled = psf if supersample == 1 else Scaled(psf, supersample)
    size = 2 * int(np.ceil(scaled.support_px())) + 2 * supersample + 3
    k = scaled.kernel(size, oversample=max(2, 8 // supersample))
    return k / k.sum()


def _blur(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Convolution with edge replication (the scene continues beyond the frame)."""
    p = kernel.shape[0] // 2
    padded = np.pad(img, p, mode="edge")
    return fftconvolve(padded, kernel, mode="valid")


def _block_mean(img: np.ndarray, s: int) -> np.ndarray:
    """Average s x s blocks: the pixel aperture over supersampled irradiance."""
    if s == 1:
        return img
    h, w = img.shape[0] // s, img.shape[1] // s
    return img[:h * s, :w * s].reshape(h, s, w, s).mean(axis=(1, 3))


def layer_weight(inv_depth: np.ndarray, inv_layers: np.ndarray, k: int) -> np.ndarray:
    """Hat-function weight of layer k (``inv_layers`` ascending) for each pixel's 1/D:
    linear between neighbouring layers, so the weights of all layers sum to 1 per pixel
    (values outside the layer span go to the end layers)."""
    il = inv_layers
    x = np.clip(inv_depth, il[0], il[-1])
    w = np.zeros_like(x, dtype=float)
    if len(il) == 1:
        return w + 1.0
    if k > 0:
        m = (x >= il[k - 1]) & (x <= il[k])
        w[m] = (x[m] - il[k - 1]) / (il[k] - il[k - 1])
    if k < len(il) - 1:
        m = (x >= il[k]) & (x <= il[k + 1])
        w[m] = (il[k + 1] - x[m]) / (il[k + 1] - il[k])
    return w


def _layers_for(depth_m: np.ndarray, lens: Lens, f_number: float) -> np.ndarray:
    """Layer depths uniform in 1/D, at most LAYER_STEP_PX of blur apart."""
    cam = lens.camera
    dmin, dmax = float(np.min(depth_m)), float(np.max(depth_m))
    if np.isclose(dmin, dmax, rtol=1e-9):
        return np.array([dmin])
    f_big = min(cam.f_numbers + (f_number,))
    span = abs(cam.blur_radius_px(dmin, f_big) - cam.blur_radius_px(dmax, f_big))
    n = max(2, int(np.ceil(span / LAYER_STEP_PX)) + 1)
    return inverse_spaced(dmin, dmax, n)


def render_depth(radiance: np.ndarray, depth_m: np.ndarray, lens: Lens, f_number: float,
                 supersample: int = 1) -> np.ndarray:
    """Scatter-model defocus of a surface: sum_k (w_k L) conv h_k over layers k (sec. I-C).

    ``radiance`` and ``depth_m`` are sampled ``supersample`` times finer than the pixels;
    the result is at pixel resolution.
    """
    inv_layers = np.sort(1.0 / _layers_for(depth_m, lens, f_number))
    inv_depth = 1.0 / depth_m
    out = np.zeros_like(radiance, dtype=float)
    for k, inv_d in enumerate(inv_layers):
        w = layer_weight(inv_depth, inv_layers, k)
        if w.any():
            out += _blur(w * radiance, psf_kernel(lens.psf(1.0 / inv_d, f_number), supersample))
    return _block_mean(out, supersample)


def vignetting_gain(shape, f_number: float, strength: float, reference_f_number: float = 2.0):
    """Radial fall-off 1 - a (r / r_corner)^2, with a growing as (f_ref / f)^2: the larger
    aperture vignettes more, so the two images' brightness ratio varies across the field."""
    if strength == 0:
        return np.ones(shape)
    h, w = shape
    y, x = np.mgrid[:h, :w]
    r2 = ((x - (w - 1) / 2) ** 2 + (y - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    return 1.0 - strength * (reference_f_number / f_number) ** 2 * r2


# --------------------------------------------------------------------------- charts


def _load_chart(chart_png) -> np.ndarray:
    if isinstance(chart_png, np.ndarray):
        img = chart_png.astype(np.float64)
    else:
        img = cv2.imread(str(chart_png), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
        if img is None:
            raise InputError(f"{chart_png}: chart image not readable")
        img = img.astype(np.float64)
    if img.max() > 1.0:
        img = img / (65535.0 if img.max() > 255 else 255.0)
    return img


def _rotation(rotation_deg, tilt_deg):
    ax, ay = np.radians(tilt_deg)
    az = np.radians(rotation_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def chart_pose(camera: Camera, chart_size_mm, distance_m, image_shape, rotation_deg=0.0,
               tilt_deg=(0.0, 0.0), center_offset_px=(0.0, 0.0)):
    """Homography chart-mm -> image px (pixel centres at integers) and the plane (n, c)
    in camera coordinates, for a chart whose centre lies on the ray through the image
    centre + ``center_offset_px`` at depth ``distance_m``, rotated about the optical axis
    by ``rotation_deg`` and tilted by ``tilt_deg`` = (about x, about y)."""
    h, w = image_shape
    k = camera.sensor_distance_m / camera.pixel_pitch_m  # pixels per unit of X/Z
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    K = np.array([[k, 0, cx], [0, k, cy], [0, 0, 1.0]])
    R = _rotation(rotation_deg, tilt_deg)
    centre = np.array([center_offset_px[0] / k * distance_m, center_offset_px[1] / k * distance_m,
                       distance_m])
    wmm, hmm = chart_size_mm
    # chart mm (x right, y down, origin top-left) -> metres about the chart centre
    S = np.array([[1e-3, 0, -wmm / 2 * 1e-3], [0, 1e-3, -hmm / 2 * 1e-3], [0, 0, 1.0]])
    H = K @ np.column_stack([R[:, 0], R[:, 1], centre]) @ S
    return H / H[2, 2], R[:, 2], centre


def _plane_depth(camera: Camera, image_shape, normal, centre, supersample):
    """Depth Z of the chart plane along each (fine) pixel's ray."""
    h, w = image_shape
    s = supersample
    k = camera.sensor_distance_m / camera.pixel_pitch_m
    v, u = np.mgrid[:h * s, :w * s]
    u = (u + 0.5) / s - 0.5 - (w - 1) / 2.0
    v = (v + 0.5) / s - 0.5 - (h - 1) / 2.0
    rays = np.stack([u / k, v / k, np.ones_like(u, dtype=float)])
    return float(normal @ centre) / np.tensordot(normal, rays, axes=1)


def render_chart(chart_png, chart_size_mm, lens: Lens, distance_m: float, f_number: float,
                 image_shape=(480, 640), *, rotation_deg=0.0, tilt_deg=(0.0, 0.0),
                 center_offset_px=(0.0, 0.0), supersample=4, background=0.5, vignetting=0.0):
    """Irradiance image (white = 1 before vignetting) of a chart at ``distance_m``.

    Returns ``(image, H)`` with H the 3x3 homography chart-mm -> image px. A tilted chart
    gets the scatter model with each pixel's own plane depth.
    """
    cam = lens.camera
    chart = _load_chart(chart_png)
    H, normal, centre = chart_pose(cam, chart_size_mm, distance_m, image_shape, rotation_deg,
                                   tilt_deg, center_offset_px)
    s = int(supersample)
    hc, wc = chart.shape
    px_to_mm = np.array([[chart_size_mm[0] / wc, 0, 0.5 * chart_size_mm[0] / wc],
                         [0, chart_size_mm[1] / hc, 0.5 * chart_size_mm[1] / hc], [0, 0, 1.0]])
    img_to_fine = np.array([[s, 0, (s - 1) / 2.0], [0, s, (s - 1) / 2.0], [0, 0, 1.0]])
    M = img_to_fine @ H @ px_to_mm
    fine = cv2.warpPerspective(chart, M, (image_shape[1] * s, image_shape[0] * s),
                               flags=cv2.INTER_AREA if s == 1 else cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=float(background))
    if tilt_deg == (0.0, 0.0) or np.allclose(tilt_deg, 0):
        depth = np.full(fine.shape, float(distance_m))
    else:
        depth = _plane_depth(cam, image_shape, normal, centre, s)
    img = render_depth(fine, depth, lens, f_number, s)
    return img * vignetting_gain(img.shape, f_number, vignetting), H


# --------------------------------------------------------------------------- scenes


def slanted_plane_depth(shape, left_m: float = 0.95, right_m: float = 0.80) -> np.ndarray:
    """Depth of a plane receding linearly across the image (the paper's alphabet sheet,
    sec. III-A: 0.95 m at the left to 0.80 m at the right)."""
    h, w = shape
    return np.broadcast_to(np.linspace(left_m, right_m, w)[None, :], (h, w)).copy()


def text_texture(shape, seed: int = 0, letter_px: int = 40) -> np.ndarray:
    """Black letters on white paper, like the paper's alphabet sheet (Figs. 4-5)."""
    rng = np.random.default_rng(seed)
    h, w = shape
    img = np.full((h, w), 255, np.uint8)
    letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
    scale = letter_px / 22.0
    step = int(letter_px * 0.9)
    for y in range(step, h + step, int(letter_px * 1.3)):
        for x in range(0, w, step):
            ch = letters[rng.integers(len(letters))]
            cv2.putText(img, ch, (x + int(rng.integers(-3, 4)), y), cv2.FONT_HERSHEY_SIMPLEX,
                        scale, 0, max(1, int(scale * 2)), cv2.LINE_AA)
    return 0.05 + 0.9 * img.astype(float) / 255.0


def render_scene(radiance: np.ndarray, depth_m: np.ndarray, lens: Lens, f_number: float, *,
                 occluders=(), vignetting: float = 0.0) -> np.ndarray:
    """Irradiance of a textured surface with a per-pixel depth map (scatter model), and
    fronto-parallel occluders ``(radiance, coverage alpha in [0,1], depth_m)`` in front of
    it, composited far to near with their blurred coverage:
    I = I_behind (1 - alpha conv h) + (alpha L) conv h."""
    img = render_depth(radiance, depth_m, lens, f_number)
    for occ_rad, alpha, occ_depth in sorted(occluders, key=lambda o: -o[2]):
        k = psf_kernel(lens.psf(float(occ_depth), f_number))
        img = img * (1.0 - _blur(alpha, k)) + _blur(alpha * occ_rad, k)
    return img * vignetting_gain(img.shape, f_number, vignetting)


def step_scene(shape, near_m: float = 0.82, far_m: float = 0.93, seed: int = 0):
    """Two textured planes: the right half at ``near_m`` occludes the left at ``far_m``.
    Returns (far radiance, far depth map, occluders, true depth map)."""
    h, w = shape
    far_tex = text_texture(shape, seed)
    near_tex = text_texture(shape, seed + 1, letter_px=30)
    alpha = np.zeros(shape)
    alpha[:, w // 2:] = 1.0
    truth = np.where(alpha > 0.5, near_m, far_m)
    return far_tex, np.full(shape, far_m), ((near_tex, alpha, near_m),), truth


def edges_scene(shape, near_m: float = 0.80, far_m: float = 0.95, seed: int = 0):
    """The paper's scene with various edges (sec. III-B, Figs. 9-11), one band each:

    - top: a soft shadow edge (penumbra, erf profile 6 px wide) on a white plane;
    - middle: an occlusion edge, a dark card in front of a white far plane;
    - bottom: a printed grey ramp edge (linear, 24 px) on a plane.

    The edges are vertical, at the image centre. Each band is its own plane, composited
    as an occluder over the far plane, so band borders are physical occlusions rather
    than seams. Returns (far radiance, far depth map, occluders, true depth map, bands)
    where bands maps an edge name to (row slice, depth that blurs the edge: the shadowed
    plane, the occluding card, the printed plane). ``seed`` is unused (no texture).
    """
    from scipy.special import erf

    h, w = shape
    span = far_m - near_m
    x = np.arange(w) - w / 2.0
    third = h // 3
    rows = {"shadow edge": slice(0, third), "occlusion edge": slice(third, 2 * third),
            "printed grey edge": slice(2 * third, h)}
    back_depth = far_m - 0.1 * span
    profile = {"shadow edge": 0.25 + 0.6 * 0.5 * (1 + erf(x / 6.0)),
               "printed grey edge": np.clip(0.5 + x / 24.0 * 0.6, 0.2, 0.8)}
    plane_depth = {"shadow edge": near_m + 0.6 * span, "printed grey edge": near_m + 0.3 * span,
                   "occlusion edge": near_m + 0.15 * span}
    occluders, truth = [], np.full(shape, back_depth)
    for name, r in rows.items():
        alpha = np.zeros(shape)
        if name == "occlusion edge":
            alpha[r, : w // 2] = 1.0  # the card covers the left half of the band
            rad = np.full(shape, 0.12)
        else:
            alpha[r] = 1.0
            rad = np.broadcast_to(profile[name][None, :], shape).copy()
        occluders.append((rad, alpha, plane_depth[name]))
        truth[alpha > 0.5] = plane_depth[name]
    bands = {k: (rows[k], plane_depth[k]) for k in rows}
    return np.full(shape, 0.85), np.full(shape, back_depth), tuple(occluders), truth, bands


# --------------------------------------------------------------------------- sensor


@dataclass(frozen=True)
class Sensor:
    """Photon-counting sensor: exposure scales as (reference_f_number / f)^2.

    A white surface at ``reference_f_number`` (set it to the larger aperture, so neither
    image clips) collects ``white_fraction`` of the full well.
    """

    full_well_e: float = 20000.0
    read_noise_e: float = 3.0
    bit_depth: int = 16
    black_level_dn: float = 0.0
    reference_f_number: float = 1.3
    white_fraction: float = 0.8
    response: str = "linear"

    @property
    def white_level_dn(self) -> int:
        return 2**self.bit_depth - 1

    def electrons(self, irradiance, f_number):
        return (np.asarray(irradiance) * self.white_fraction * self.full_well_e
                * (self.reference_f_number / f_number) ** 2)


def expose(irradiance, f_number: float, sensor: Sensor, rng: np.random.Generator,
           n_frames: int = 1) -> list[np.ndarray]:
    """Noisy quantized frames: Poisson shot noise + Gaussian read noise, response, clip."""
    from dfdcal.io.response import encode

    if sensor.bit_depth not in (8, 16):
        raise ValueError("bit_depth must be 8 or 16")
    mean_e = np.clip(sensor.electrons(irradiance, f_number), 0, None)
    top = sensor.white_level_dn
    dtype = np.uint8 if sensor.bit_depth == 8 else np.uint16
    frames = []
    for _ in range(n_frames):
        e = rng.poisson(mean_e) + rng.normal(0.0, sensor.read_noise_e, mean_e.shape)
        signal = encode(np.clip(e / sensor.full_well_e, 0, None), sensor.response)
        dn = sensor.black_level_dn + signal * (top - sensor.black_level_dn)
        frames.append(np.clip(np.rint(dn), 0, top).astype(dtype))
    return frames


# --------------------------------------------------------------------------- calibration sets


def read_chart_spec(chart_yaml) -> tuple[Path, tuple[float, float], dict]:
    """(png path, (width_mm, height_mm), spec) of a chart.yaml written by `dfdcal target`
    (read and checked by dfdcal.measure.chart, the one place that knows the chart format)."""
    from dfdcal.io.chartspec import load_spec

    spec = load_spec(chart_yaml)
    return (Path(spec["_dir"]) / spec["png"], (float(spec["width_mm"]), float(spec["height_mm"])),
            spec)


def simulate_calibration(out_dir, chart_yaml, lens: Lens, distances_m, f_numbers=None,
                         sensor: Sensor = Sensor(), n_frames: int = 4, seed: int = 0,
                         image_shape=(480, 640), progress: bool = False, **render_kw) -> Path:
    """Render the chart at every distance and f-number, write noisy frames, the captures
    manifest (``manifest.yaml``) and the ground truth (``truth.json``); return the manifest."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    (out_dir / "cal").mkdir(parents=True, exist_ok=True)
    png, size, _ = read_chart_spec(chart_yaml)
    chart = _load_chart(png)
    cam = lens.camera
    f_numbers = tuple(f_numbers or cam.f_numbers)
    rng = np.random.default_rng(seed)
    captures, truth = [], []
    jobs = [(float(d), float(f)) for d in distances_m for f in f_numbers]
    for d, f in tqdm(jobs, desc="simulate captures", disable=not progress, unit="capture"):
        img, H = render_chart(chart, size, lens, d, f, image_shape, **render_kw)
        stem = f"d{d:.4f}_f{f:g}"
        names = []
        for i, frame in enumerate(expose(img, f, sensor, rng, n_frames)):
            name = f"cal/{stem}_{i:02d}.png"
            write_image(out_dir / name, frame)
            names.append(name)
        captures.append(CaptureSpec(stem, (f"cal/{stem}_*.png",), d, f))
        truth.append({"name": stem, "distance_m": d, "f_number": f,
                      "blur_radius_px": abs(float(cam.blur_radius_px(d, f))),
                      "lsf_variance_px2": lens.psf(d, f).lsf_variance_px2(),
                      "homography": H.tolist()})
    target = Path(chart_yaml).resolve()
    manifest = out_dir / "manifest.yaml"
    dump_manifest(manifest, cam, captures, target=target, response=sensor.response,
                  black_level=sensor.black_level_dn, white_level=sensor.white_level_dn)
    (out_dir / "truth.json").write_text(json.dumps(
        {"lens": repr(lens), "sensor": asdict(sensor), "captures": truth}, indent=1))
    return manifest


SCENES = ("slanted", "step", "edges")


def scene_truth(kind: str, shape, seed: int = 0, near_m: float = 0.80, far_m: float = 0.95):
    """(radiance, depth map to render, occluders, true depth map) of a named scene:
    'slanted' = the paper's alphabet sheet, far_m at the left to near_m at the right
    (sec. III-A); 'step' = a near plane occluding a far one, 15 % inside the range
    (an occlusion edge, sec. III-B); 'edges' = shadow, occlusion and grey ramp edges
    (sec. III-B, see ``edges_scene``)."""
    if kind == "slanted":
        depth = slanted_plane_depth(shape, far_m, near_m)
        return text_texture(shape, seed), depth, (), depth
    if kind == "step":
        inset = 0.15 * (far_m - near_m)
        return step_scene(shape, near_m + inset, far_m - inset, seed)
    if kind == "edges":
        return edges_scene(shape, near_m, far_m, seed)[:4]
    raise InputError(f"scene {kind!r} is not one of {', '.join(SCENES)}")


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
    """Write image1.png (f_1), image2.png (f_2), depth_true.tiff and scene.yaml; return paths."""
    from dfdcal.io.images import write_float_map

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    radiance, depth, occ, truth = scene_truth(kind, image_shape, seed, near_m, far_m)
    i1, i2 = simulate_pair(radiance, depth, lens, sensor, np.random.default_rng(seed), n_frames,
                           occ, vignetting)
    dtype = np.uint8 if sensor.bit_depth == 8 else np.uint16
    paths = {"image1": out_dir / "image1.png", "image2": out_dir / "image2.png",
             "depth_true": out_dir / "depth_true.tiff", "scene": out_dir / "scene.yaml"}
    for key, img in (("image1", i1), ("image2", i2)):
        write_image(paths[key], np.rint(img).astype(dtype))
    write_float_map(paths["depth_true"], truth)
    cam = lens.camera
    paths["scene"].write_text(yaml.safe_dump({
        "scene": kind, "lens": repr(lens), "image1": "image1.png", "image2": "image2.png",
        "f_number_1": cam.f_numbers[0], "f_number_2": cam.f_numbers[1],
        "depth_true": "depth_true.tiff", "frames_averaged": n_frames,
        "sensor": asdict(sensor), "vignetting": vignetting}, sort_keys=False))
    return paths
