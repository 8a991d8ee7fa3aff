"""A printed chart seen by a thin-lens camera: its pose, its depth, its rendered irradiance.

Geometry: a plane at distance D_o is imaged with magnification D_i / D_o (chief ray through
the lens centre, D_i from the lens law eq. 6), i.e. a pinhole of focal length D_i. A chart
of known physical size therefore lands on a known pixel footprint: at the reference camera
a 640 x 480 sensor (12 um) sees about 117 x 88 mm at 0.80 m and 139 x 104 mm at 0.95 m.
Defocus is then the scatter model of :mod:`dfdcal.simulate.render`, with each pixel's own
plane depth for a tilted chart.
"""

from __future__ import annotations

import cv2
import numpy as np

from dfdcal.errors import InputError
from dfdcal.optics.camera import Camera
from dfdcal.optics.lens import Lens
from dfdcal.simulate.render import render_depth
from dfdcal.simulate.sensor import vignetting_gain

#: Full scale of a 16-bit chart image (an image brighter than 8-bit white is 16 bit).
WHITE_16BIT = 65535.0
#: Full scale of an 8-bit chart image.
WHITE_8BIT = 255.0


def load_chart(chart_png) -> np.ndarray:
    """Chart reflectance in [0, 1] from an array or an 8/16-bit grey image file."""
    if isinstance(chart_png, np.ndarray):
        img = chart_png.astype(np.float64)
    else:
        img = cv2.imread(str(chart_png), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
        if img is None:
            raise InputError(f"{chart_png}: chart image not readable")
        img = img.astype(np.float64)
    if img.max() > 1.0:
        img = img / (WHITE_16BIT if img.max() > WHITE_8BIT else WHITE_8BIT)
    return img


def _rotation(rotation_deg, tilt_deg):
    """R = R_z(rotation) R_y(tilt y) R_x(tilt x): tilts first, then about the optical axis."""
    ax, ay = np.radians(tilt_deg)
    az = np.radians(rotation_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _pixels_per_unit(camera: Camera) -> float:
    """Pinhole focal length in pixels, D_i P (eq. 6, 15): image px per unit of X / Z."""
    return camera.sensor_distance_m / camera.pixel_pitch_m


def chart_pose(camera: Camera, chart_size_mm, distance_m, image_shape, rotation_deg=0.0,
               tilt_deg=(0.0, 0.0), center_offset_px=(0.0, 0.0)):
    """Homography chart-mm -> image px and the chart plane in camera coordinates.

    The chart's centre lies on the ray through the image centre + ``center_offset_px`` at
    depth ``distance_m``; the chart is rotated about the optical axis by ``rotation_deg``
    and tilted by ``tilt_deg`` = (about x, about y). Pixel centres are at integers.

    Returns
    -------
    H : ndarray
        3x3 homography, chart mm (x right, y down, origin top-left) -> image px.
    normal, centre : ndarray
        The plane's unit normal and its centre (m), camera coordinates.
    """
    h, w = image_shape
    k = _pixels_per_unit(camera)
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


def plane_depth(camera: Camera, image_shape, normal, centre, supersample):
    """Depth Z of the plane n . X = n . c along each (fine) pixel's ray (u / k, v / k, 1)."""
    h, w = image_shape
    s = supersample
    k = _pixels_per_unit(camera)
    v, u = np.mgrid[:h * s, :w * s]
    u = (u + 0.5) / s - 0.5 - (w - 1) / 2.0
    v = (v + 0.5) / s - 0.5 - (h - 1) / 2.0
    rays = np.stack([u / k, v / k, np.ones_like(u, dtype=float)])
    return float(normal @ centre) / np.tensordot(normal, rays, axes=1)


def render_chart(chart_png, chart_size_mm, lens: Lens, distance_m: float, f_number: float,
                 image_shape=(480, 640), *, rotation_deg=0.0, tilt_deg=(0.0, 0.0),
                 center_offset_px=(0.0, 0.0), supersample=4, background=0.5, vignetting=0.0):
    """Irradiance image (white = 1 before vignetting) of a chart at ``distance_m``.

    The chart is warped onto a grid ``supersample`` times finer than the pixels, blurred
    by the scatter model (:func:`dfdcal.simulate.render.render_depth`; a tilted chart with
    each pixel's own plane depth) and block-averaged to pixels. ``background`` is the
    reflectance around the chart: a number, or an ``image_shape`` image on the chart's
    plane (:func:`dfdcal.simulate.stress.clutter`). ``vignetting`` applies
    :func:`dfdcal.simulate.sensor.vignetting_gain`.

    Returns
    -------
    image : ndarray
        Irradiance at pixel resolution.
    H : ndarray
        3x3 homography chart-mm -> image px (:func:`chart_pose`).
    """
    cam = lens.camera
    chart = load_chart(chart_png)
    H, normal, centre = chart_pose(cam, chart_size_mm, distance_m, image_shape, rotation_deg,
                                   tilt_deg, center_offset_px)
    s = int(supersample)
    hc, wc = chart.shape
    px_to_mm = np.array([[chart_size_mm[0] / wc, 0, 0.5 * chart_size_mm[0] / wc],
                         [0, chart_size_mm[1] / hc, 0.5 * chart_size_mm[1] / hc], [0, 0, 1.0]])
    img_to_fine = np.array([[s, 0, (s - 1) / 2.0], [0, s, (s - 1) / 2.0], [0, 0, 1.0]])
    M = img_to_fine @ H @ px_to_mm
    bg = np.asarray(background, float)
    fine = cv2.warpPerspective(chart, M, (image_shape[1] * s, image_shape[0] * s),
                               flags=cv2.INTER_AREA if s == 1 else cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT,
                               borderValue=float(bg) if bg.ndim == 0 else np.nan)
    if bg.ndim:     # a background image (pixel resolution) on the chart's plane
        fine = np.where(np.isnan(fine), np.repeat(np.repeat(bg, s, 0), s, 1), fine)
    if tilt_deg == (0.0, 0.0) or np.allclose(tilt_deg, 0):
        depth = np.full(fine.shape, float(distance_m))
    else:
        depth = plane_depth(cam, image_shape, normal, centre, s)
    img = render_depth(fine, depth, lens, f_number, s)
    return img * vignetting_gain(img.shape, f_number, vignetting), H
