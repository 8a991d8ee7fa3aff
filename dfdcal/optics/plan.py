"""The plan: blur radii, depth resolution and recommended sizes over a working range.

What `dfdcal plan` prints. Everything follows from the thin-lens camera
(:mod:`dfdcal.optics.camera`): blur radii from eq. (7) and (15), depth resolution from the
derivative of eq. (7), the h3 kernel and local window sizes that eq. (72) needs (N > k).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dfdcal.optics.camera import Camera, OpticsError, inverse_spaced

#: Blur-difference change (px) that defines the depth resolution column: 0.1 px is about
#: the precision of a sub-entry blur estimate on a good local window.
RESOLUTION_PX = 0.1
#: The h3 kernel covers this many times the largest blur difference R2 - R1 (the kernel's
#: tails reach beyond the difference of the blur radii) ...
KERNEL_COVER = 1.5
#: ... plus this margin (px) on each side.
KERNEL_MARGIN_PX = 2
#: Calibration extends this fraction of the range's inverse-distance width beyond each end,
#: so tables never extrapolate the calibration.
CALIBRATION_PAD = 0.05


@dataclass(frozen=True)
class PlanRow:
    """One distance of the plan: blur radii |R_p| at f_1 and f_2 (eq. 7, 15), their
    difference, and the depth change (mm) that moves the difference by RESOLUTION_PX."""

    distance_m: float
    radius1_px: float
    radius2_px: float
    blur_difference_px: float
    mm_per_0p1px: float


@dataclass(frozen=True)
class Plan:
    """What `dfdcal plan` prints: blur and depth resolution over a working range."""

    camera: Camera
    near_m: float
    far_m: float
    side: str
    rows: tuple[PlanRow, ...]
    kernel_size: int
    window_size: int
    calibration_distances_m: tuple[float, ...]

    def to_dict(self) -> dict:
        c = self.camera
        return {
            "camera": {"focal_length_m": c.focal_length_m, "focus_distance_m": c.focus_distance_m,
                       "pixel_pitch_m": c.pixel_pitch_m, "f_number_1": c.f_numbers[0],
                       "f_number_2": c.f_numbers[1], "sensor_distance_m": c.sensor_distance_m},
            "near_m": self.near_m, "far_m": self.far_m, "side": self.side,
            "rows": [r.__dict__ for r in self.rows],
            "recommended": {"kernel_size": self.kernel_size, "window_size": self.window_size,
                            "calibration_distances_m": list(self.calibration_distances_m)},
        }

    def format(self) -> str:
        c = self.camera
        f1, f2 = c.f_numbers
        lines = [
            f"camera: F = {c.focal_length_m * 1e3:g} mm, focus {c.focus_distance_m:g} m "
            f"(D_i = {c.sensor_distance_m * 1e3:.3f} mm), pixel {c.pixel_pitch_m * 1e6:g} um, "
            f"f/{f1:g} (image 1) and f/{f2:g} (image 2)",
            f"range: {self.near_m:g}-{self.far_m:g} m, {self.side} side of focus",
            "",
            f"{'D_o [m]':>8} {'R1 [px]':>8} {'R2 [px]':>8} {'R2-R1':>8} {'mm/0.1px':>9}",
        ]
        for r in self.rows:
            lines.append(f"{r.distance_m:8.4f} {r.radius1_px:8.2f} {r.radius2_px:8.2f} "
                         f"{r.blur_difference_px:8.2f} {r.mm_per_0p1px:9.2f}")
        cal = ", ".join(f"{d:.3f}" for d in self.calibration_distances_m)
        lines += ["",
                  f"recommended h3 kernel size k: {self.kernel_size} px "
                  f"(covers {KERNEL_COVER:g}x the largest blur difference + {KERNEL_MARGIN_PX} px "
                  "on each side)",
                  f"recommended local window N:   {self.window_size} px "
                  "(k plus the largest image-2 blur diameter, eq. 72 needs N > k)",
                  f"recommended calibration distances [m] ({len(self.calibration_distances_m)}, "
                  f"uniform in 1/D, {CALIBRATION_PAD * 100:g}% beyond each end): {cal}"]
        return "\n".join(lines)


def plan_range(camera: Camera, near_m: float, far_m: float, steps: int = 7,
               n_calibration: int = 11) -> Plan:
    """Blur radii (eq. 7, 15), blur difference and depth resolution over [near, far].

    Depth resolution is the distance change that moves the blur difference R2 - R1 by
    RESOLUTION_PX: RESOLUTION_PX / |d(R2 - R1)/dD_o|, from the derivative of eq. (7). The
    recommended kernel size k covers the blur difference; the local window N adds the
    largest image-2 blur diameter, since eq. (72) needs N > k. The calibration distances
    are uniform in 1/D (blur is affine in 1/D_o, eq. 7).
    """
    side = camera.range_side(near_m, far_m)
    if steps < 2:
        raise OpticsError(f"steps must be at least 2, got {steps}")
    f1, f2 = camera.f_numbers
    rows = []
    for d in inverse_spaced(near_m, far_m, steps):
        r1, r2 = abs(camera.blur_radius_px(d, f1)), abs(camera.blur_radius_px(d, f2))
        slope = abs(camera.dblur_ddistance_px(d, f2) - camera.dblur_ddistance_px(d, f1))
        rows.append(PlanRow(float(d), float(r1), float(r2), float(r2 - r1),
                            RESOLUTION_PX / slope * 1e3))
    max_diff = max(r.blur_difference_px for r in rows)
    max_r2 = max(r.radius2_px for r in rows)
    k = 2 * int(np.ceil(KERNEL_COVER * max_diff + KERNEL_MARGIN_PX)) + 1
    n = k + 2 * int(np.ceil(max_r2))
    n += 1 - n % 2
    # Calibration spans the range plus CALIBRATION_PAD of its inverse-distance width at each
    # end, without crossing the focus distance (at most half-way towards it).
    inv_near, inv_far = 1 / near_m, 1 / far_m
    pad = CALIBRATION_PAD * abs(inv_near - inv_far)
    inv_focus = 1 / camera.focus_distance_m
    lo, hi = inv_near + pad, inv_far - pad
    if side == "near":
        hi = max(hi, inv_focus + 0.5 * (inv_far - inv_focus))
    else:
        lo = min(lo, inv_focus - 0.5 * (inv_focus - inv_near))
    cal = tuple(float(v) for v in 1.0 / np.linspace(lo, hi, n_calibration))
    return Plan(camera, near_m, far_m, side, tuple(rows), k, n, cal)
