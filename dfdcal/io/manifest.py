"""The captures manifest (YAML): which images show the chart at which distance and f-number.

Format (see docs/optics.md)::

    camera:
      focal_length_mm: 50.0
      focus_distance_m: 1.0
      pixel_pitch_um: 12.0
      response: linear          # linear | srgb | gamma:<g>
      black_level: 0            # DN; default 0 (RAW files: the file's levels)
      white_level: 65535        # DN; values at or above it count as clipped; default: the
                                # largest code of the file's bit depth (255 for 8-bit)
      page: 1                   # optional: the page of multi-page TIFFs (also per capture)
    target: chart.yaml          # the chart spec written by `dfdcal target`
    captures:
      - images: ["cal/d0.800_f2.0_*.png"]   # globs relative to this file; frames are averaged
        distance_m: 0.800                  # lens to chart plane
        f_number: 2.0
        # roi: [x, y, w, h]   optional: one straight edge in this pixel box, no chart needed
        # page: 0             optional: TIFF page to read (overrides camera.page)

This module is the only place that knows the format; it parses into typed objects and
validates every field, raising ``InputError`` naming the manifest, the entry and the fix.
"""

from __future__ import annotations

import glob
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from dfdcal.errors import InputError
from dfdcal.io import camera as camera_codec
from dfdcal.io.response import parse_response
from dfdcal.io.yamlfile import read_yaml
from dfdcal.optics.camera import Camera, OpticsError

_CAMERA_REQUIRED = {key for key, _ in camera_codec.MANIFEST_KEYS}
_CAMERA_KEYS = _CAMERA_REQUIRED | {"response", "black_level", "white_level", "page"}
_TOP_KEYS = {"camera", "target", "captures"}
_CAPTURE_KEYS = {"images", "distance_m", "f_number", "roi", "name", "page"}


@dataclass(frozen=True)
class CaptureSpec:
    """One capture: N frames of the chart (or of one edge inside ``roi``) at one setting."""

    name: str
    images: tuple[Path, ...]
    distance_m: float
    f_number: float
    roi: tuple[int, int, int, int] | None = None
    page: int | None = None      # TIFF page; None = a single-page file


@dataclass(frozen=True)
class Manifest:
    path: Path
    camera: Camera
    response: str
    black_level: float | None    # None: 0, or the RAW file's levels
    white_level: float | None    # None: the largest code of each file's bit depth
    target: Path | None
    captures: tuple[CaptureSpec, ...]

    @property
    def f_numbers(self) -> tuple[float, ...]:
        """Distinct f-numbers, largest (smallest aperture, image 1) first."""
        return tuple(sorted({c.f_number for c in self.captures}, reverse=True))


def _number(value, where: str, positive: bool = True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected a number, got {value!r}") from None
    if positive and not v > 0:
        raise InputError(f"{where}: must be positive, got {value!r}")
    return v


def _unknown(d: dict, allowed: set, where: str):
    extra = sorted(set(d) - allowed)
    if extra:
        raise InputError(f"{where}: unknown key(s) {', '.join(map(str, extra))}; "
                         f"allowed: {', '.join(sorted(allowed))}")


def _parse_camera(d, where: str, f_numbers: tuple[float, ...]):
    if not isinstance(d, dict):
        raise InputError(f"{where}: 'camera' must be a mapping with {', '.join(sorted(_CAMERA_REQUIRED))}")
    _unknown(d, _CAMERA_KEYS, f"{where}: camera")
    missing = sorted(_CAMERA_REQUIRED - set(d))
    if missing:
        raise InputError(f"{where}: camera is missing {', '.join(missing)}")
    lengths = {key: _number(d[key], f"{where}: camera.{key}")
               for key, _ in camera_codec.MANIFEST_KEYS}
    response = str(d.get("response", "linear"))
    try:
        parse_response(response)
    except InputError as e:
        raise InputError(f"{where}: camera.{e}") from None
    black = d.get("black_level")
    white = d.get("white_level")
    if black is not None:
        black = _number(black, f"{where}: camera.black_level", positive=False)
    if white is not None:
        white = _number(white, f"{where}: camera.white_level")
    if white is not None and white <= (black or 0.0):
        raise InputError(f"{where}: camera.white_level ({white}) must exceed black_level ({black})")
    try:
        cam = camera_codec.from_manifest(lengths, f_numbers)
    except OpticsError as e:
        raise InputError(f"{where}: camera: {e}") from None
    return cam, response, black, white


def _parse_capture(d, i: int, base: Path, where: str) -> CaptureSpec:
    here = f"{where}: captures[{i}]"
    if not isinstance(d, dict):
        raise InputError(f"{here}: must be a mapping with images, distance_m, f_number")
    _unknown(d, _CAPTURE_KEYS, here)
    for key in ("images", "distance_m", "f_number"):
        if key not in d:
            raise InputError(f"{here}: missing '{key}'")
    patterns = d["images"]
    if isinstance(patterns, str):
        patterns = [patterns]
    if not isinstance(patterns, list) or not patterns:
        raise InputError(f"{here}.images: expected a list of glob patterns")
    files: list[Path] = []
    for pat in patterns:
        hits = sorted(glob.glob(str(base / str(pat))))
        if not hits:
            raise InputError(f"{here}.images: pattern {pat!r} matches no file (relative to {base})")
        files.extend(Path(h) for h in hits)
    distance = _number(d["distance_m"], f"{here}.distance_m")
    f_number = _number(d["f_number"], f"{here}.f_number")
    roi = d.get("roi")
    if roi is not None:
        if (not isinstance(roi, list) or len(roi) != 4
                or not all(isinstance(v, int) for v in roi) or roi[2] <= 0 or roi[3] <= 0):
            raise InputError(f"{here}.roi: expected [x, y, w, h] in whole pixels with w, h > 0, got {roi!r}")
        roi = tuple(roi)
    name = str(d.get("name", f"c{i:02d}_d{distance:.3f}_f{f_number:g}"))
    page = _page(d.get("page"), f"{here}.page")
    return CaptureSpec(name, tuple(files), distance, f_number, roi, page)


def _page(value, where: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise InputError(f"{where}: expected a page number 0, 1, ..., got {value!r}")
    return value


def load_manifest(path) -> Manifest:
    """Parse and validate a captures manifest; raises InputError with a one-line reason."""
    path = Path(path)
    where = str(path)
    doc = read_yaml(path, "manifest", "captures manifest (YAML)")
    if not isinstance(doc, dict):
        raise InputError(f"{where}: expected a mapping with camera, target, captures")
    _unknown(doc, _TOP_KEYS, where)
    for key in ("camera", "captures"):
        if key not in doc:
            raise InputError(f"{where}: missing '{key}'")
    if not isinstance(doc["captures"], list) or not doc["captures"]:
        raise InputError(f"{where}: 'captures' must be a non-empty list")
    base = path.parent
    captures = tuple(_parse_capture(c, i, base, where) for i, c in enumerate(doc["captures"]))
    names = [c.name for c in captures]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{where}: capture names repeat: {', '.join(dup)}; give each a unique 'name'")
    fn = tuple(sorted({c.f_number for c in captures}, reverse=True))
    if len(fn) > 2:
        raise InputError(f"{where}: captures use {len(fn)} f-numbers {list(fn)}; use one (MTF "
                         "measurement only) or two (depth from defocus compares two apertures)")
    camera, response, black, white = _parse_camera(doc["camera"], where, fn)
    page = _page(doc["camera"].get("page"), f"{where}: camera.page")
    if page is not None:
        captures = tuple(c if c.page is not None else replace(c, page=page) for c in captures)
    target = doc.get("target")
    if target is not None:
        target = base / str(target)
        if not target.exists():
            raise InputError(f"{where}: target {str(target)!r} does not exist")
    elif any(c.roi is None for c in captures):
        raise InputError(f"{where}: no 'target' chart spec, so every capture needs a 'roi'")
    return Manifest(path, camera, response, black, white, target, captures)


def dump_manifest(path, camera: Camera, captures, target=None, response: str = "linear",
                  black_level: float | None = 0, white_level: float | None = 65535) -> None:
    """Write a manifest (used by the simulator); image globs are made relative to ``path``.
    A level None is left out (then read from each file)."""
    path = Path(path)
    levels = {"black_level": black_level, "white_level": white_level}
    doc = {
        "camera": {
            **camera_codec.to_manifest(camera),
            "response": response,
            **{k: v for k, v in levels.items() if v is not None},
        },
        "captures": [
            {k: v for k, v in {
                "name": c.name,
                "images": [str(Path(p)) for p in c.images],
                "distance_m": float(c.distance_m),
                "f_number": float(c.f_number),
                "roi": list(c.roi) if c.roi else None,
                "page": c.page,
            }.items() if v is not None}
            for c in captures
        ],
    }
    if target is not None:
        doc["target"] = str(target)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
