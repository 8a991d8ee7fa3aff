"""Thin-lens camera model: blur radius <-> object distance (Ens & Lawrence 1993, sec. I-C).

All lengths are in metres unless the name says otherwise (``_px`` = sensor pixels).
The sign convention follows eq. (7): R > 0 for objects nearer than the focus distance
(the paper's set-up, footnote 2), R < 0 beyond it. The blur *size* is |R|.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class OpticsError(ValueError):
    """A camera or range that the thin-lens model cannot work with."""


# --- eq. (6)-(8), vectorized over every argument (the fit varies F and D_f per sample) -----

def sensor_distance(focal_length_m, focus_distance_m):
    """Lens to sensor distance D_i = F D_f / (D_f - F): the lens law, eq. (6), at focus."""
    F, Df = np.asarray(focal_length_m, dtype=float), np.asarray(focus_distance_m, dtype=float)
    return F * Df / (Df - F)


def blur_radius(focal_length_m, focus_distance_m, f_number, distance_m):
    """Signed blur-circle radius R = (F D_i + F D_o - D_i D_o) / (2 f D_o), eq. (7), metres.

    R > 0 for objects nearer than the focus distance, R < 0 beyond it.
    """
    F, Di = np.asarray(focal_length_m, dtype=float), sensor_distance(focal_length_m,
                                                                      focus_distance_m)
    Do = np.asarray(distance_m, dtype=float)
    return (F * Di + F * Do - Di * Do) / (2.0 * np.asarray(f_number, dtype=float) * Do)


def distance_from_blur(focal_length_m, focus_distance_m, f_number, radius_m):
    """Object distance from a signed blur radius, D_o = F D_i / (2 f R + D_i - F), eq. (8)."""
    F, Di = np.asarray(focal_length_m, dtype=float), sensor_distance(focal_length_m,
                                                                      focus_distance_m)
    return F * Di / (2.0 * np.asarray(f_number, dtype=float) * np.asarray(radius_m, dtype=float)
                     + Di - F)


@dataclass(frozen=True)
class Camera:
    """A thin-lens camera focused at ``focus_distance_m``.

    Parameters
    ----------
    focal_length_m : float
        Focal length F.
    focus_distance_m : float
        Object distance that is in sharp focus; fixes the sensor distance D_i by the
        lens law, eq. (6).
    pixel_pitch_m : float
        Sensor pixel pitch; the digitization ratio of eq. (15) is P = 1 / pitch.
    f_numbers : tuple of float
        (f_1, f_2): image 1 is the smaller aperture (larger f-number), image 2 the larger.
        A camera measured at one aperture only (``dfdcal measure`` of a single f-number,
        for its MTF figures) has ``(f,)``; depth from defocus (fit, table) needs two.
    """

    focal_length_m: float
    focus_distance_m: float
    pixel_pitch_m: float
    f_numbers: tuple[float, ...] = field(default=(2.0, 1.3))

    def __post_init__(self):
        for name in ("focal_length_m", "focus_distance_m", "pixel_pitch_m"):
            if not getattr(self, name) > 0:
                raise OpticsError(f"camera {name} must be positive, got {getattr(self, name)}")
        if self.focus_distance_m <= self.focal_length_m:
            raise OpticsError(
                f"focus distance {self.focus_distance_m} m must exceed the focal length "
                f"{self.focal_length_m} m (a real image needs D_o > F)")
        if len(self.f_numbers) not in (1, 2):
            raise OpticsError(f"a camera has one or two f-numbers, got {self.f_numbers}")
        if not all(f > 0 for f in self.f_numbers):
            raise OpticsError(f"f-numbers must be positive, got {self.f_numbers}")
        if len(self.f_numbers) == 2 and self.f_numbers[0] <= self.f_numbers[1]:
            raise OpticsError(
                f"f_numbers must be (smaller aperture, larger aperture) with f_1 > f_2, "
                f"got {self.f_numbers}; swap them")

    @property
    def sensor_distance_m(self) -> float:
        """D_i, lens to sensor, from the lens law eq. (6) at the focus distance."""
        return float(sensor_distance(self.focal_length_m, self.focus_distance_m))

    @property
    def pixels_per_m(self) -> float:
        """The digitization ratio P of eq. (15)."""
        return 1.0 / self.pixel_pitch_m

    def magnification(self, distance_m):
        """Image scale D_i / D_o of a fronto-parallel plane (chief ray through the lens centre)."""
        return self.sensor_distance_m / np.asarray(distance_m, dtype=float)

    def blur_radius_m(self, distance_m, f_number):
        """Signed blur-circle radius R, eq. (7)."""
        return blur_radius(self.focal_length_m, self.focus_distance_m, f_number, distance_m)

    def blur_radius_px(self, distance_m, f_number):
        """Signed blur radius in pixels, R_p = R P, eq. (15)."""
        return self.blur_radius_m(distance_m, f_number) * self.pixels_per_m

    def distance_from_blur_m(self, radius_m, f_number):
        """Object distance from a signed blur radius, eq. (8)."""
        return distance_from_blur(self.focal_length_m, self.focus_distance_m, f_number, radius_m)

    def distance_from_blur_px(self, radius_px, f_number):
        """eq. (8) with R given in pixels (eq. 15 inverted)."""
        return self.distance_from_blur_m(np.asarray(radius_px, dtype=float) / self.pixels_per_m,
                                         f_number)

    def dblur_ddistance_px(self, distance_m, f_number):
        """dR_p/dD_o in pixels per metre: differentiating eq. (7) gives -F D_i P / (2 f D_o^2)."""
        F, Di = self.focal_length_m, self.sensor_distance_m
        Do = np.asarray(distance_m, dtype=float)
        return -F * Di * self.pixels_per_m / (2.0 * f_number * Do**2)

    def side(self, distance_m: float) -> str:
        """'near' (in front of focus, R > 0), 'far' (behind it, R < 0) or 'focus'."""
        d = float(distance_m)
        if np.isclose(d, self.focus_distance_m, rtol=1e-9, atol=0):
            return "focus"
        return "near" if d < self.focus_distance_m else "far"

    def range_side(self, near_m: float, far_m: float) -> str:
        """Side of focus of the range [near, far]; a range that touches or straddles the
        focus distance is an error, because |R| is not monotonic across it."""
        if not (0 < near_m < far_m):
            raise OpticsError(f"range must satisfy 0 < near < far, got near={near_m}, far={far_m}")
        if near_m <= self.focal_length_m:
            raise OpticsError(f"near distance {near_m} m is inside the focal length")
        sides = {self.side(near_m), self.side(far_m)}
        if "focus" in sides or len(sides) > 1:
            raise OpticsError(
                f"range {near_m}-{far_m} m contains the focus distance {self.focus_distance_m} m: "
                "depth is ambiguous there (the same blur occurs on both sides of focus); "
                "choose a range entirely in front of or behind the focus distance")
        return sides.pop()


#: The paper's set-up (sec. III): 50 mm lens focused at 1 m, f/2.0 and f/1.3. The pixel pitch
#: (12 um) is our choice: it gives blur radii of 3-21 px over the working range, close to the
#: paper's 512x512 digitization of a 2/3" CCD.
REFERENCE_CAMERA = Camera(focal_length_m=0.050, focus_distance_m=1.0, pixel_pitch_m=12e-6,
                          f_numbers=(2.0, 1.3))
#: The paper's working range (sec. III): 0.80 <= D_o <= 0.95 m.
REFERENCE_RANGE = (0.80, 0.95)


def inverse_spaced(near_m: float, far_m: float, n: int) -> np.ndarray:
    """n distances from near to far, uniform in 1/D (blur is affine in 1/D_o, eq. 7)."""
    return 1.0 / np.linspace(1.0 / near_m, 1.0 / far_m, n)
