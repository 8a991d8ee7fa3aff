"""Detection of an edge chart in a photograph: the homography chart-mm -> image px.

Right or says why. Every source of hypotheses is tried before giving up, and none blocks
another:

* **markers**: the ArUco markers that decode (any 1, 2 or 3 of them) give identity and
  orientation; under blur their corners are biased (the decoder's corners of a blurred
  marker sit a pixel or two inside), so their homography only seeds a match of the
  rectangles;
* **rectangles**: every pairing of a found dark quadrilateral with a chart rectangle in
  each of its four rotations (:mod:`dfdcal.measure.rectangles`; straight sides survive any
  blur);
* **template**: the blurred, warped chart image (in which the markers are still dark blobs
  in three of the four corners) tells the grid's symmetric alternatives apart.

Each hypothesis is refitted to the rectangle corners it matches and *verified*: every
rectangle it puts fully in view must be found, the corner residuals must be small, the
template must correlate with the image, decoded markers must sit where it puts them, the
image scale must agree with the capture's distance and the camera (when known). The best
verified hypothesis wins; if the two best distinct ones are too close to call, or none
verifies, ChartNotFound says in one line what was found and what is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from dfdcal.measure.chart import aruco_dictionary, rasterize
from dfdcal.measure.rectangles import find_rectangles, quad_size

#: Percentiles taken as black and white when the linear image is scaled to 8 bits for the
#: ArUco decoder (robust to a few hot or dead pixels).
DECODE_PERCENTILES = (1, 99)
#: Gamma of that 8-bit image: the decoder's thresholds are tuned for display-referred images.
DECODE_GAMMA = 2.2
#: A detected rectangle matches a predicted one if their centres are within this fraction
#: of the rectangle's size (a marker seed 2 px off per 45 px extrapolates to ~10 % here).
MATCH_RADIUS = 0.25
#: A decoded marker agrees with a hypothesis if its centre is within this fraction of the
#: marker's size of where the hypothesis puts it (blurred corners move it by a few %).
MARKER_RADIUS = 0.5
#: Template blur: sigma = max(TEMPLATE_SIGMA_MIN_PX, TEMPLATE_SIGMA_FRACTION x rectangle size),
#: so the comparison depends on the chart's layout, not on the capture's (unknown) blur.
TEMPLATE_SIGMA_MIN_PX, TEMPLATE_SIGMA_FRACTION = 2.0, 0.04
#: Fewest valid template pixels for a meaningful correlation.
MIN_TEMPLATE_PIXELS = 100
#: The corner squares say nothing when the part of them in view holds no marker (only the
#: empty corner, or slivers): their template's std (reflectance, 0..1) must exceed this; a
#: marker in view gives ~0.3 even blurred.
MIN_CORNER_CONTRAST = 0.1
#: The chart template is rendered at this resolution (dpi) at most: enough for a template.
TEMPLATE_DPI = 150
#: Below this correlation with the template the image does not show the chart of the spec
#: (the right pose scores > 0.8 under blur, 2:1 light, JPEG and occluded markers; a pose on
#: clutter or a wrong chart scores < 0.5).
MIN_CORRELATION = 0.6
#: Two distinct verified poses whose template correlations over the four corner squares
#: (three markers and the empty corner: the only asymmetric part of the chart) differ by
#: less than this are too close to call. A marker blob against an empty corner changes
#: that correlation by ~0.5 even when blurred to a featureless blob; noise moves it < 0.05.
MIN_CORNER_GAP = 0.15
#: Below this correlation over the corner squares the pose puts markers where the image
#: has none (e.g. a decoded marker seeding the grid's 180-degree twin). The right pose
#: scores > 0.75 even with every marker half covered; a symmetric twin scores < 0.5.
MIN_CORNER_CORRELATION = 0.6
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
    corner_correlation: float         # the same over the marker corners (-1: out of view)
    method: str                       # "markers+rectangles" | "rectangles+template" | "markers"
    notes: list[str] = field(default_factory=list)

    def to_px(self, pts_mm):
        p = cv2.perspectiveTransform(np.asarray(pts_mm, np.float64).reshape(-1, 1, 2), self.H)
        return p.reshape(-1, 2)


class ChartNotFound(Exception):
    """Detection failed; the message says why (the caller adds the file name)."""


@dataclass
class _Candidate:
    """A refitted hypothesis and what its verification found."""

    H: np.ndarray
    source: str
    pairs: list                       # (spec rectangle index, its 4 image corners)
    rms: float
    n_in_view: int = 0
    correlation: float = -1.0
    corner_correlation: float = -1.0
    problems: list[str] = field(default_factory=list)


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


def _project(H, P):
    return cv2.perspectiveTransform(np.asarray(P, np.float64).reshape(-1, 1, 2), H).reshape(-1, 2)


def _corr(a, b):
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum() + 1e-30))


def _corner_squares(spec):
    """The marker squares and the empty fourth corner's square (the TL marker's mirror
    image): the only places where the grid's symmetric poses differ."""
    W, Hh = spec["width_mm"], spec["height_mm"]
    sq = [np.asarray(m["corners_mm"], float) for m in spec["markers"]]
    return sq + [np.array([W, Hh]) - sq[0][[2, 3, 0, 1]]]


def _template_correlation(smoothed, spec, H, sigma):
    """Normalized correlation of the chart image, warped by H and blurred by ``sigma``,
    with the image (``smoothed``: blurred by the same sigma), over the part of the chart
    inside the image and over its four corner squares alone (:func:`_corner_squares`;
    -1 where too few pixels or no marker of the pose in view): (whole, corners)."""
    chart = _chart_image(spec)
    hc, wc = chart.shape
    s = np.array([[spec["width_mm"] / wc, 0, 0.5 * spec["width_mm"] / wc],
                  [0, spec["height_mm"] / hc, 0.5 * spec["height_mm"] / hc], [0, 0, 1.0]])
    size = (smoothed.shape[1], smoothed.shape[0])
    tpl = cv2.warpPerspective(chart, H @ s, size, flags=cv2.INTER_LINEAR, borderValue=np.nan)
    valid = np.isfinite(tpl)
    if valid.sum() < MIN_TEMPLATE_PIXELS:
        return -1.0, -1.0
    # normalized convolution: the template's blur does not darken it at the chart border
    blur = lambda v: cv2.GaussianBlur(v.astype(np.float32), (0, 0), sigma)  # noqa: E731
    a = blur(np.where(valid, tpl, 0)) / np.maximum(blur(valid), 1e-6)
    corners = np.zeros(valid.shape, np.uint8)
    cv2.fillPoly(corners, [np.rint(_project(H, q)).astype(np.int32) for q in _corner_squares(spec)],
                 1)
    sel = valid & corners.astype(bool)
    whole = _corr(a[valid], smoothed[valid])
    if sel.sum() < MIN_TEMPLATE_PIXELS or np.std(a[sel]) < MIN_CORNER_CONTRAST:
        return whole, -1.0          # no marker of the pose in view: the corners cannot tell
    return whole, _corr(a[sel], smoothed[sel])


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
    """Assign detected quads to spec rectangles under H: (pairs, rms of corner residuals).
    Each quad is used once; the match radius scales with the predicted rectangle."""
    centres = np.array([q.mean(0) for q in quads])
    pairs, res, used = [], [], set()
    for j, P in enumerate(spec_rects):
        pred = _project(H, P)
        dist = np.linalg.norm(centres - pred.mean(0), axis=1)
        i = int(np.argmin(dist))
        if i in used or dist[i] > MATCH_RADIUS * quad_size(pred):
            continue
        shift = min(range(4), key=lambda r: np.linalg.norm(np.roll(quads[i], -r, 0) - pred))
        q = np.roll(quads[i], -shift, 0)
        used.add(i)
        pairs.append((j, q))
        res.append(np.linalg.norm(q - pred, axis=1))
    rms = float(np.sqrt(np.mean(np.concatenate(res) ** 2))) if res else np.inf
    return pairs, rms


def _refit(H, source, spec_rects, quads):
    """A hypothesis refitted to the rectangle corners it matches (twice: the refit may
    reach rectangles the seed missed); unrefined if it matches none."""
    pairs, rms = _match(H, spec_rects, quads) if quads else ([], np.inf)
    for _ in range(2):
        if not pairs:
            break
        H = _fit_h(np.concatenate([spec_rects[j] for j, _ in pairs]),
                   np.concatenate([q for _, q in pairs]))
        pairs, rms = _match(H, spec_rects, quads)
    return _Candidate(H, source, pairs, rms)


def _hypotheses(ours, spec_ids, spec_rects, quads):
    """Seeds from every source: all decoded markers together and each alone (one marker's
    blurred corners must not spoil the others), and every quad paired with every spec
    rectangle in each of its four rotations."""
    seeds = []
    groups = ([list(ours)] if ours else []) + ([[i] for i in ours] if len(ours) > 1 else [])
    for g in groups:
        seeds.append((_fit_h(np.concatenate([spec_ids[i] for i in g]),
                             np.concatenate([ours[i] for i in g])), "markers"))
    for q in quads:
        for P in spec_rects:
            for r in range(4):
                seeds.append((cv2.getPerspectiveTransform(
                    P.astype(np.float32), np.roll(q, -r, 0).astype(np.float32)), "rectangles"))
    return seeds


def _scale_px_per_mm(H, spec):
    """Mean image scale at the chart centre: sqrt of the Jacobian determinant of H."""
    c = np.array([spec["width_mm"], spec["height_mm"]]) / 2
    p = _project(H, [c, c + (1, 0), c + (0, 1)])
    a, b = p[1] - p[0], p[2] - p[0]
    return float(np.sqrt(abs(a[0] * b[1] - a[1] * b[0])))


def _in_view(H, P, shape):
    q = _project(H, P)
    return bool(np.all((q >= 0) & (q <= (shape[1] - 1, shape[0] - 1))))


def _orientation_ok(H, spec):
    """The chart must appear with positive orientation (a printed chart is not seen from
    behind) and in front of the camera (w > 0 at its corners)."""
    outline = _chart_outline(spec)
    c = np.column_stack([outline, np.ones(4)]) @ H.T
    if np.any(c[:, 2] <= 0):
        return False
    area = cv2.contourArea((c[:, :2] / c[:, 2:]).astype(np.float32), oriented=True)
    return area * cv2.contourArea(outline.astype(np.float32), oriented=True) > 0


def _verify(c: _Candidate, img, spec, spec_rects, ours, foreign, expected):
    """Fill ``c.problems`` with the geometric checks the candidate fails (module
    docstring); the template is checked by :func:`_verify_template`."""
    cid = spec["chart_id"]
    if not _orientation_ok(c.H, spec):
        c.problems.append("the chart would be seen mirrored or from behind")
        return
    c.n_in_view = sum(_in_view(c.H, P, img.shape) for P in spec_rects)
    if len(c.pairs) < c.n_in_view:
        c.problems.append(f"{len(c.pairs)} of the {c.n_in_view} rectangles it puts in view "
                          "found there")
    size = np.median([quad_size(_project(c.H, P)) for P in spec_rects])
    if c.pairs and c.rms > max(MAX_RMS_PX, MAX_RMS_FRACTION * size):
        c.problems.append(f"rectangle corners {c.rms:.1f} px rms off a homography")
    for i, corners in ours.items():
        pred = _project(c.H, spec["_marker_mm"][i])
        off = np.linalg.norm(pred.mean(0) - corners.mean(0))
        if off > MARKER_RADIUS * quad_size(pred):
            c.problems.append(f"marker {i} decoded {off:.0f} px from where it would be")
    for i, corners in foreign.items():
        if cv2.pointPolygonTest(_project(c.H, _chart_outline(spec)).astype(np.float32),
                                tuple(map(float, corners.mean(0))), False) >= 0:
            c.problems.append(f"marker id {i} (not on chart {cid}) lies on the chart")
    if expected:
        scale = _scale_px_per_mm(c.H, spec)
        if not SCALE_RATIO[0] < scale / expected < SCALE_RATIO[1]:
            c.problems.append(f"scale {scale:.2f} px/mm but distance and camera give "
                              f"{expected:.2f} px/mm (chart size or distance_m wrong?)")


def _verify_template(c: _Candidate, smoothed, spec, sigma):
    """The template checks: whole-chart and corner-square correlations (module docstring)."""
    c.correlation, c.corner_correlation = _template_correlation(smoothed, spec, c.H, sigma)
    if c.correlation < MIN_CORRELATION:
        c.problems.append(f"template correlation {c.correlation:.2f} < {MIN_CORRELATION:g}")
    elif -1.0 < c.corner_correlation < MIN_CORNER_CORRELATION:
        c.problems.append(f"template correlation at the markers {c.corner_correlation:.2f} < "
                          f"{MIN_CORNER_CORRELATION:g} (markers where the pose puts none)")


def _chart_outline(spec):
    W, Hh = spec["width_mm"], spec["height_mm"]
    return np.array([[0, 0], [W, 0], [W, Hh], [0, Hh]], float)


def _distinct(cands, spec, size):
    """One candidate per pose (hypotheses refitted to the same rectangles coincide): the
    first of each group whose chart corners lie within MATCH_RADIUS x size."""
    out = []
    for c in cands:
        p = _project(c.H, _chart_outline(spec))
        if all(np.abs(p - _project(o.H, _chart_outline(spec))).max() > MATCH_RADIUS * size
               for o in out):
            out.append(c)
    return out


def _failure(spec, ours, foreign, quads, best: _Candidate | None):
    """The one line of a failed detection: what was found, what is wrong, what to check."""
    n_m, n_r = len(spec["markers"]), len(spec["rectangles"])
    found = [f"{len(ours)} of {n_m} markers decoded" + (f" (ids {sorted(ours)})" if ours else ""),
             f"{len(quads)} dark rectangle(s) found (chart has {n_r})"]
    if foreign:
        found.append(f"marker id(s) {sorted(foreign)} not on the chart")
    if best is None:
        why = "no hypothesis to verify"
    else:
        why = (f"best pose (from {best.source}): {len(best.pairs)} rectangle(s) matched; "
               + "; ".join(best.problems))
    return (f"chart {spec['chart_id']}: " + ", ".join(found) + f"; {why}: chart partly out "
            "of frame, occluded, too blurred, or wrong target spec?")


def detect_chart(img, spec, expected_px_per_mm=None) -> Detection:
    """Locate the chart in a linear image (module docstring): every hypothesis from the
    decoded markers and the found rectangles, refitted to the rectangle corners and
    verified. ``expected_px_per_mm`` (from the capture's distance and the camera, eq. 15
    with the magnification D_i/D_o) checks the spec's physical size within 20 %.
    Raises ChartNotFound with the one-line reason."""
    spec_rects = [np.asarray(r["corners_mm"], np.float64) for r in spec["rectangles"]]
    spec_ids = {m["id"]: np.asarray(m["corners_mm"], np.float64) for m in spec["markers"]}
    spec = {**spec, "_marker_mm": spec_ids}
    found = _decode_markers(img)
    ours = {i: c for i, c in found.items() if i in spec_ids}
    foreign = {i: c for i, c in found.items() if i not in spec_ids}
    quads = find_rectangles(img)
    cands = [_refit(H, src, spec_rects, quads)
             for H, src in _hypotheses(ours, spec_ids, spec_rects, quads)]
    cands = [c for c in cands if c.pairs or c.source == "markers"]
    cands.sort(key=lambda c: (-len(c.pairs), c.rms))
    size = float(np.median([quad_size(q) for q in quads])) if quads else 1.0
    cands = _distinct(cands, spec, size)
    sigma = max(TEMPLATE_SIGMA_MIN_PX, TEMPLATE_SIGMA_FRACTION * size)
    smoothed = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma)
    for c in cands:
        _verify(c, img, spec, spec_rects, ours, foreign, expected_px_per_mm)
    # the template (a full-image warp) for the survivors, most rectangles explained first,
    # down to the first count at which one verifies (a pose explaining fewer cannot win)
    for n in sorted({len(c.pairs) for c in cands if not c.problems}, reverse=True):
        group = [c for c in cands if not c.problems and len(c.pairs) == n]
        for c in group:
            _verify_template(c, smoothed, spec, sigma)
        if any(not c.problems for c in group):
            break
    # the pose explaining the most rectangles; among those, the markers' blobs decide
    ok = sorted((c for c in cands if not c.problems and c.correlation > -1.0),
                key=lambda c: (-len(c.pairs), -c.corner_correlation, -c.correlation))
    if not ok:
        best = min(cands, key=lambda c: (len(c.problems), c.correlation == -1.0, -len(c.pairs)),
                   default=None)
        if best is not None and best.correlation == -1.0 and _orientation_ok(best.H, spec):
            _verify_template(best, smoothed, spec, sigma)
        raise ChartNotFound(_failure(spec, ours, foreign, quads, best))
    best = ok[0]
    notes = []
    if len(ok) > 1 and len(ok[1].pairs) == len(best.pairs):
        gap = best.corner_correlation - ok[1].corner_correlation
        if gap < MIN_CORNER_GAP:
            raise ChartNotFound(
                f"chart {spec['chart_id']}: {len(ours)} of {len(spec_ids)} markers decoded; two "
                f"poses fit equally well (template correlation at the markers "
                f"{best.corner_correlation:.2f} vs {ok[1].corner_correlation:.2f}): orientation "
                "ambiguous, markers hidden, or the chart's corners out of frame?")
        notes.append(f"orientation from the markers' blobs in the chart template: correlation "
                     f"{best.corner_correlation:.2f} vs {ok[1].corner_correlation:.2f}")
    method = ("markers" if not best.pairs else
              "markers+rectangles" if ours else "rectangles+template")
    return Detection(best.H, sorted(ours), len(best.pairs), best.rms, best.correlation,
                     best.corner_correlation, method, notes)
