"""The capture settings a calibration was measured with, carried measurements.h5 -> psf.h5
-> table (format 1.1: the ``/capture`` group of each file, docs/table-format.md sec. 7).

A depth map is only right when its frames are linearized as the calibration captures were
(dfdcal.io.response) and have their size (the PSF varies over the field, and the chart's
blur was measured at this resolution), so `dfdcal depth` applies these by default.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Attribute names of the image size (pixels) in a ``/capture`` group.
SIZE_KEYS = ("image_width_px", "image_height_px")


@dataclass(frozen=True)
class CaptureSettings:
    """response (linear | srgb | gamma:<g>), black and white level (DN), the channel the
    frames were reduced to ("" when not recorded) and the frame size (width, height) in
    pixels (None when not recorded)."""

    response: str = "linear"
    black_level: float = 0.0
    white_level: float = 65535.0
    channel: str = ""
    image_size_px: tuple[int, int] | None = None

    def to_attrs(self) -> dict:
        """The ``/capture`` attributes: strings, float64 levels, integer sizes."""
        d = {"response": str(self.response), "black_level": float(self.black_level),
             "white_level": float(self.white_level), "channel": str(self.channel)}
        if self.image_size_px is not None:
            d |= {k: int(v) for k, v in zip(SIZE_KEYS, self.image_size_px)}
        return d

    @classmethod
    def from_attrs(cls, attrs) -> CaptureSettings:
        """The settings of a ``/capture`` group's attributes (as ``to_attrs`` writes them)."""
        size = (tuple(int(attrs[k]) for k in SIZE_KEYS)
                if all(k in attrs for k in SIZE_KEYS) else None)
        return cls(_text(attrs["response"]), float(attrs["black_level"]),
                   float(attrs["white_level"]), _text(attrs.get("channel", "")), size)


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)
