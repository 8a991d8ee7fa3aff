"""What real chart photographs do that a clean render does not: a stress corpus for detection.

Each function changes one thing about a capture, at the stage of image formation where it
happens:

* on the printed chart: :func:`occlude_markers` covers part of chosen markers (a sticker,
  a glare patch, a finger), so 0, 1 or 2 of 3 decode while the rectangles stay clean;
* around the chart: :func:`clutter` paints other dark rectangles on the background (on the
  chart's plane, so they blur with it);
* in the light: :func:`illumination` multiplies the irradiance by a linear ramp of a given
  max/min ratio (uneven lighting);
* in the frame: :func:`render_framed` renders a larger field and crops it, so a chart cut
  by the image border is blurred by what lies beyond the border (the renderer's edge
  replication would otherwise invent it);
* in the camera: :func:`jpeg` round-trips 8-bit frames through a JPEG encoder (OpenCV's
  libjpeg), :func:`to_luminance` combines linear RGB with the Rec. 709 weights.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dfdcal.io.response import linearize
from dfdcal.optics.lens import Lens
from dfdcal.simulate.chart import chart_pose, render_chart
from dfdcal.simulate.sensor import Sensor, expose

#: Rec. 709 / sRGB luminance weights of linear R, G, B.
LUMA_709 = (0.2126, 0.7152, 0.0722)


def occlude_markers(chart: np.ndarray, spec, ids, fraction=0.5, value=1.0) -> np.ndarray:
    """Chart reflectance with the lower-right ``fraction`` (of each side) of the markers
    ``ids`` painted ``value`` (white: a sticker or glare); the rectangles are untouched."""
    out = np.array(chart, float, copy=True)
    hc, wc = out.shape
    sx, sy = wc / spec["width_mm"], hc / spec["height_mm"]
    for m in spec["markers"]:
        if m["id"] not in ids:
            continue
        (x0, y0), (x1, y1) = np.min(m["corners_mm"], 0), np.max(m["corners_mm"], 0)
        xa, ya = x1 - fraction * (x1 - x0), y1 - fraction * (y1 - y0)
        out[int(ya * sy):int(np.ceil(y1 * sy)), int(xa * sx):int(np.ceil(x1 * sx))] = value
    return out


def clutter(shape, rng: np.random.Generator, n=6, size_px=(20, 80), level=0.5,
            dark=(0.03, 0.15)) -> np.ndarray:
    """A background of grey ``level`` with ``n`` dark, randomly rotated rectangles
    (reflectance in ``dark``) of sides in ``size_px``: things a chart detector must not
    take for the chart's rectangles."""
    img = np.full(shape, float(level))
    h, w = shape
    for _ in range(n):
        c = (rng.uniform(0, w), rng.uniform(0, h))
        box = cv2.boxPoints((c, tuple(rng.uniform(*size_px, 2)), rng.uniform(0, 180)))
        cv2.fillPoly(img, [np.rint(box).astype(np.int32)], float(rng.uniform(*dark)))
    return img


def illumination(shape, ratio=2.0, angle_deg=0.0) -> np.ndarray:
    """Gain ramp, linear along ``angle_deg`` across the image, from 2/(1+ratio) to
    2 ratio/(1+ratio) (mean 1, max/min = ``ratio``)."""
    h, w = shape
    y, x = np.mgrid[:h, :w]
    t = np.radians(angle_deg)
    s = (x - (w - 1) / 2) * np.cos(t) + (y - (h - 1) / 2) * np.sin(t)
    s = s / max(np.abs(s).max(), 1e-12)
    return 1.0 + (ratio - 1.0) / (ratio + 1.0) * s


def render_framed(chart, chart_size_mm, lens: Lens, distance_m, f_number, image_shape,
                  margin_px: int, background=0.5, **pose):
    """:func:`dfdcal.simulate.chart.render_chart` on a field ``margin_px`` larger on every
    side, cropped to ``image_shape``: what lies beyond the border is rendered, not
    replicated. ``background`` may be an image of the larger field (:func:`clutter`).
    Returns (irradiance, H chart-mm -> px of the cropped image)."""
    m = int(margin_px)
    big = (image_shape[0] + 2 * m, image_shape[1] + 2 * m)
    img, H = render_chart(chart, chart_size_mm, lens, distance_m, f_number, big,
                          background=background, **pose)
    shift = np.array([[1.0, 0, -m], [0, 1, -m], [0, 0, 1]])
    return img[m:m + image_shape[0], m:m + image_shape[1]], shift @ H


def jpeg(frame: np.ndarray, quality=85) -> np.ndarray:
    """An 8-bit (grey or RGB) frame encoded as JPEG at ``quality`` and decoded again."""
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)


def to_luminance(rgb: np.ndarray) -> np.ndarray:
    """Relative luminance of linear RGB (last axis), Rec. 709 weights."""
    return np.asarray(rgb, float) @ np.asarray(LUMA_709)


#: Gains of R, G, B under warm (tungsten-like) light, and the per-channel blur scale of a
#: lens with longitudinal colour (red and blue focus on either side of green), emulated by
#: scaling the f-number (blur ~ 1/f) so that the geometry stays that of the green channel.
WARM_LIGHT = (1.0, 0.8, 0.5)
COLOUR_BLUR_SCALE = (1.15, 1.0, 0.85)
#: Field rendered beyond every border (px): blur from outside the frame is real.
FRAME_MARGIN_PX = 32


@dataclass(frozen=True)
class StressCase:
    """One capture of the stress corpus (module docstring): pose, blur (distance,
    f-number), markers covered, clutter, light ratio, noise, JPEG and colour."""

    name: str
    distance_m: float
    f_number: float
    rotation_deg: float = 0.0
    tilt_deg: tuple[float, float] = (0.0, 0.0)
    offset_px: tuple[float, float] = (0.0, 0.0)
    occluded: int = 0                 # markers covered (of 3), the last ones first
    clutter: int = 0                  # dark rectangles on the background
    light_ratio: float = 1.0          # max/min of the illumination ramp
    full_well_e: float = 20000.0      # fewer electrons: more shot noise
    jpeg_quality: int | None = None   # 8-bit sRGB frames through JPEG at this quality
    colour: bool = False              # RGB under warm light, per-channel blur, luminance


def stress_capture(case: StressCase, chart: np.ndarray, spec, lens: Lens, image_shape,
                   rng: np.random.Generator, n_frames=2, supersample=3):
    """The linear image (mean of ``n_frames``, white = 1) of one stress case and the true
    homography chart-mm -> px (:func:`dfdcal.simulate.chart.chart_pose`)."""
    ids = [m["id"] for m in spec["markers"]][::-1][:case.occluded]
    refl = occlude_markers(chart, spec, ids)
    big = (image_shape[0] + 2 * FRAME_MARGIN_PX, image_shape[1] + 2 * FRAME_MARGIN_PX)
    bg = clutter(big, rng, case.clutter) if case.clutter else 0.5
    size = (spec["width_mm"], spec["height_mm"])
    pose = {"rotation_deg": case.rotation_deg, "tilt_deg": case.tilt_deg,
            "center_offset_px": case.offset_px, "supersample": supersample}
    channels = range(3) if case.colour else [1]
    irr = []
    for c in channels:
        f = case.f_number * (COLOUR_BLUR_SCALE[c] if case.colour else 1.0)
        img, H = render_framed(refl, size, lens, case.distance_m, f, image_shape,
                               FRAME_MARGIN_PX, bg, **pose)
        irr.append(img * (WARM_LIGHT[c] if case.colour else 1.0))
    irr = np.stack(irr, -1) * illumination(image_shape, case.light_ratio)[..., None]
    return _expose(irr, case, rng, n_frames), H


def _expose(irr, case: StressCase, rng, n_frames):
    """Frames of the irradiance (H x W x channels) through the sensor (and JPEG), back to a
    linear image; colour -> Rec. 709 luminance of the linear channels."""
    jpg = case.jpeg_quality is not None
    sensor = Sensor(full_well_e=case.full_well_e, reference_f_number=case.f_number,
                    white_fraction=0.6, bit_depth=8 if jpg else 16,
                    response="srgb" if jpg else "linear")
    frames = [np.stack(ch, -1) for ch in zip(*(expose(irr[..., c], case.f_number, sensor, rng,
                                                      n_frames) for c in range(irr.shape[-1])))]
    if jpg:
        frames = [jpeg(fr if fr.shape[-1] == 3 else fr[..., 0], case.jpeg_quality) for fr in frames]
        frames = [fr.reshape(irr.shape) for fr in frames]
    lin = np.mean([linearize(fr, sensor.response, 0.0, sensor.white_level_dn) for fr in frames], 0)
    return to_luminance(lin) if lin.shape[-1] == 3 else lin[..., 0]


def depth_at(case: StressCase, spec, camera, image_shape, xy) -> np.ndarray:
    """True depth (m) of the chart plane along the rays of image points ``xy`` (px) of a
    :func:`stress_capture` image: the pose of :func:`dfdcal.simulate.chart.chart_pose`."""
    big = (image_shape[0] + 2 * FRAME_MARGIN_PX, image_shape[1] + 2 * FRAME_MARGIN_PX)
    _, normal, centre = chart_pose(camera, (spec["width_mm"], spec["height_mm"]),
                                   case.distance_m, big, case.rotation_deg, case.tilt_deg,
                                   case.offset_px)
    k = camera.sensor_distance_m / camera.pixel_pitch_m
    p = np.atleast_2d(np.asarray(xy, float)) - ((image_shape[1] - 1) / 2, (image_shape[0] - 1) / 2)
    rays = np.column_stack([p / k, np.ones(len(p))])
    return float(normal @ centre) / (rays @ normal)


def true_mtf(case: StressCase, lens: Lens, depth_m, freq, angle_rad) -> np.ndarray:
    """The MTF an edge at ``depth_m`` should measure along its normal ``angle_rad``: the
    true PSF's OTF (pixel aperture included) sliced along the normal, which is the
    transfer of the edge's LSF (its projection). In colour, the luminance LSF is the
    weighted sum of the channels' LSFs, so its OTF is the weighted sum of theirs."""
    fx, fy = np.asarray(freq) * np.cos(angle_rad), np.asarray(freq) * np.sin(angle_rad)
    if not case.colour:
        return np.abs(lens.psf(depth_m, case.f_number).transfer(fx, fy))
    w = np.asarray(LUMA_709) * np.asarray(WARM_LIGHT)
    otf = sum(wc * lens.psf(depth_m, case.f_number * s).transfer(fx, fy)
              for wc, s in zip(w, COLOUR_BLUR_SCALE))
    return np.abs(otf) / w.sum()
