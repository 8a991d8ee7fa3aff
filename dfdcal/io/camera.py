"""The one camera codec: Camera <-> the dict of its fields stored in dfdcal files.

The fields keep the names they have always had in the files, so files stay identical:

- ``focal_length_m``, ``focus_distance_m``, ``pixel_pitch_m``, metres;
- the f-numbers (image 1 = smaller aperture first) either as ``f_number_1``,
  ``f_number_2`` (HDF5 attributes of a table's /camera group, docs/table-format.md sec. 7)
  or as a list ``f_numbers`` (the JSON camera of measurements.h5 and psf.h5; a
  measurements file of one aperture holds one).

The captures manifest (YAML written by hand) uses millimetres and micrometres instead
(``focal_length_mm``, ``pixel_pitch_um``) and no f-numbers: ``MANIFEST_KEYS``,
``to_manifest`` and ``from_manifest``.
"""

from __future__ import annotations

from dfdcal.optics.camera import Camera

#: Field names of the three lengths, in metres, in the order they are written.
LENGTH_KEYS = ("focal_length_m", "focus_distance_m", "pixel_pitch_m")
#: The two f-number spellings: separate attributes, or one JSON list.
F_NUMBER_KEYS = ("f_number_1", "f_number_2")
F_NUMBERS_KEY = "f_numbers"
#: The manifest's camera lengths: key and its units per metre (mm, m, um).
MANIFEST_KEYS = (("focal_length_mm", 1e3), ("focus_distance_m", 1.0), ("pixel_pitch_um", 1e6))
#: Decimal places the manifest's mm and um are rounded to, dropping float noise of the unit
#: conversion (0.05 m * 1e3 = 50.00000000000001 mm) without changing any real value.
MANIFEST_DIGITS = 9


def to_dict(camera: Camera, f_numbers: str = "pair") -> dict:
    """The camera's fields as floats; ``f_numbers`` "pair" writes ``f_number_1`` and
    ``f_number_2``, "list" a list ``f_numbers`` (see the module docstring)."""
    d = {k: float(getattr(camera, k)) for k in LENGTH_KEYS}
    fn = [float(v) for v in camera.f_numbers]
    if f_numbers == "pair":
        f1, f2 = fn      # a table's camera: always two apertures
        return d | {F_NUMBER_KEYS[0]: f1, F_NUMBER_KEYS[1]: f2}
    if f_numbers == "list":
        return d | {F_NUMBERS_KEY: fn}
    raise ValueError(f"f_numbers must be 'pair' or 'list', got {f_numbers!r}")


def from_dict(d) -> Camera:
    """The Camera of a dict written by ``to_dict`` (either f-number spelling); extra keys
    are ignored. OpticsError for values a camera cannot have."""
    fn = d[F_NUMBERS_KEY] if F_NUMBERS_KEY in d else [d[k] for k in F_NUMBER_KEYS]
    return Camera(*(float(d[k]) for k in LENGTH_KEYS), tuple(float(v) for v in fn))


def to_manifest(camera: Camera) -> dict:
    """The manifest's camera lengths: mm and um rounded to MANIFEST_DIGITS, metres as is."""
    return {key: getattr(camera, k) if per_m == 1.0
            else round(getattr(camera, k) * per_m, MANIFEST_DIGITS)
            for (key, per_m), k in zip(MANIFEST_KEYS, LENGTH_KEYS)}


def from_manifest(lengths: dict, f_numbers: tuple[float, ...]) -> Camera:
    """The Camera of the manifest's lengths (numbers keyed as in MANIFEST_KEYS) and the
    captures' f-numbers (two, larger first; or one). OpticsError for values a camera cannot have."""
    return Camera(*(lengths[key] if per_m == 1.0 else lengths[key] * (1.0 / per_m)
                    for key, per_m in MANIFEST_KEYS), f_numbers)
