"""Camera response: digital numbers <-> linear exposure.

A response is ``linear``, ``srgb`` or ``gamma:<g>`` (DN proportional to exposure^(1/g)).
Depth from defocus compares blur, which is linear in exposure, so every image is
linearized before any measurement (the paper corrected its images radiometrically, sec. III).
"""

from __future__ import annotations

import numpy as np

from dfdcal.errors import InputError


def parse_response(text: str) -> tuple[str, float]:
    """'linear' | 'srgb' | 'gamma:<g>' -> (kind, gamma); raises InputError otherwise."""
    t = str(text).strip().lower()
    if t in ("linear", "srgb"):
        return t, 1.0
    if t.startswith("gamma:"):
        try:
            g = float(t.split(":", 1)[1])
        except ValueError:
            g = -1.0
        if g > 0:
            return "gamma", g
    raise InputError(f"response {text!r} is not one of linear, srgb, gamma:<g> (e.g. gamma:2.2)")


def linearize(dn, response: str = "linear", black_level: float = 0.0,
              white_level: float = 65535.0) -> np.ndarray:
    """Map DN to linear exposure in [0, 1] (1 = white level), black level subtracted."""
    kind, g = parse_response(response)
    v = (np.asarray(dn, dtype=np.float64) - black_level) / (white_level - black_level)
    if kind == "linear":
        return v
    v = np.clip(v, 0.0, None)
    if kind == "gamma":
        return v**g
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def encode(linear, response: str = "linear") -> np.ndarray:
    """Inverse of ``linearize`` without black level, for the simulator: linear -> [0, 1] signal."""
    kind, g = parse_response(response)
    v = np.clip(np.asarray(linear, dtype=np.float64), 0.0, None)
    if kind == "linear":
        return v
    if kind == "gamma":
        return v ** (1.0 / g)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
