"""Dark rectangles of an edge chart in a (possibly very blurred) photograph, to sub-pixel.

The straight sides of a blurred dark rectangle survive any blur: for a symmetric PSF the
50 % contour of a blurred straight edge is the edge itself. Blobs below a threshold between
the dark and light levels are taken as candidates; each side's line is fitted to boundary
points moved along the normal to the midpoint of their own local dark and light plateaus
(so vignetting or uneven light does not shift it), and neighbouring sides are intersected
into corners. Several thresholds are tried (a single global one fails under 2:1 uneven
light, where the white on the dim side is darker than the middle level).
"""

from __future__ import annotations

import cv2
import numpy as np

#: Gaussian sigma (px) smoothing the image before thresholding: pixel noise would fray the
#: blobs' contours and bias the sub-pixel crossings.
SMOOTH_SIGMA_PX = 1.5
#: Percentiles taken as dark and light levels of the image.
LEVEL_PERCENTILES = (2, 98)
#: Thresholds tried, as fractions of the way from the dark to the light level: the midpoint,
#: and a low one that still separates the rectangles when the light falls off 2:1 across the
#: chart (white on the dim side at 1/2 of the bright side's lies above 0.3 of the way).
THRESHOLD_FRACTIONS = (0.5, 0.3)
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
#: minimum-area bounding box; markers and most clutter fill less.
MIN_FILL = 0.85
#: At most this many candidate blobs (largest first) per threshold: the chart's rectangles
#: plus room for clutter (other dark rectangles in the background) without trying them all.
MAX_CANDIDATES = 24
#: Quads from two thresholds are the same rectangle when their centres are closer than this
#: fraction of its size.
SAME_QUAD = 0.1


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


def _dark_quads(sm, dark, known=()):
    """Quadrilaterals of the blobs of the boolean mask ``dark`` in image ``sm`` that do not
    touch the image border (a cut rectangle has no fourth side), largest first; blobs at
    one of the ``known`` quads are skipped."""
    n, lab, stats, cents = cv2.connectedComponentsWithStats(dark.astype(np.uint8), connectivity=8)
    h, w = sm.shape
    cands = []
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if x == 0 or y == 0 or x + bw >= w or y + bh >= h or area < MIN_BLOB_AREA_PX:
            continue
        if any(np.linalg.norm(cents[i] - q.mean(0)) < SAME_QUAD * quad_size(q) for q in known):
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
    for _, c in cands[:MAX_CANDIDATES]:
        q = _quad_from_contour(c, sm)
        if q is not None:
            quads.append(_order_clockwise(q))
    return quads


def quad_size(q) -> float:
    """Side of the square of the same area (px)."""
    return float(np.sqrt(abs(cv2.contourArea(np.asarray(q, np.float32)))))


def find_rectangles(img):
    """Dark quadrilaterals in a (possibly very blurred) image, largest first: blobs below
    each of THRESHOLD_FRACTIONS between the dark and light levels, their sides located at
    the local midpoint; a rectangle found at several thresholds is kept once."""
    sm = cv2.GaussianBlur(img.astype(np.float32), (0, 0), SMOOTH_SIGMA_PX)
    lo, hi = np.percentile(sm, LEVEL_PERCENTILES)
    quads = []
    for frac in THRESHOLD_FRACTIONS:
        quads += _dark_quads(sm, sm < lo + frac * (hi - lo), quads)
    return sorted(quads, key=lambda q: -quad_size(q))
