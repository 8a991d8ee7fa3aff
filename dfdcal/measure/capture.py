"""Captures -> edges: load and average the frames of a capture, locate its edges (the chart
by :mod:`dfdcal.measure.detect`, or one edge in a pixel box), measure each by
:mod:`dfdcal.measure.edge`, and run a whole captures manifest (`dfdcal measure`)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from dfdcal.errors import InputError
from dfdcal.io.chartspec import load_spec
from dfdcal.io.exif import exif_warnings
from dfdcal.io.images import read_linear
from dfdcal.io.manifest import load_manifest
from dfdcal.io.measurements import CaptureMeasurement, MeasurementSet
from dfdcal.measure.detect import ChartNotFound, detect_chart
from dfdcal.measure.edge import measure_edge
from dfdcal.measure.sharpness import FIGURES, sharpness_figures
from dfdcal.progress import Progress, report

#: Smallest ROI side (px): room for a strip across the edge and enough rows along it.
MIN_ROI_PX = 16
#: Gaussian sigma (px) smoothing an ROI before its gradient gives the initial edge line.
ROI_SMOOTH_SIGMA_PX = 1.0
#: The initial line of an ROI edge stops this far (px) from the box's sides.
ROI_MARGIN_PX = 2.0


#: A frame is dropped from a capture's average when it has more pixels at the white level
#: (beyond those clipped in every frame) than this many times the median of the other
#: frames, plus MIN_CLIPPED_PX: one over-exposed frame (a flash, flicker, a changed
#: exposure) among good ones. Frames of a scene that is near saturation clip at random,
#: similar counts each, and are all kept (their clipped pixels are then flagged).
CLIPPED_OUTLIER_FACTOR = 4.0
MIN_CLIPPED_PX = 10


@dataclass
class CaptureImage:
    """Averaged linear frames of one capture, with the per-pixel noise variance of the mean."""

    mean: np.ndarray
    var: np.ndarray | None      # None for a single frame (then estimated per edge)
    clipped: np.ndarray          # any averaged frame at or above the white level
    n_frames: int                # frames averaged
    notes: list[str] = field(default_factory=list)   # frames dropped, and why
    white_level: float = 65535.0  # DN the frames were scaled by (file's bit depth unless given)
    black_level: float = 0.0
    pixel_pitch_factor: float = 1.0  # frame pixel / sensor pixel (2: RAW CFA plane)


def _over_exposed(files, clipped: np.ndarray) -> list[int]:
    """Indices of the frames to drop (``CLIPPED_OUTLIER_FACTOR``); none when that would
    leave fewer than half of the frames (then the scene itself is saturated)."""
    if len(files) < 2:
        return []
    extra = (clipped & ~clipped.all(axis=0)).reshape(len(files), -1).sum(axis=1)
    drop = [i for i in range(len(files))
            if extra[i] > CLIPPED_OUTLIER_FACTOR * np.median(np.delete(extra, i)) + MIN_CLIPPED_PX]
    return drop if len(drop) <= len(files) // 2 else []


def _check_full_scale(f, full: float | None, white_level: float | None) -> None:
    if full is not None and white_level is not None and white_level > full:
        raise InputError(f"{f}: {int(full).bit_length()}-bit image (values up to {full:g}) but "
                         f"camera.white_level is {white_level:g}: set white_level: {full:g} in the "
                         "manifest (or the level the sensor clips at), or clipped pixels go "
                         "undetected and the response is linearized wrongly")


def load_capture(files, response="linear", black_level=None, white_level=None,
                 channel="luma", page=None) -> CaptureImage:
    """Read (dfdcal.io.images.read_linear), check and average the frames of one capture.

    ``black_level`` / ``white_level`` None: from each file (0 and its bit depth's max code,
    or a RAW file's levels). An over-exposed frame among good ones is left out of the
    average (``_over_exposed``), with a note."""
    if not files:
        raise InputError("a capture needs at least one frame; none given")
    frames, clipped, shape = [], [], None
    for f in files:
        fr = read_linear(f, response, black_level, white_level, channel, page)
        _check_full_scale(f, fr.full_scale, white_level)
        if shape is None:
            shape, first = fr.linear.shape, fr
        elif fr.linear.shape != shape:
            raise InputError(f"{f}: frame is {fr.linear.shape[1]}x{fr.linear.shape[0]} px, the "
                             f"capture's first frame {files[0]} is {shape[1]}x{shape[0]}; all "
                             "frames of a capture must have the same size")
        elif (fr.white_level, fr.black_level) != (first.white_level, first.black_level):
            raise InputError(f"{f}: black/white level {fr.black_level:g}/{fr.white_level:g} DN "
                             f"differ from {files[0]} ({first.black_level:g}/"
                             f"{first.white_level:g}); set camera.black_level/white_level")
        if fr.linear.max() <= 0:
            raise InputError(f"{f}: frame is all black (max <= black_level "
                             f"{fr.black_level:g} DN); check the exposure or remove the file")
        clipped.append(fr.clipped)
        frames.append(fr.linear)
    white_level, black_level = first.white_level, first.black_level
    clipped = np.asarray(clipped)
    drop = _over_exposed(files, clipped)
    notes = [f"frame {files[i]} left out: {int(clipped[i].sum())} pixels at or above the white "
             "level, where the other frames are not clipped" for i in drop]
    keep = [i for i in range(len(files)) if i not in drop]
    stack = np.asarray(frames)[keep]
    n = len(keep)
    var = None
    if n > 1:
        # floor: quantization noise of one DN (1/12 DN^2), so that pixels that never change
        # (a dark level clipped at 0 DN) still carry an honest, non-zero uncertainty
        q2 = 1.0 / 12.0 / (white_level - black_level) ** 2
        var = np.maximum(stack.var(axis=0, ddof=1), q2) / n
    return CaptureImage(stack.mean(axis=0), var, clipped[keep].any(axis=0), n, notes,
                        white_level, black_level, first.pixel_pitch_factor)


def roi_edge_line(img, roi):
    """Initial line of the one straight edge inside ``roi`` = (x, y, w, h): direction from
    the doubled-angle mean of the gradient, position from the gradient-energy centroid.
    Returns (p0, p1, half_width_px): the edge clipped to the box and the normal half-width
    that keeps every row's strip inside the box."""
    x, y, w, h = roi
    sub = img[y:y + h, x:x + w].astype(np.float32)
    if sub.shape != (h, w) or min(h, w) < MIN_ROI_PX:
        raise InputError(f"roi {list(roi)} is not inside the {img.shape[1]}x{img.shape[0]} image "
                         f"or smaller than {MIN_ROI_PX} px")
    gy, gx = np.gradient(cv2.GaussianBlur(sub, (0, 0), ROI_SMOOTH_SIGMA_PX))
    e = gx**2 + gy**2
    theta = 0.5 * np.arctan2(2 * np.sum(gx * gy), np.sum(gx**2 - gy**2))   # normal direction
    yy, xx = np.mgrid[:h, :w]
    c = np.array([np.sum(e * xx), np.sum(e * yy)]) / np.sum(e)
    n = np.array([np.cos(theta), np.sin(theta)])
    u = np.array([-n[1], n[0]])
    # extent of the line inside the box, ROI_MARGIN_PX from its sides
    lo, hi = -np.inf, np.inf
    for k in range(2):
        if abs(u[k]) > 1e-9:
            t0 = (ROI_MARGIN_PX - c[k]) / u[k]
            t1 = ((w, h)[k] - 1 - ROI_MARGIN_PX - c[k]) / u[k]
            lo, hi = max(lo, min(t0, t1)), min(hi, max(t0, t1))
    p0, p1 = c + lo * u, c + hi * u
    # normal half-width such that each row/column across the edge stays in the box
    vertical = abs(u[1]) >= abs(u[0])
    k = 0 if vertical else 1
    span = min(min(p0[k], p1[k]), (w, h)[k] - 1 - max(p0[k], p1[k]))
    half = span * abs(n[k]) - ROI_MARGIN_PX
    off = np.array([x, y], float)
    return p0 + off, p1 + off, half


@dataclass
class CaptureReport:
    """One line of the `dfdcal measure` summary, and the capture's notes."""

    name: str
    distance_m: float
    f_number: float
    n_used: int
    n_rejected: int
    rms_width_px: float          # median over used edges
    #: median over used edges of each figure of dfdcal.measure.sharpness.FIGURES
    figures: dict
    located_by: str
    notes: list[str] = field(default_factory=list)


def _locate_chart(cap, image: CaptureImage, chart, camera):
    """The chart's detection in the capture and a description of it; ``camera`` gives the
    expected scale (px per chart mm, eq. 15 with the magnification D_i/D_o)."""
    try:
        scale = None if camera is None else float(
            camera.magnification(cap.distance_m) / camera.pixel_pitch_m * 1e-3)
        det = detect_chart(image.mean, chart, scale)
    except ChartNotFound as e:
        raise InputError(f"{cap.images[0]}: chart not found: {e}") from None
    located = "; ".join([f"{det.method}, {det.n_rects}/{len(chart['rectangles'])} rectangles, "
                         f"markers {det.marker_ids or 'none decoded'}, corner rms "
                         f"{det.reprojection_rms_px:.2f} px", *det.notes])
    return det, located


def _grow(P, m):
    """The convex polygon ``P`` (clockwise or not) with every side moved out by ``m``
    (in by -m): each corner moves along the sum of its sides' normals, scaled so that both
    sides move by m (exact for any convex polygon)."""
    P = np.asarray(P, float)
    c = P.mean(0)
    out = []
    for k in range(len(P)):
        normals = []
        for a, b in ((P[k - 1], P[k]), (P[k], P[(k + 1) % len(P)])):
            u = (b - a) / np.linalg.norm(b - a)
            n = np.array([u[1], -u[0]])
            normals.append(n if n @ (a - c) > 0 else -n)
        n1, n2 = normals
        out.append(P[k] + m * (n1 + n2) / (1.0 + n1 @ n2))
    return np.array(out)


def _band(p0, p1, m):
    """The rectangle within ``m`` of the segment p0-p1 (chart mm), ends included."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    n = np.array([-u[1], u[0]])
    return np.array([p0 - m * (u + n), p1 + m * (u - n), p1 + m * (u + n), p0 - m * (u - n)])


def _blocked(shape, chart, det, edge):
    """Label image (:data:`dfdcal.measure.strip.BLOCKED_LABELS`) of what may disturb the
    strip of ``edge``: the other rectangles and the markers, each grown by the chart's
    design blur radius (their blur reaches that far), the other sides of its own rectangle
    (a strip seen at a steep angle to the pixel rows reaches past its rectangle's corner)
    and everything outside the chart shrunk by it (the background is unknown)."""
    m = float(chart["max_blur_radius_mm"])
    W, Hh = chart["width_mm"], chart["height_mm"]
    lab = np.full(shape, 4, np.uint8)
    poly = lambda P: [np.rint(det.to_px(P)).astype(np.int32)]  # noqa: E731
    cv2.fillPoly(lab, poly(_grow([[0, 0], [W, 0], [W, Hh], [0, Hh]], -m)), 0)
    for r in chart["rectangles"]:
        if r["id"] != edge["rect"]:
            cv2.fillPoly(lab, poly(_grow(r["corners_mm"], m)), 2)
    for e in chart["edges"]:
        if e["rect"] == edge["rect"] and e["id"] != edge["id"]:
            cv2.fillPoly(lab, poly(_band(e["p0_mm"], e["p1_mm"], m)), 5)
    for mk in chart["markers"]:
        cv2.fillPoly(lab, poly(_grow(mk["corners_mm"], m)), 3)
    return lab


def measure_chart_edges(image: CaptureImage, chart, det):
    """Every edge of the chart, measured in its strip mapped into the image by ``det``;
    a strip cut by the image border, another rectangle, a marker, its rectangle's other
    sides or the chart's border is trimmed to its clean rows or rejected
    (:func:`dfdcal.measure.edge.measure_edge`)."""
    analyses = []
    for edge in chart["edges"]:
        p0, p1 = det.to_px([edge["roi_p0_mm"], edge["roi_p1_mm"]])
        mid = 0.5 * (np.asarray(edge["roi_p0_mm"]) + np.asarray(edge["roi_p1_mm"]))
        W = chart["roi_half_width_mm"]
        q = det.to_px([mid, mid + W * np.asarray(edge["normal_to_light"])])
        half = float(np.linalg.norm(q[1] - q[0]))
        analyses.append(measure_edge(image.mean, image.var, image.clipped, p0, p1, half,
                                     blocked=_blocked(image.mean.shape, chart, det, edge)))
    return analyses


def _summary(cap, analyses, located) -> CaptureReport:
    """Counts and medians over the used edges; a note per rejection and warning."""
    used = [a for a in analyses if a.measurement.used]
    notes = [f"edge {k}: rejected: {a.measurement.reject_reason}"
             for k, a in enumerate(analyses) if not a.measurement.used]
    notes += [f"edge {k}: warning: {w}" for k, a in enumerate(analyses) for w in a.warnings]
    med = lambda v: float(np.median(v)) if len(v) else float("nan")  # noqa: E731
    figures = {k: med([a.measurement.extra[k] for a in used]) for k in FIGURES}
    return CaptureReport(cap.name, cap.distance_m, cap.f_number, len(used),
                         len(analyses) - len(used), med([a.rms_width_px for a in used]),
                         figures, located, notes)


def _add_figures(analyses, pixel_pitch_m) -> None:
    """MTF50, MTF50P and MTF at Nyquist/2 (dfdcal.measure.sharpness) into every measured
    edge's attributes, lp/mm from the pitch of the frame's pixels."""
    for a in analyses:
        m = a.measurement
        if m.freq_cy_per_px.size:
            m.extra.update(sharpness_figures(m.freq_cy_per_px, m.mtf, pixel_pitch_m))


def measure_capture(cap, image: CaptureImage, chart=None, camera=None):
    """All edges of one capture: chart mode (``chart`` spec) or ROI mode (``cap.roi``).
    ``camera`` gives the expected chart scale at ``cap.distance_m`` (a size check) and the
    pixel pitch of the frames for the lp/mm figures (NaN without it).
    Returns (CaptureMeasurement, CaptureReport, detection or None)."""
    if cap.roi is not None:
        p0, p1, half = roi_edge_line(image.mean, cap.roi)
        analyses = [measure_edge(image.mean, image.var, image.clipped, p0, p1, half, cap.roi)]
        det, located = None, f"roi {list(cap.roi)}"
    else:
        det, located = _locate_chart(cap, image, chart, camera)
        analyses = measure_chart_edges(image, chart, det)
    _add_figures(analyses, None if camera is None else camera.pixel_pitch_m)
    cm = CaptureMeasurement(cap.name, cap.distance_m, cap.f_number, image.n_frames,
                            [str(p) for p in cap.images], [a.measurement for a in analyses],
                            list(image.notes))
    summary = _summary(cap, analyses, located)
    summary.notes[:0] = image.notes
    return cm, summary, det


@dataclass
class MeasureResult:
    """A measured manifest: the measurements (not yet written), a report per measured
    capture, the captures skipped with the reason, and (if asked for) the images."""

    measurements: MeasurementSet
    reports: list[CaptureReport]
    skipped: list[tuple[str, str]]
    images: dict[str, np.ndarray] = field(default_factory=dict)   # capture -> mean frame

    def table(self) -> str:
        """The summary printed at the end of `dfdcal measure`."""
        lines = [(f"{'capture':<24} {'D [m]':>7} {'f':>5} {'used':>5} {'rej':>4} "
                  f"{'LSF rms':>8} {'MTF50':>7} {'MTF50':>7} {'MTF50P':>7} {'MTF50P':>7} "
                  f"{'MTF at':>7}"),
                 (f"{'':<24} {'':>7} {'':>5} {'':>5} {'':>4} {'[px]':>8} {'[cy/px]':>7} "
                  f"{'[lp/mm]':>7} {'[cy/px]':>7} {'[lp/mm]':>7} {'Nyq/2':>7}")]
        for r in self.reports:
            g = r.figures
            lines.append(f"{r.name:<24} {r.distance_m:7.4f} {r.f_number:5.2g} {r.n_used:5d} "
                         f"{r.n_rejected:4d} {r.rms_width_px:8.3f} {g['mtf50_cy_per_px']:7.4f} "
                         f"{g['mtf50_lp_per_mm']:7.2f} {g['mtf50p_cy_per_px']:7.4f} "
                         f"{g['mtf50p_lp_per_mm']:7.2f} {g['mtf_half_nyquist']:7.3f}")
        lines.append("medians over the used edges; MTF50P: 50 % of the MTF peak (ISO 12233, "
                     "Burns 2000; dfdcal.measure.sharpness)")
        for name, why in self.skipped:
            lines.append(f"{name:<24} skipped: {why}")
        return "\n".join(lines)


def _record_size(ms: MeasurementSet, cap, image: CaptureImage) -> None:
    """Record the frame size (width, height) in ``ms``, the one size a calibration (and the
    table built from it) applies to; InputError when a capture's frames have another."""
    size = (int(image.mean.shape[1]), int(image.mean.shape[0]))
    if ms.image_size_px is None:
        ms.image_size_px = size
    elif size != ms.image_size_px:
        raise InputError(f"{cap.images[0]}: frame is {size[0]}x{size[1]} px but the earlier "
                         f"captures are {ms.image_size_px[0]}x{ms.image_size_px[1]}; a "
                         "calibration needs one image size (crop or re-shoot the capture)")


def _record_levels(ms: MeasurementSet, man, cap, image: CaptureImage, log) -> None:
    """Record the black/white levels the frames were read with and the effective pixel pitch
    (sensor pitch x ``pixel_pitch_factor``, 2 for a RAW CFA plane) from the first capture:
    one setting per calibration, so a later capture read with others is refused."""
    levels = (image.black_level, image.white_level, image.pixel_pitch_factor)
    if ms.black_level is None:
        ms.black_level, ms.white_level = image.black_level, image.white_level
        ms.camera = replace(man.camera,
                            pixel_pitch_m=man.camera.pixel_pitch_m * image.pixel_pitch_factor)
        if image.pixel_pitch_factor != 1:
            log(f"pixel pitch factor {image.pixel_pitch_factor:g} (channel {ms.channel} at the "
                f"CFA's own sites): effective pixel pitch {ms.camera.pixel_pitch_m * 1e6:g} um")
    elif levels != (ms.black_level, ms.white_level,
                    ms.camera.pixel_pitch_m / man.camera.pixel_pitch_m):
        raise InputError(f"{cap.images[0]}: read with black/white level {image.black_level:g}/"
                         f"{image.white_level:g} DN and pixel pitch factor "
                         f"{image.pixel_pitch_factor:g}, unlike the earlier captures "
                         f"({ms.black_level:g}/{ms.white_level:g} DN); use one file type "
                         "and bit depth, or set camera.black_level/white_level")


def measure_manifest(manifest_path, channel="luma", skip_bad=False, keep_images=False,
                     progress: Progress | None = None, log=None) -> MeasureResult:
    """`dfdcal measure`: every capture of a manifest -> MeasurementSet (not yet written).

    A capture that cannot be measured (unreadable or inconsistent frames, chart not found)
    raises InputError naming the file, unless ``skip_bad``: then it is reported and left out.
    ``keep_images`` keeps each measured capture's averaged frame in ``MeasureResult.images``
    (for :func:`dfdcal.plots.measure.plot_captures`).
    ``progress(done, total, capture name)`` is called per capture; ``log(message)`` gets
    the skipped captures and the per-edge rejections and warnings.
    """
    man = load_manifest(manifest_path)
    chart = load_spec(man.target) if man.target is not None else None
    # levels None until the first capture is read (from the files unless the manifest says)
    ms = MeasurementSet(man.camera, man.response, None, None,
                        chart["chart_id"] if chart else "", channel=channel)
    log = log or (lambda m: None)
    res = MeasureResult(ms, [], [])
    total = len(man.captures)
    report(progress, 0, total)
    for done, cap in enumerate(man.captures, 1):
        try:
            image = load_capture(cap.images, man.response, man.black_level, man.white_level,
                                 channel, cap.page)
            _record_size(ms, cap, image)
            _record_levels(ms, man, cap, image, log)
            for f in cap.images:
                for note in exif_warnings(f, cap.f_number, man.camera.focal_length_m * 1e3):
                    log(f"warning: {note}")
            cm, summary, _ = measure_capture(cap, image, chart, ms.camera)
        except InputError as e:
            if not skip_bad:
                raise
            res.skipped.append((cap.name, str(e)))
            log(f"skipped {cap.name}: {e}")
        else:
            ms.captures.append(cm)
            res.reports.append(summary)
            for note in summary.notes:
                log(f"{cap.name}: {note}")
            if keep_images:
                res.images[cap.name] = image.mean
        report(progress, done, total, cap.name)
    if not ms.captures:
        raise InputError(f"{manifest_path}: no capture could be measured "
                         f"({len(res.skipped)} skipped); nothing written")
    return res
