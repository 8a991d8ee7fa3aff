"""Edge charts for slanted-edge LSF measurement: design, layout and rendering (`dfdcal target`).

Chart coordinates are millimetres, origin at the chart's top-left corner, x right, y down.

Layout, sized for a maximum blur radius R (pixels at the chart's intended distance, where
one pixel covers ``mm_per_px`` on the chart; `dfdcal plan` gives R at the near end of the
calibration distances at the larger aperture):

* an nx x ny grid of large dark rectangles on white, rotated by ``slant_deg``, so every
  rectangle gives two near-vertical and two near-horizontal slanted edges;
* each edge is measured in a strip of half-width ``roi_half_width = 2.25 R + 4 px`` across
  it (several blur radii either side, so the ESF settles), over its length minus
  ``end_trim = R + 2 px + roi_half_width tan(slant)`` at each end (the corners' blur);
* every other feature (other rectangles, markers, the chart border, beyond which the
  background is unknown) keeps a clearance of ``roi_half_width + R + 2 px`` from an edge;
* three ArUco markers (opencv-contrib ``cv2.aruco``) sit in the top-left, top-right and
  bottom-left corners, inside the border margin; the bottom-right corner stays empty.

The spec (chart.yaml) is read and written by :mod:`dfdcal.io.chartspec`, the printable PDF
drawn by :mod:`dfdcal.plots.chart`, and the chart found in a photograph by
:mod:`dfdcal.measure.detect`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from dfdcal.errors import InputError
from dfdcal.io.atomic import output_dir
from dfdcal.io.chartspec import FORMAT, FORMAT_VERSION, write_spec
from dfdcal.io.images import write_image
from dfdcal.optics.plan import plan_range

#: ArUco dictionary of the markers (4 x 4 bits: big cells, so they decode under mild blur).
ARUCO_DICT = "DICT_4X4_50"
MARKER_CELLS = 6          # 4 x 4 bits plus the one-cell black border
#: Strip half-width across an edge: ROI_SCALE R + ROI_PAD_PX, several blur radii either side
#: so the ESF settles (the measurement's window needs about 1.1 R + 1 px plus its taper).
ROI_SCALE, ROI_PAD_PX = 2.25, 4.0
#: Margin (px) beyond the blur radius at the ends of an edge and around every feature.
TRIM_PAD_PX = 2.0
CLEAR_PAD_PX = 2.0
#: Shortest measured edge length (px): enough rows for the edge fit and the 1/4-px bins.
MIN_ROI_LENGTH_PX = 40.0
#: Largest grid of rectangles tried each way (the grid that measures most edge rows wins).
MAX_GRID = 6
#: Accepted chart resolutions (dpi) and edge slants (deg; ISO 12233 uses about 5, near 0
#: the pixel phases do not spread).
MIN_DPI, MAX_DPI = 50, 2400
SLANT_RANGE_DEG = (2.0, 10.0)


def _rot(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


@dataclass(frozen=True)
class ChartDesign:
    """Physical chart parameters; everything else follows from them (``layout``).

    ``mm_per_px`` is the chart distance one image pixel covers at ``intended_distance_m``
    (pixel pitch / magnification); the ``*_mm`` properties are the layout's sizes on the chart.
    """

    width_mm: float
    height_mm: float
    max_blur_radius_px: float
    mm_per_px: float
    intended_distance_m: float
    slant_deg: float = 5.0
    dpi: int = 600

    @property
    def blur_mm(self):
        return self.max_blur_radius_px * self.mm_per_px

    @property
    def roi_half_width_mm(self):
        return (ROI_SCALE * self.max_blur_radius_px + ROI_PAD_PX) * self.mm_per_px

    @property
    def clearance_mm(self):
        return self.roi_half_width_mm + self.blur_mm + CLEAR_PAD_PX * self.mm_per_px

    @property
    def end_trim_mm(self):
        return (self.blur_mm + TRIM_PAD_PX * self.mm_per_px
                + self.roi_half_width_mm * np.tan(np.radians(self.slant_deg)))


def _rect_sides(cell_w, cell_h, slant):
    """Sides (sx, sy) of a rectangle rotated by ``slant`` whose bounding box is the cell."""
    c, s = np.cos(np.radians(slant)), np.sin(np.radians(slant))
    return np.linalg.solve(np.array([[c, s], [s, c]]), np.array([cell_w, cell_h]))


def _check_design(d: ChartDesign) -> None:
    if not (d.width_mm > 0 and d.height_mm > 0):
        raise InputError(f"--width-mm/--height-mm must be positive, got "
                         f"{d.width_mm:g} x {d.height_mm:g}")
    if not MIN_DPI <= d.dpi <= MAX_DPI:
        raise InputError(f"--dpi {d.dpi}: use {MIN_DPI}-{MAX_DPI} (300-600 for printing)")
    if not d.max_blur_radius_px > 0:
        raise InputError(f"--max-blur-px {d.max_blur_radius_px:g}: must be positive")
    if not SLANT_RANGE_DEG[0] <= d.slant_deg <= SLANT_RANGE_DEG[1]:
        raise InputError(f"--slant-deg {d.slant_deg}: use 2-10 deg (ISO 12233 uses about 5; "
                         "near 0 the pixel phases do not spread)")


def _grid(d: ChartDesign):
    """The nx x ny grid (up to MAX_GRID each way) that measures the most edge rows:
    (nx, ny, cell width, cell height, rectangle sides sx, sy)."""
    C, T = d.clearance_mm, d.end_trim_mm
    need = 2 * T + MIN_ROI_LENGTH_PX * d.mm_per_px
    best = None
    for nx in range(1, MAX_GRID + 1):
        for ny in range(1, MAX_GRID + 1):
            cw = (d.width_mm - (nx + 1) * C) / nx
            ch = (d.height_mm - (ny + 1) * C) / ny
            if cw <= 0 or ch <= 0:
                continue
            sx, sy = _rect_sides(cw, ch, d.slant_deg)
            if min(sx, sy) < max(need, C):
                continue
            rows = 2 * nx * ny * ((sx - 2 * T) + (sy - 2 * T)) / d.mm_per_px  # edge rows measured
            if best is None or rows > best[0]:
                best = (rows, nx, ny, cw, ch, sx, sy)
    if best is None:
        raise InputError(
            f"chart {d.width_mm:g} x {d.height_mm:g} mm is too small for a blur radius of "
            f"{d.max_blur_radius_px:.1f} px ({d.blur_mm:.1f} mm on the chart): one rectangle needs "
            f"about {2 * C + max(need, C) * 1.1:.0f} mm each way; make the chart larger or plan "
            "for a smaller blur")
    return best[1:]


def _edges(corners, rect_id, first_id, T):
    """The four edges of a rectangle (clockwise corners), each with its measured segment
    (trimmed by ``T`` at both ends) and the normal towards the light side."""
    edges = []
    for k in range(4):
        p0, p1 = corners[k], corners[(k + 1) % 4]
        u = (p1 - p0) / np.linalg.norm(p1 - p0)
        n_out = np.array([u[1], -u[0]])     # clockwise corners: outward normal
        vertical = abs(u[1]) > abs(u[0])
        edges.append({
            "id": first_id + k, "rect": rect_id,
            "p0_mm": p0.round(6).tolist(), "p1_mm": p1.round(6).tolist(),
            "roi_p0_mm": (p0 + T * u).round(6).tolist(),
            "roi_p1_mm": (p1 - T * u).round(6).tolist(),
            "normal_to_light": n_out.round(9).tolist(),
            "dark_side": "right",   # walking p0 -> p1 (y down): rectangle on the right
            "orientation": "vertical" if vertical else "horizontal"})
    return edges


def _markers(d: ChartDesign):
    """Markers in three corners, inside the border margin, one quiet cell around each; the
    ids (a triple from the dictionary) follow from the design, so charts differ."""
    cell = d.clearance_mm / (MARKER_CELLS + 2)
    M = MARKER_CELLS * cell
    base = 3 * (zlib.crc32(f"{d.width_mm:g}x{d.height_mm:g}/{d.max_blur_radius_px:.2f}/"
                           f"{d.slant_deg:g}".encode()) % 16)
    origins = [(cell, cell), (d.width_mm - cell - M, cell), (cell, d.height_mm - cell - M)]
    markers = [{"id": base + k, "corners_mm": np.round([[x0, y0], [x0 + M, y0], [x0 + M, y0 + M],
                                                        [x0, y0 + M]], 6).tolist()}
               for k, (x0, y0) in enumerate(origins)]
    return markers, cell


def layout(design: ChartDesign) -> dict:
    """Rectangles, edges and markers of a chart (the content of chart.yaml)."""
    d = design
    _check_design(d)
    C, T = d.clearance_mm, d.end_trim_mm
    nx, ny, cw, ch, sx, sy = _grid(d)
    R = _rot(d.slant_deg)
    half = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2.0   # TL TR BR BL
    rects, edges = [], []
    for j in range(ny):
        for i in range(nx):
            centre = np.array([C + i * (cw + C) + cw / 2, C + j * (ch + C) + ch / 2])
            corners = centre + half @ R.T
            rects.append({"id": len(rects), "corners_mm": corners.round(6).tolist()})
            edges += _edges(corners, rects[-1]["id"], len(edges), T)
    markers, cell = _markers(d)
    return {"nx": nx, "ny": ny, "rects": rects, "edges": edges, "markers": markers,
            "marker_cell_mm": cell}


def chart_spec(design: ChartDesign, png_name="chart.png", pdf_name="chart.pdf") -> dict:
    """The chart.yaml content of a design: id, sizes, design values, markers, rectangles
    and edges, rounded as written (:func:`dfdcal.io.chartspec.write_spec`)."""
    d = design
    lay = layout(d)
    chart_id = (f"dfdcal-{d.width_mm:g}x{d.height_mm:g}mm-R{d.max_blur_radius_px:.1f}px-"
                f"s{d.slant_deg:g}-m{lay['markers'][0]['id']}")
    r = lambda v: round(float(v), 6)  # noqa: E731
    return {
        "chart_id": chart_id, "format": FORMAT, "format_version": FORMAT_VERSION,
        "width_mm": r(d.width_mm), "height_mm": r(d.height_mm),
        "png": png_name, "pdf": pdf_name, "dpi": int(d.dpi), "slant_deg": r(d.slant_deg),
        "coordinates": "mm, origin top-left of the chart, x right, y down",
        "max_blur_radius_px": r(d.max_blur_radius_px), "max_blur_radius_mm": r(d.blur_mm),
        "intended_distance_m": r(d.intended_distance_m), "mm_per_px": r(d.mm_per_px),
        "size_px_at_intended_distance": [r(d.width_mm / d.mm_per_px), r(d.height_mm / d.mm_per_px)],
        "roi_half_width_mm": r(d.roi_half_width_mm), "end_trim_mm": r(d.end_trim_mm),
        "clearance_mm": r(d.clearance_mm),
        "aruco_dictionary": ARUCO_DICT, "marker_cell_mm": r(lay["marker_cell_mm"]),
        "markers": lay["markers"], "rectangles": lay["rects"], "edges": lay["edges"],
    }



def aruco_dictionary():
    """The markers' ArUco dictionary (``ARUCO_DICT``)."""
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICT))


def marker_bits(marker_id: int) -> np.ndarray:
    """MARKER_CELLS x MARKER_CELLS array, 1 = black cell (border included)."""
    img = cv2.aruco.generateImageMarker(aruco_dictionary(), int(marker_id), MARKER_CELLS)
    return (img < 128).astype(np.uint8)


def marker_cells(spec):
    """Black cells of every marker as axis-aligned boxes (x0, y0, x1, y1) in mm."""
    cell = spec["marker_cell_mm"]
    for m in spec["markers"]:
        x0, y0 = m["corners_mm"][0]
        for r, c in zip(*np.nonzero(marker_bits(m["id"]))):
            yield (x0 + c * cell, y0 + r * cell, x0 + (c + 1) * cell, y0 + (r + 1) * cell)


def rasterize(spec, dpi=None) -> np.ndarray:
    """Chart image (uint8, 255 = white) with area-coverage antialiasing at ``dpi``; pixel
    (i, j) covers mm [j, j+1] x [i, i+1] times the dot size (the simulator's convention)."""
    dpi = dpi or spec["dpi"]
    w = int(round(spec["width_mm"] / 25.4 * dpi))
    h = int(round(spec["height_mm"] / 25.4 * dpi))
    sx, sy = spec["width_mm"] / w, spec["height_mm"] / h
    dark = np.zeros((h, w))
    for rect in spec["rectangles"]:
        P = np.asarray(rect["corners_mm"])
        x0, y0 = np.floor(P.min(0) / (sx, sy)).astype(int) - 1
        x1, y1 = np.ceil(P.max(0) / (sx, sy)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        X, Y = (xx + 0.5) * sx, (yy + 0.5) * sy
        cov = np.ones(X.shape)
        for k in range(4):
            p, q = P[k], P[(k + 1) % 4]
            u = (q - p) / np.linalg.norm(q - p)
            inside = (X - p[0]) * (-u[1]) + (Y - p[1]) * u[0]     # > 0 inside (clockwise)
            footprint = abs(u[0]) * sy + abs(u[1]) * sx            # dot width across the edge
            cov *= np.clip(0.5 + inside / footprint, 0.0, 1.0)
        dark[y0:y1, x0:x1] = np.maximum(dark[y0:y1, x0:x1], cov)
    xs = np.arange(w + 1) * sx
    ys = np.arange(h + 1) * sy
    for (a0, b0, a1, b1) in marker_cells(spec):
        cx = np.clip(np.minimum(xs[1:], a1) - np.maximum(xs[:-1], a0), 0, None) / sx
        cy = np.clip(np.minimum(ys[1:], b1) - np.maximum(ys[:-1], b0), 0, None) / sy
        jx, jy = np.nonzero(cx)[0], np.nonzero(cy)[0]
        dark[np.ix_(jy, jx)] += np.outer(cy[jy], cx[jx])
    return np.rint(255 * (1 - np.clip(dark, 0, 1))).astype(np.uint8)


def write_chart(out_dir, design: ChartDesign) -> dict:
    """chart.png and chart.yaml in ``out_dir``; returns the spec. The printable vector
    chart (``spec["pdf"]``) is drawn from the spec by :func:`dfdcal.plots.chart.write_chart_pdf`."""
    out_dir = output_dir(out_dir)
    spec = chart_spec(design)
    write_image(out_dir / spec["png"], rasterize(spec))
    write_spec(out_dir / "chart.yaml", spec)
    return spec


def design_for_camera(camera, near_m, far_m, width_mm, height_mm, slant_deg=5.0, dpi=600,
                      max_blur_px=None) -> ChartDesign:
    """A design for the largest blur `dfdcal plan` predicts over the calibration distances
    (larger aperture), at the distance where it occurs (eq. 7, 15; magnification D_i/D_o)."""
    plan = plan_range(camera, near_m, far_m)
    dists = np.asarray(plan.calibration_distances_m)
    radii = np.abs(camera.blur_radius_px(dists, camera.f_numbers[1]))
    k = int(np.argmax(radii))
    mm_per_px = camera.pixel_pitch_m / camera.magnification(dists[k]) * 1e3
    return ChartDesign(width_mm, height_mm, float(max_blur_px or radii[k]), float(mm_per_px),
                       float(dists[k]), slant_deg, dpi)


