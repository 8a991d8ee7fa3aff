"""Detection of an edge chart in a photograph: the homography chart-mm -> image px.

Under a blur of 20 px the ArUco markers' bits vanish. Detection therefore locates the chart
by its rectangles, whose straight edges survive any blur (the 50 % contour of a blurred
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

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from dfdcal.measure.chart import aruco_dictionary, rasterize

#: Percentiles taken as black and white when the linear image is scaled to 8 bits for the
#: ArUco decoder (robust to a few hot or dead pixels).
DECODE_PERCENTILES = (1, 99)
#: Gamma of that 8-bit image: the decoder's thresholds are tuned for display-referred images.
DECODE_GAMMA = 2.2
#: Gaussian sigma (px) smoothing the image before thresholding: pixel noise would fray the
#: blobs' contours and bias the sub-pixel crossings.
SMOOTH_SIGMA_PX = 1.5
#: Percentiles taken as dark and light levels for the global threshold (their midpoint).
LEVEL_PERCENTILES = (2, 98)
#: Step (px) of the profiles across a side on which the midpoint crossing is located.
PROFILE_STEP_PX = 0.25
#: Profiles across a side reach this fraction of the shorter side either way (a quarter: the
#: plateaus of a blur as wide as the rectangle allows), and at least PROFILE_MIN_PX.
PROFILE_FRACTION, PROFILE_MIN_PX = 0.25, 3.0
#: Part of each side used for its line fit (away from the corners, which blur rounds).
SIDE_SPAN = (0.2, 0.8)
#: Contour points farther than this fraction of the side from its line belong to the corners.
SIDE_BAND = 0.15
#: Fewest boundary points a side's line is fitted to.
MIN_SIDE_POINTS = 5
#: Blobs smaller than this (px) are noise, text or marker bits, not rectangles.
MIN_BLOB_AREA_PX = 200
#: A rectangle (even a blurred one with rounded corners) fills at least this fraction of its
#: minimum-area bounding box; markers and clutter fill less.
MIN_FILL = 0.85
#: Candidates smaller than this fraction of the largest are not the chart's rectangles (all of
#: them have the same size).
MIN_AREA_RATIO = 0.3
#: A detected rectangle matches a predicted one if their centres are within this fraction
#: of the rectangle's size.
MATCH_RADIUS = 0.25
#: Template blur: sigma = max(TEMPLATE_SIGMA_MIN_PX, TEMPLATE_SIGMA_FRACTION x rectangle size),
#: so the comparison depends on the chart's layout, not on the capture's (unknown) blur.
TEMPLATE_SIGMA_MIN_PX, TEMPLATE_SIGMA_FRACTION = 2.0, 0.04
#: Fewest valid template pixels for a meaningful correlation.
MIN_TEMPLATE_PIXELS = 100
#: The chart template is rendered at this resolution (dpi) at most: enough for a template.
TEMPLATE_DPI = 150
#: Below this correlation with the template the image does not show the chart of the spec.
MIN_CORRELATION = 0.5
#: Accepted ratio of the measured to the predicted image scale (a wrong chart size or
#: distance shows up as a scale error; focal length and distance are known to a few %).
SCALE_RATIO = (0.8, 1.25)
#: Largest rms corner residual of the homography: max(MAX_RMS_PX, MAX_RMS_FRACTION x size).
MAX_RMS_PX, MAX_RMS_FRACTION = 2.0, 0.03


@dataclass
class Detection:
    """Where the chart is: ``H`` maps chart mm to image px."""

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
    lo, hi = np.percentile(img, DECODE_PERCENTILES)
    v = np.clip((img - lo) / max(hi - lo, 1e-12), 0, 1)
    return np.rint(255 * v ** (1 / DECODE_GAMMA)).astype(np.uint8)


def _decode_markers(img):
    det = cv2.aruco.ArucoDetector(aruco_dictionary(), cv2.aruco.DetectorParameters())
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
    ss = np.arange(-half, half + 1e-9, PROFILE_STEP_PX)
    xy = pts[:, None, :] + ss[None, :, None] * n
    v = cv2.remap(sm, xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32),
                  cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    v = v - 0.5 * (v.max(axis=1, keepdims=True) + v.min(axis=1, keepdims=True))
    out = []
    for p, row in zip(pts, v):
        k = np.nonzero((row[:-1] < 0) & (row[1:] >= 0))[0]
        if k.size:
            i = k[np.argmin(np.abs(ss[k]))]
            out.append(p + (ss[i] + PROFILE_STEP_PX * row[i] / (row[i] - row[i + 1])) * n)
    return np.array(out)


def _quad_from_contour(contour, sm):
    """Fit a line to each side of a blob's contour (away from its rounded corners, moved to
    the sub-pixel midpoint crossing) and intersect neighbouring sides: the corners of the
    underlying quadrilateral. Profiles reach a quarter of the shorter side either way."""
    pts = contour.reshape(-1, 2).astype(np.float64)
    box = _order_clockwise(cv2.boxPoints(cv2.minAreaRect(contour.astype(np.float32))))
    half = max(PROFILE_MIN_PX,
               PROFILE_FRACTION * min(np.linalg.norm(box - np.roll(box, 1, axis=0), axis=1)))
    lines = []
    for k in range(4):
        a, b = box[k], box[(k + 1) % 4]
        L = np.linalg.norm(b - a)
        u = (b - a) / L
        n = np.array([-u[1], u[0]])
        t = (pts - a) @ u
        dist = np.abs((pts - a) @ n)
        sel = (t > SIDE_SPAN[0] * L) & (t < SIDE_SPAN[1] * L) & (dist < SIDE_BAND * L)
        side = (_subpixel(sm, pts[sel], -n, half) if sel.sum() >= MIN_SIDE_POINTS
                else np.zeros((0, 2)))
        if len(side) < MIN_SIDE_POINTS:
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
        if x == 0 or y == 0 or x + bw >= w or y + bh >= h or area < MIN_BLOB_AREA_PX:
            continue
        contours, _ = cv2.findContours((lab[y:y + bh, x:x + bw] == i).astype(np.uint8),
                                       cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        c = max(contours, key=cv2.contourArea) + np.array([x, y])
        rect_area = np.prod(cv2.minAreaRect(c.astype(np.float32))[1])
        if rect_area <= 0 or area / rect_area < MIN_FILL:
            continue
        cands.append((area, c))
    cands.sort(key=lambda t: -t[0])
    quads = []
    for area, c in cands[:n_expected * 2]:
        if area < MIN_AREA_RATIO * cands[0][0]:
            break
        q = _quad_from_contour(c, sm)
        if q is not None:
            quads.append(_order_clockwise(q))
    return quads


def find_rectangles(img, n_expected):
    """Dark quadrilaterals in a (possibly very blurred) image, largest first: blobs below the
    global midpoint of dark and light, their sides located at the local midpoint."""
    sm = cv2.GaussianBlur(img.astype(np.float32), (0, 0), SMOOTH_SIGMA_PX)
    lo, hi = np.percentile(sm, LEVEL_PERCENTILES)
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
    if a.size < MIN_TEMPLATE_PIXELS:
        return -1.0
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum() + 1e-30))


_CHART_CACHE: dict = {}


def _chart_image(spec):
    """The chart raster at <= TEMPLATE_DPI, cached per spec file."""
    key = (spec["_dir"], spec["png"])
    if key not in _CHART_CACHE:
        img = cv2.imread(str(Path(spec["_dir"]) / spec["png"]), cv2.IMREAD_GRAYSCALE)
        if img is None:
            img = rasterize(spec, dpi=TEMPLATE_DPI)
        scale = min(1.0, TEMPLATE_DPI / spec.get("dpi", TEMPLATE_DPI))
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
        if dist[i] > MATCH_RADIUS * size:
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


def _hypotheses(ours, spec_ids, spec_rects, quads):
    """Candidate homographies: from the decoded markers, or (none decoded) every pairing of
    a found quad with a spec rectangle in each of its four rotations."""
    if ours:
        return [_fit_h(np.concatenate([spec_ids[i] for i in ours]),
                       np.concatenate(list(ours.values())))], "markers+rectangles"
    hyps = [cv2.getPerspectiveTransform(P.astype(np.float32),
                                        np.roll(q, -r, 0).astype(np.float32))
            for q in quads for P in spec_rects for r in range(4)]
    return hyps, "rectangles+template"


def _refine(hyps, spec_rects, quads):
    """Each hypothesis that matches at least half the rectangles, refitted to all the corners
    it matches: (n matched, rms, H)."""
    scored = []
    for H in hyps:
        pairs, rms = _match(H, spec_rects, quads)
        if len(pairs) >= max(1, len(spec_rects) // 2):
            Hf = _fit_h(np.concatenate([spec_rects[j] for j, _ in pairs]),
                        np.concatenate([q for _, q in pairs]))
            pairs, rms = _match(Hf, spec_rects, quads)
            scored.append((len(pairs), rms, Hf))
    return scored


def _by_template(img, spec, scored, size):
    """Of the hypotheses matching the most rectangles, the distinct ones (the grid's
    symmetries put the chart origin in different places) decided by the blurred chart
    template: (correlation, n, rms, H, notes)."""
    n_best = max(s[0] for s in scored)
    best = [s for s in scored if s[0] == n_best]
    sigma = max(TEMPLATE_SIGMA_MIN_PX, TEMPLATE_SIGMA_FRACTION * size)
    distinct = []
    for s in sorted(best, key=lambda s: s[1]):
        c = cv2.perspectiveTransform(np.array([[[0.0, 0.0]]]), s[2]).ravel()
        if all(np.linalg.norm(c - d[3]) > MATCH_RADIUS * size for d in distinct):
            distinct.append((*s, c))
    corr = [(_template_correlation(img, spec, d[2], sigma), d) for d in distinct]
    score, (n, rms, H, _) = max(corr, key=lambda t: t[0])
    notes = []
    if len(distinct) > 1:
        others = sorted(c for c, _ in corr)[-2]
        notes.append(f"orientation from the chart template: correlation {score:.2f} "
                     f"vs {others:.2f}")
    return score, n, rms, H, notes


def _check(img, spec, spec_rects, score, n, rms, H, size, expected_px_per_mm):
    """Raise ChartNotFound if the located chart is not the spec's (see module docstring)."""
    if score < MIN_CORRELATION:
        raise ChartNotFound(f"the image does not look like chart {spec['chart_id']} "
                            f"(template correlation {score:.2f} < {MIN_CORRELATION:g}): "
                            "wrong target spec?")
    in_view = sum(_in_view(H, P, img.shape) for P in spec_rects)
    if n < in_view:
        raise ChartNotFound(f"only {n} of the {in_view} rectangles of chart {spec['chart_id']} "
                            "that should be in view were found: wrong target spec?")
    if expected_px_per_mm:
        scale = _scale_px_per_mm(H, spec)
        if not SCALE_RATIO[0] < scale / expected_px_per_mm < SCALE_RATIO[1]:
            raise ChartNotFound(
                f"chart {spec['chart_id']} appears at {scale:.2f} px/mm but the capture's distance "
                f"and the camera give {expected_px_per_mm:.2f} px/mm: wrong target spec (chart "
                "size) or wrong distance_m?")
    if rms > max(MAX_RMS_PX, MAX_RMS_FRACTION * size):
        raise ChartNotFound(f"rectangle corners deviate {rms:.1f} px rms from a homography of "
                            f"chart {spec['chart_id']}: wrong target spec or strong distortion?")


def detect_chart(img, spec, expected_px_per_mm=None) -> Detection:
    """Locate the chart in a linear image: ArUco for identity and orientation when the
    markers decode, the rectangles (blur-robust) for the homography chart-mm -> image px.
    ``expected_px_per_mm`` (from the capture's distance and the camera, eq. 15 with the
    magnification D_i/D_o) checks that the spec's physical size matches the image within
    20 %. Every rectangle the homography puts fully in view must be found. Raises
    ChartNotFound with the reason."""
    spec_rects = [np.asarray(r["corners_mm"], np.float64) for r in spec["rectangles"]]
    spec_ids = {m["id"]: np.asarray(m["corners_mm"], np.float64) for m in spec["markers"]}
    found = _decode_markers(img)
    ours = {i: c for i, c in found.items() if i in spec_ids}
    foreign = sorted(set(found) - set(spec_ids))
    if foreign and not ours:
        raise ChartNotFound(f"ArUco marker id(s) {foreign} in the image are not on chart "
                            f"{spec['chart_id']} (ids {sorted(spec_ids)}): wrong target spec?")
    quads = find_rectangles(img, len(spec_rects))
    if not quads:
        raise ChartNotFound(f"no dark rectangles of chart {spec['chart_id']} found")
    hyps, method = _hypotheses(ours, spec_ids, spec_rects, quads)
    scored = _refine(hyps, spec_rects, quads)
    if not scored:
        raise ChartNotFound(f"found {len(quads)} dark rectangle(s) but they do not match the "
                            f"{len(spec_rects)} of chart {spec['chart_id']}")
    size = np.sqrt(cv2.contourArea(quads[0].astype(np.float32)))
    score, n, rms, H, notes = _by_template(img, spec, scored, size)
    _check(img, spec, spec_rects, score, n, rms, H, size, expected_px_per_mm)
    return Detection(H, sorted(ours), n, rms, score, method, notes)
