"""Radiometry of a simulated capture: vignetting, exposure, sensor noise, response, quantization.

The irradiance that reaches the sensor scales as 1/f^2 (the image-side solid angle of the
aperture; Born & Wolf, *Principles of Optics*, sec. 4.8), so the larger aperture's image is
brighter by (f_1 / f_2)^2. The sensor counts photo-electrons (Poisson shot noise, variance =
mean), adds Gaussian read noise, applies the camera response (dfdcal.io.response) and
quantizes to 8 or 16 bit DN, clipping at the white level. The paper averaged frames to
reduce this noise (sec. III: 16 frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dfdcal.io.response import encode

#: Bit depths a frame can be written with (PNG: uint8 or uint16).
BIT_DEPTHS = (8, 16)


def vignetting_gain(shape, f_number: float, strength: float, reference_f_number: float = 2.0):
    """Radial fall-off 1 - a (r / r_corner)^2, with a = strength (f_ref / f)^2.

    A larger aperture vignettes more (the lens barrel cuts more of the oblique pencil), so
    the two images' brightness ratio varies across the field, as with a real lens.
    ``strength`` is the corner fall-off at ``reference_f_number``.
    """
    if strength == 0:
        return np.ones(shape)
    h, w = shape
    y, x = np.mgrid[:h, :w]
    r2 = ((x - (w - 1) / 2) ** 2 + (y - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    return 1.0 - strength * (reference_f_number / f_number) ** 2 * r2


@dataclass(frozen=True)
class Sensor:
    """Photon-counting sensor: exposure scales as (reference_f_number / f)^2.

    A white surface at ``reference_f_number`` (set it to the larger aperture, so neither
    image clips) collects ``white_fraction`` of the full well.
    """

    full_well_e: float = 20000.0
    read_noise_e: float = 3.0
    bit_depth: int = 16
    black_level_dn: float = 0.0
    reference_f_number: float = 1.3
    white_fraction: float = 0.8
    response: str = "linear"

    @property
    def white_level_dn(self) -> int:
        return 2**self.bit_depth - 1

    @property
    def dtype(self):
        """The integer type of a frame of this bit depth."""
        return np.uint8 if self.bit_depth == 8 else np.uint16

    def electrons(self, irradiance, f_number):
        """Mean photo-electrons: irradiance (white = 1) times the exposure, which scales as
        1/f^2 relative to ``reference_f_number``."""
        return (np.asarray(irradiance) * self.white_fraction * self.full_well_e
                * (self.reference_f_number / f_number) ** 2)


def expose(irradiance, f_number: float, sensor: Sensor, rng: np.random.Generator,
           n_frames: int = 1) -> list[np.ndarray]:
    """Noisy quantized frames of one irradiance image.

    Each frame: Poisson shot noise on the mean electrons + Gaussian read noise, the camera
    response applied to the fraction of the full well, the black level added, rounding to
    DN and clipping to [0, white level].
    """
    if sensor.bit_depth not in BIT_DEPTHS:
        raise ValueError("bit_depth must be 8 or 16")
    mean_e = np.clip(sensor.electrons(irradiance, f_number), 0, None)
    top = sensor.white_level_dn
    frames = []
    for _ in range(n_frames):
        e = rng.poisson(mean_e) + rng.normal(0.0, sensor.read_noise_e, mean_e.shape)
        signal = encode(np.clip(e / sensor.full_well_e, 0, None), sensor.response)
        dn = sensor.black_level_dn + signal * (top - sensor.black_level_dn)
        frames.append(np.clip(np.rint(dn), 0, top).astype(sensor.dtype))
    return frames
