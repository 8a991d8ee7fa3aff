"""Edge charts for slanted-edge LSF measurement: generation (`dfdcal target`) and detection.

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

Under a blur of 20 px the markers' bits vanish. Detection therefore locates the chart by
the rectangles, whose straight edges survive any blur (the 50 % contour of a blurred
straight edge is the edge itself for a symmetric PSF): threshold, fit lines to the sides,
intersect them into corners and fit the homography chart-mm -> image px. The markers, when
they decode, give identity and orientation directly; when they do not, the grid's symmetric
alternatives are told apart by correlating the blurred, warped chart image (in which the
markers are still dark blobs in three of the four corners) with the capture. A spec that
does not match the chart in the image is caught by marker ids not on the chart, a low
template correlation, rectangles missing from where the homography puts them, or an image
scale more than 20 % off what the capture's distance and the camera predict.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from dfdcal.io.atomic import atomic_path
from dfdcal.errors import InputError

ARUCO_DICT = "DICT_4X4_50"
MARKER_CELLS = 6          # 4 x 4 bits plus the one-cell black border
ROI_SCALE, ROI_PAD_PX = 2.25, 4.0
TRIM_PAD_PX = 2.0
CLEAR_PAD_PX = 2.0
MIN_ROI_LENGTH_PX = 40.0
FOOTER_MM = 14.0


def _rot(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


@dataclass(frozen=True)
class ChartDesign:
    """Physical chart parameters; everything else follows from them (``layout``)."""

    width_mm: float
    height_mm: float
    max_blur_radius_px: float
    mm_per_px: float
    intended_distance_m: float
    slant_deg: float = 5.0
    dpi: int = 600

    @property
    def px(self):
        return self.mm_per_px

    @property
    def blur_mm(self):
        return self.max_blur_radius_px * self.px

    @property
    def roi_half_width_mm(self):
        return (ROI_SCALE * self.max_blur_radius_px + ROI_PAD_PX) * self.px

    @property
    def clearance_mm(self):
        return self.roi_half_width_mm + self.blur_mm + CLEAR_PAD_PX * self.px

    @property
    def end_trim_mm(self):
        return (self.blur_mm + TRIM_PAD_PX * self.px
                + self.roi_half_width_mm * np.tan(np.radians(self.slant_deg)))


def _rect_sides(cell_w, cell_h, slant):
    """Sides (sx, sy) of a rectangle rotated by ``slant`` whose bounding box is the cell."""
    c, s = np.cos(np.radians(slant)), np.sin(np.radians(slant))
    return np.linalg.solve(np.array([[c, s], [s, c]]), np.array([cell_w, cell_h]))


def layout(design: ChartDesign) -> dict:
    """Rectangles, edges and markers of a chart (the content of chart.yaml)."""
    d = design
    if not (d.width_mm > 0 and d.height_mm > 0):
        raise InputError(f"--width-mm/--height-mm must be positive, got "
                         f"{d.width_mm:g} x {d.height_mm:g}")
    if not 50 <= d.dpi <= 2400:
        raise InputError(f"--dpi {d.dpi}: use 50-2400 (300-600 for printing)")
    if not d.max_blur_radius_px > 0:
        raise InputError(f"--max-blur-px {d.max_blur_radius_px:g}: must be positive")
    if not 2.0 <= d.slant_deg <= 10.0:
        raise InputError(f"--slant-deg {d.slant_deg}: use 2-10 deg (ISO 12233 uses about 5; "
                         "near 0 the pixel phases do not spread)")
    C, T = d.clearance_mm, d.end_trim_mm
    need = 2 * T + MIN_ROI_LENGTH_PX * d.px
    best = None
    for nx in range(1, 7):
        for ny in range(1, 7):
            cw = (d.width_mm - (nx + 1) * C) / nx
            ch = (d.height_mm - (ny + 1) * C) / ny
            if cw <= 0 or ch <= 0:
                continue
            sx, sy = _rect_sides(cw, ch, d.slant_deg)
            if min(sx, sy) < max(need, C):
                continue
            rows = 2 * nx * ny * ((sx - 2 * T) + (sy - 2 * T)) / d.px  # edge rows measured
            if best is None or rows > best[0]:
                best = (rows, nx, ny, cw, ch, sx, sy)
    if best is None:
        raise InputError(
            f"chart {d.width_mm:g} x {d.height_mm:g} mm is too small for a blur radius of "
            f"{d.max_blur_radius_px:.1f} px ({d.blur_mm:.1f} mm on the chart): one rectangle needs "
            f"about {2 * C + max(need, C) * 1.1:.0f} mm each way; make the chart larger or plan "
            "for a smaller blur")
    _, nx, ny, cw, ch, sx, sy = best
    R = _rot(d.slant_deg)
    half = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2.0   # TL TR BR BL
    rects, edges = [], []
    for j in range(ny):
        for i in range(nx):
            centre = np.array([C + i * (cw + C) + cw / 2, C + j * (ch + C) + ch / 2])
            corners = centre + half @ R.T
            rects.append({"id": len(rects), "corners_mm": corners.round(6).tolist()})
            for k in range(4):
                p0, p1 = corners[k], corners[(k + 1) % 4]
                u = (p1 - p0) / np.linalg.norm(p1 - p0)
                n_out = np.array([u[1], -u[0]])     # clockwise corners: outward normal
                vertical = abs(u[1]) > abs(u[0])
                edges.append({
                    "id": len(edges), "rect": rects[-1]["id"],
                    "p0_mm": p0.round(6).tolist(), "p1_mm": p1.round(6).tolist(),
                    "roi_p0_mm": (p0 + T * u).round(6).tolist(),
                    "roi_p1_mm": (p1 - T * u).round(6).tolist(),
                    "normal_to_light": n_out.round(9).tolist(),
                    "dark_side": "right",   # walking p0 -> p1 (y down): rectangle on the right
                    "orientation": "vertical" if vertical else "horizontal"})
    # markers in three corners, inside the border margin, one quiet cell around each
    cell = C / (MARKER_CELLS + 2)
    M = MARKER_CELLS * cell
    base = 3 * (zlib.crc32(f"{d.width_mm:g}x{d.height_mm:g}/{d.max_blur_radius_px:.2f}/"
                           f"{d.slant_deg:g}".encode()) % 16)
    origins = [(cell, cell), (d.width_mm - cell - M, cell), (cell, d.height_mm - cell - M)]
    markers = [{"id": base + k, "corners_mm": np.round([[x0, y0], [x0 + M, y0], [x0 + M, y0 + M],
                                                        [x0, y0 + M]], 6).tolist()}
               for k, (x0, y0) in enumerate(origins)]
    return {"nx": nx, "ny": ny, "rects": rects, "edges": edges, "markers": markers,
            "marker_cell_mm": cell}


def chart_spec(design: ChartDesign, png_name="chart.png", pdf_name="chart.pdf") -> dict:
    d = design
    lay = layout(d)
    chart_id = (f"dfdcal-{d.width_mm:g}x{d.height_mm:g}mm-R{d.max_blur_radius_px:.1f}px-"
                f"s{d.slant_deg:g}-m{lay['markers'][0]['id']}")
    r = lambda v: round(float(v), 6)  # noqa: E731
    return {
        "chart_id": chart_id, "format": "dfdcal-chart", "format_version": "1.0",
        "width_mm": r(d.width_mm), "height_mm": r(d.height_mm),
        "png": png_name, "pdf": pdf_name, "dpi": int(d.dpi), "slant_deg": r(d.slant_deg),
        "coordinates": "mm, origin top-left of the chart, x right, y down",
        "max_blur_radius_px": r(d.max_blur_radius_px), "max_blur_radius_mm": r(d.blur_mm),
        "intended_distance_m": r(d.intended_distance_m), "mm_per_px": r(d.mm_per_px),
        "size_px_at_intended_distance": [r(d.width_mm / d.px), r(d.height_mm / d.px)],
        "roi_half_width_mm": r(d.roi_half_width_mm), "end_trim_mm": r(d.end_trim_mm),
        "clearance_mm": r(d.clearance_mm),
        "aruco_dictionary": ARUCO_DICT, "marker_cell_mm": r(lay["marker_cell_mm"]),
        "markers": lay["markers"], "rectangles": lay["rects"], "edges": lay["edges"],
    }


# --------------------------------------------------------------------------- rendering


def _dictionary():
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICT))


def marker_bits(marker_id: int) -> np.ndarray:
    """MARKER_CELLS x MARKER_CELLS array, 1 = black cell (border included)."""
    img = cv2.aruco.generateImageMarker(_dictionary(), int(marker_id), MARKER_CELLS)
    return (img < 128).astype(np.uint8)


def _marker_cells(spec):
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
    for (a0, b0, a1, b1) in _marker_cells(spec):
        cx = np.clip(np.minimum(xs[1:], a1) - np.maximum(xs[:-1], a0), 0, None) / sx
        cy = np.clip(np.minimum(ys[1:], b1) - np.maximum(ys[:-1], b0), 0, None) / sy
        jx, jy = np.nonzero(cx)[0], np.nonzero(cy)[0]
        dark[np.ix_(jy, jx)] += np.outer(cy[jy], cx[jx])
    return np.rint(255 * (1 - np.clip(dark, 0, 1))).astype(np.uint8)


def write_pdf(path, spec) -> None:
    """Vector chart at 100 % scale, with a footer below the chart area: chart id and a
    printed scale bar to check the print scale."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon, Rectangle

    W, H = spec["width_mm"], spec["height_mm"]
    fig = Figure(figsize=(W / 25.4, (H + FOOTER_MM) / 25.4))
    ax = fig.add_axes((0, FOOTER_MM / (H + FOOTER_MM), 1, H / (H + FOOTER_MM)))
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.axis("off")
    for rect in spec["rectangles"]:
        ax.add_patch(Polygon(rect["corners_mm"], closed=True, fc="black", ec="none", aa=False))
    for (a0, b0, a1, b1) in _marker_cells(spec):
        ax.add_patch(Rectangle((a0, b0), a1 - a0, b1 - b0, fc="black", ec="none", aa=False))
    foot = fig.add_axes((0, 0, 1, FOOTER_MM / (H + FOOTER_MM)))
    foot.set_xlim(0, W)
    foot.set_ylim(FOOTER_MM, 0)
    foot.axis("off")
    bar = max(10, int(0.5 * W // 10 * 10))
    x0 = 5.0
    foot.plot([x0, x0 + bar], [4, 4], color="black", lw=0.6)
    for t in range(0, bar + 1, 10):
        foot.plot([x0 + t, x0 + t], [2.5, 4], color="black", lw=0.4)
        foot.text(x0 + t, 2.2, f"{t}", fontsize=4, ha="center", va="bottom")
    foot.text(x0 + bar + 2, 4, "mm: check this bar measures exactly as labelled (print at 100 %)",
              fontsize=4, va="center")
    foot.text(x0, 9, f"{spec['chart_id']}   {W:g} x {H:g} mm, max blur "
              f"{spec['max_blur_radius_px']:g} px "
              f"at {spec['intended_distance_m']:g} m, ArUco {spec['aruco_dictionary']} ids "
              f"{', '.join(str(m['id']) for m in spec['markers'])}", fontsize=4, va="center")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="pdf", metadata={"CreationDate": None})


def write_chart(out_dir, design: ChartDesign) -> dict:
    """chart.pdf, chart.png and chart.yaml in ``out_dir``; returns the spec."""
    from dfdcal.io.images import write_image

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    spec = chart_spec(design)
    write_image(out_dir / spec["png"], rasterize(spec))
    write_pdf(out_dir / spec["pdf"], spec)
    with atomic_path(out_dir / "chart.yaml") as tmp:
        tmp.write_text(yaml.safe_dump(spec, sort_keys=False, default_flow_style=None))
    return spec


def design_for_camera(camera, near_m, far_m, width_mm, height_mm, slant_deg=5.0, dpi=600,
                      max_blur_px=None) -> ChartDesign:
    """A design for the largest blur `dfdcal plan` predicts over the calibration distances
    (larger aperture), at the distance where it occurs (eq. 7, 15; magnification D_i/D_o)."""
    from dfdcal.optics.plan import plan_range

    plan = plan_range(camera, near_m, far_m)
    dists = np.asarray(plan.calibration_distances_m)
    radii = np.abs(camera.blur_radius_px(dists, camera.f_numbers[1]))
    k = int(np.argmax(radii))
    mm_per_px = camera.pixel_pitch_m / camera.magnification(dists[k]) * 1e3
    return ChartDesign(width_mm, height_mm, float(max_blur_px or radii[k]), float(mm_per_px),
                       float(dists[k]), slant_deg, dpi)


def load_spec(path) -> dict:
    """Read a chart.yaml, checking the keys measurement needs."""
    path = Path(path)
    try:
        spec = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: chart spec not found") from None
    except yaml.YAMLError as e:
        raise InputError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    need = ("chart_id", "width_mm", "height_mm", "png", "markers", "rectangles", "edges",
            "roi_half_width_mm", "aruco_dictionary")
    if not isinstance(spec, dict) or any(k not in spec for k in need):
        missing = [k for k in need if not isinstance(spec, dict) or k not in spec]
        raise InputError(f"{path}: not a dfdcal chart spec (missing {', '.join(missing)}); "
                         "make one with `dfdcal target`")
    spec["_dir"] = str(path.parent)
    return spec


# --------------------------------------------------------------------------- detection


@dataclass
class Detection:
    H: np.ndarray                     # chart mm -> image px
    marker_ids: list[int]             # markers decoded in the image
    n_rects: int                      # rectangles matched
    reprojection_rms_px: float
    correlation: float                # blurred chart template vs image
    method: str                       # "markers+rectangles" | "rectangles+template"
    notes: list[str] = field(default_factory=list)

    def to_px(self, pts_mm):
        p = cv2.perspectiveTransform(np.asarray(pts_mm, np.float64).reshape(-1, 1, 2), self.H)
        return p.reshape(-1, 2)


class ChartNotFound(Exception):
    """Detection failed; the message says why (the caller adds the file name)."""


def _to8(img):
    lo, hi = np.percentile(img, (1, 99))
    v = np.clip((img - lo) / max(hi - lo, 1e-12), 0, 1)
    return np.rint(255 * v ** (1 / 2.2)).astype(np.uint8)


def _decode_markers(img, spec):
    det = cv2.aruco.ArucoDetector(_dictionary(), cv2.aruco.DetectorParameters())
    corners, ids, _ = det.detectMarkers(_to8(img))
    found = {}
    if ids is not None:
        for c, i in zip(corners, ids.ravel()):
            found[int(i)] = c.reshape(4, 2).astype(np.float64)
    return found


def _order_clockwise(q):
    """Corners ordered TL-first clockwise in image coordinates (y down)."""
    c = q.mean(0)
    ang = np.arctan2(q[:, 1] - c[1], q[:, 0] - c[0])
    q = q[np.argsort(ang)]          # increasing angle = clockwise on screen (y down)
    start = np.argmin(q[:, 0] + q[:, 1])
    return np.roll(q, -start, axis=0)


def _subpixel(sm, pts, n, half):
    """Move boundary pixels along the outward normal ``n`` to where the image crosses the
    midpoint of its own dark and light plateaus on a profile of +-``half`` px (local, so
    vignetting or uneven light does not shift the 50 % point of a blurred edge; for a
    symmetric PSF that point is the edge itself)."""
    ss = np.arange(-half, half + 1e-9, 0.25)
    xy = pts[:, None, :] + ss[None, :, None] * n
    v = cv2.remap(sm, xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32),
                  cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    v = v - 0.5 * (v.max(axis=1, keepdims=True) + v.min(axis=1, keepdims=True))
    out = []
    for p, row in zip(pts, v):
        k = np.nonzero((row[:-1] < 0) & (row[1:] >= 0))[0]
        if k.size:
            i = k[np.argmin(np.abs(ss[k]))]
            out.append(p + (ss[i] + 0.25 * row[i] / (row[i] - row[i + 1])) * n)
    return np.array(out)


def _quad_from_contour(contour, sm):
    """Fit a line to each side of a blob's contour (away from its rounded corners, moved to
    the sub-pixel midpoint crossing) and intersect neighbouring sides: the corners of the
    underlying quadrilateral. Profiles reach a quarter of the shorter side either way."""
    pts = contour.reshape(-1, 2).astype(np.float64)
    box = _order_clockwise(cv2.boxPoints(cv2.minAreaRect(contour.astype(np.float32))))
    half = max(3.0, 0.25 * min(np.linalg.norm(box - np.roll(box, 1, axis=0), axis=1)))
    lines = []
    for k in range(4):
        a, b = box[k], box[(k + 1) % 4]
        L = np.linalg.norm(b - a)
        u = (b - a) / L
        n = np.array([-u[1], u[0]])
        t = (pts - a) @ u
        dist = np.abs((pts - a) @ n)
        sel = (t > 0.2 * L) & (t < 0.8 * L) & (dist < 0.15 * L)
        side = _subpixel(sm, pts[sel], -n, half) if sel.sum() >= 5 else np.zeros((0, 2))
        if len(side) < 5:
            return None
        vx, vy, x0, y0 = cv2.fitLine(side.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        lines.append((np.array([x0, y0], float), np.array([vx, vy], float)))
    corners = []
    for k in range(4):
        (p, u), (q, v) = lines[k - 1], lines[k]
        A = np.column_stack([u, -v])
        if abs(np.linalg.det(A)) < 1e-9:
            return None
        s = np.linalg.solve(A, q - p)
        corners.append(p + s[0] * u)
    return np.array(corners)


def _dark_quads(sm, dark, n_expected):
    """Quadrilaterals of the blobs of the boolean mask ``dark`` in image ``sm``."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(dark.astype(np.uint8), connectivity=8)
    h, w = sm.shape
    cands = []
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if x == 0 or y == 0 or x + bw >= w or y + bh >= h or area < 200:
            continue
        contours, _ = cv2.findContours((lab[y:y + bh, x:x + bw] == i).astype(np.uint8),
                                       cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        c = max(contours, key=cv2.contourArea) + np.array([x, y])
        rect_area = np.prod(cv2.minAreaRect(c.astype(np.float32))[1])
        if rect_area <= 0 or area / rect_area < 0.85:
            continue
        cands.append((area, c))
    cands.sort(key=lambda t: -t[0])
    quads = []
    for area, c in cands[:n_expected * 2]:
        if area < 0.3 * cands[0][0]:
            break
        q = _quad_from_contour(c, sm)
        if q is not None:
            quads.append(_order_clockwise(q))
    return quads


def find_rectangles(img, n_expected):
    """Dark quadrilaterals in a (possibly very blurred) image, largest first: blobs below the
    global midpoint of dark and light, their sides located at the local midpoint."""
    sm = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.5)
    lo, hi = np.percentile(sm, (2, 98))
    return _dark_quads(sm, sm < 0.5 * (lo + hi), n_expected)


def _template_correlation(img, spec, H, sigma):
    """Normalized correlation of the chart image, warped by H and blurred, with the image."""
    chart = _chart_image(spec)
    hc, wc = chart.shape
    s = np.array([[spec["width_mm"] / wc, 0, 0.5 * spec["width_mm"] / wc],
                  [0, spec["height_mm"] / hc, 0.5 * spec["height_mm"] / hc], [0, 0, 1.0]])
    M = H @ s
    size = (img.shape[1], img.shape[0])
    tpl = cv2.warpPerspective(chart, M, size, flags=cv2.INTER_LINEAR, borderValue=np.nan)
    sm = lambda a: cv2.GaussianBlur(a, (0, 0), sigma)  # noqa: E731
    valid = np.isfinite(tpl)
    a = sm(np.where(valid, tpl, 0).astype(np.float32))[valid]
    b = sm(img.astype(np.float32))[valid]
    if a.size < 100:
        return -1.0
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum() + 1e-30))


_CHART_CACHE: dict = {}


def _chart_image(spec):
    """The chart raster at <= 150 dpi (enough for a template), cached per spec file."""
    key = (spec["_dir"], spec["png"])
    if key not in _CHART_CACHE:
        img = cv2.imread(str(Path(spec["_dir"]) / spec["png"]), cv2.IMREAD_GRAYSCALE)
        if img is None:
            img = rasterize(spec, dpi=150)
        scale = min(1.0, 150.0 / spec.get("dpi", 150))
        if scale < 1:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        _CHART_CACHE[key] = img.astype(np.float32) / 255.0
    return _CHART_CACHE[key]


def _fit_h(src, dst):
    H, _ = cv2.findHomography(np.asarray(src, np.float64), np.asarray(dst, np.float64), 0)
    return H


def _match(H, spec_rects, quads):
    """Assign detected quads to spec rectangles under H: (pairs, rms of corner residuals)."""
    size = np.sqrt(cv2.contourArea(quads[0].astype(np.float32)))
    centres = np.array([q.mean(0) for q in quads])
    pairs, res = [], []
    for j, P in enumerate(spec_rects):
        pred = cv2.perspectiveTransform(P.reshape(-1, 1, 2), H).reshape(4, 2)
        dist = np.linalg.norm(centres - pred.mean(0), axis=1)
        i = int(np.argmin(dist))
        if dist[i] > 0.25 * size:
            continue
        shift = min(range(4), key=lambda r: np.linalg.norm(np.roll(quads[i], -r, 0) - pred))
        q = np.roll(quads[i], -shift, 0)
        pairs.append((j, q))
        res.append(np.linalg.norm(q - pred, axis=1))
    rms = float(np.sqrt(np.mean(np.concatenate(res) ** 2))) if res else np.inf
    return pairs, rms


def _scale_px_per_mm(H, spec):
    """Mean image scale at the chart centre: sqrt of the Jacobian determinant of H."""
    c = np.array([spec["width_mm"], spec["height_mm"]]) / 2
    p = cv2.perspectiveTransform(np.array([[c, c + (1, 0), c + (0, 1)]], np.float64), H)[0]
    a, b = p[1] - p[0], p[2] - p[0]
    return float(np.sqrt(abs(a[0] * b[1] - a[1] * b[0])))


def _in_view(H, P, shape):
    q = cv2.perspectiveTransform(P.reshape(-1, 1, 2), H).reshape(-1, 2)
    return bool(np.all((q >= 0) & (q <= (shape[1] - 1, shape[0] - 1))))


def detect_chart(img, spec, expected_px_per_mm=None) -> Detection:
    """Locate the chart in a linear image: ArUco for identity and orientation when the
    markers decode, the rectangles (blur-robust) for the homography chart-mm -> image px.
    ``expected_px_per_mm`` (from the capture's distance and the camera, eq. 15 with the
    magnification D_i/D_o) checks that the spec's physical size matches the image within
    20 %. Every rectangle the homography puts fully in view must be found. Raises
    ChartNotFound with the reason."""
    spec_rects = [np.asarray(r["corners_mm"], np.float64) for r in spec["rectangles"]]
    spec_ids = {m["id"]: np.asarray(m["corners_mm"], np.float64) for m in spec["markers"]}
    found = _decode_markers(img, spec)
    ours = {i: c for i, c in found.items() if i in spec_ids}
    foreign = sorted(set(found) - set(spec_ids))
    if foreign and not ours:
        raise ChartNotFound(f"ArUco marker id(s) {foreign} in the image are not on chart "
                            f"{spec['chart_id']} (ids {sorted(spec_ids)}): wrong target spec?")
    quads = find_rectangles(img, len(spec_rects))
    if not quads:
        raise ChartNotFound(f"no dark rectangles of chart {spec['chart_id']} found")
    notes = []
    if ours:
        H0 = _fit_h(np.concatenate([spec_ids[i] for i in ours]),
                    np.concatenate(list(ours.values())))
        hyps = [H0]
        method = "markers+rectangles"
    else:
        hyps = []
        for q in quads:
            for P in spec_rects:
                for r in range(4):
                    hyps.append(cv2.getPerspectiveTransform(P.astype(np.float32),
                                                            np.roll(q, -r, 0).astype(np.float32)))
        method = "rectangles+template"
    scored = []
    for H in hyps:
        pairs, rms = _match(H, spec_rects, quads)
        if len(pairs) >= max(1, len(spec_rects) // 2):
            Hf = _fit_h(np.concatenate([spec_rects[j] for j, _ in pairs]),
                        np.concatenate([q for _, q in pairs]))
            pairs, rms = _match(Hf, spec_rects, quads)
            scored.append((len(pairs), rms, Hf))
    if not scored:
        raise ChartNotFound(f"found {len(quads)} dark rectangle(s) but they do not match the "
                            f"{len(spec_rects)} of chart {spec['chart_id']}")
    n_best = max(s[0] for s in scored)
    best = [s for s in scored if s[0] == n_best]
    size = np.sqrt(cv2.contourArea(quads[0].astype(np.float32)))
    sigma = max(2.0, 0.04 * size)
    # distinct hypotheses (the grid's symmetries): decide by the blurred chart template
    distinct = []
    for s in sorted(best, key=lambda s: s[1]):
        c = cv2.perspectiveTransform(np.array([[[0.0, 0.0]]]), s[2]).ravel()
        if all(np.linalg.norm(c - d[3]) > 0.25 * size for d in distinct):
            distinct.append((*s, c))
    corr = [(_template_correlation(img, spec, d[2], sigma), d) for d in distinct]
    score, (n, rms, H, _) = max(corr, key=lambda t: t[0])
    if len(distinct) > 1:
        others = sorted(c for c, _ in corr)[-2]
        notes.append(f"orientation from the chart template: correlation {score:.2f} "
                     f"vs {others:.2f}")
    if score < 0.5:
        raise ChartNotFound(f"the image does not look like chart {spec['chart_id']} "
                            f"(template correlation {score:.2f} < 0.5): wrong target spec?")
    in_view = sum(_in_view(H, P, img.shape) for P in spec_rects)
    if n < in_view:
        raise ChartNotFound(f"only {n} of the {in_view} rectangles of chart {spec['chart_id']} "
                            "that should be in view were found: wrong target spec?")
    if expected_px_per_mm:
        scale = _scale_px_per_mm(H, spec)
        if not 0.8 < scale / expected_px_per_mm < 1.25:
            raise ChartNotFound(
                f"chart {spec['chart_id']} appears at {scale:.2f} px/mm but the capture's distance "
                f"and the camera give {expected_px_per_mm:.2f} px/mm: wrong target spec (chart "
                "size) or wrong distance_m?")
    if rms > max(2.0, 0.03 * size):
        raise ChartNotFound(f"rectangle corners deviate {rms:.1f} px rms from a homography of "
                            f"chart {spec['chart_id']}: wrong target spec or strong distortion?")
    return Detection(H, sorted(ours), n, rms, score, method, notes)
