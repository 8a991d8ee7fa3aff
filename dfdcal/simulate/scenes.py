"""The paper's test scenes with their true depth maps (sec. III).

A scene is (radiance, depth map to render, occluders, true depth map): the surface behind
everything, rendered by the scatter model, plus fronto-parallel occluders
``(radiance, coverage alpha, depth_m)`` composited in front of it
(:func:`dfdcal.simulate.render.render_scene`).

- 'slanted': the alphabet sheet on a plane receding from 0.95 m (left) to 0.80 m (right),
  sec. III-A, Figs. 4-5;
- 'step': a near textured plane occluding a far one (an occlusion edge, sec. III-B);
- 'edges': a shadow edge, an occlusion edge and a printed grey ramp edge, sec. III-B,
  Figs. 9-11.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.special import erf

from dfdcal.errors import InputError

#: Scene names accepted by :func:`scene_truth` (and `dfdcal simulate scene --scene`).
SCENES = ("slanted", "step", "edges")

#: Reflectance of the printed letters and contrast up to the paper (0.05 -> 0.95): a
#: printed black is not a perfect absorber nor paper a perfect reflector.
TEXT_INK = 0.05
TEXT_CONTRAST = 0.9
#: Hershey-simplex glyph height (px) at font scale 1, to size letters of ``letter_px``.
HERSHEY_PX_PER_SCALE = 22.0
#: The step scene's planes lie this fraction of the range inside each end, so both are
#: inside the table's range with blur to spare.
STEP_INSET = 0.15
#: Width (px) of the shadow edge's erf profile (a penumbra) and of the printed grey ramp.
SHADOW_WIDTH_PX = 6.0
RAMP_WIDTH_PX = 24.0


def slanted_plane_depth(shape, left_m: float = 0.95, right_m: float = 0.80) -> np.ndarray:
    """Depth of a plane receding linearly across the image (the paper's alphabet sheet,
    sec. III-A: 0.95 m at the left to 0.80 m at the right)."""
    h, w = shape
    return np.broadcast_to(np.linspace(left_m, right_m, w)[None, :], (h, w)).copy()


def text_texture(shape, seed: int = 0, letter_px: int = 40) -> np.ndarray:
    """Black letters on white paper, like the paper's alphabet sheet (Figs. 4-5)."""
    rng = np.random.default_rng(seed)
    h, w = shape
    img = np.full((h, w), 255, np.uint8)
    letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
    scale = letter_px / HERSHEY_PX_PER_SCALE
    step = int(letter_px * 0.9)
    for y in range(step, h + step, int(letter_px * 1.3)):
        for x in range(0, w, step):
            ch = letters[rng.integers(len(letters))]
            cv2.putText(img, ch, (x + int(rng.integers(-3, 4)), y), cv2.FONT_HERSHEY_SIMPLEX,
                        scale, 0, max(1, int(scale * 2)), cv2.LINE_AA)
    return TEXT_INK + TEXT_CONTRAST * img.astype(float) / 255.0


def step_scene(shape, near_m: float = 0.82, far_m: float = 0.93, seed: int = 0):
    """Two textured planes: the right half at ``near_m`` occludes the left at ``far_m``.

    Returns (far radiance, far depth map, occluders, true depth map).
    """
    h, w = shape
    far_tex = text_texture(shape, seed)
    near_tex = text_texture(shape, seed + 1, letter_px=30)
    alpha = np.zeros(shape)
    alpha[:, w // 2:] = 1.0
    truth = np.where(alpha > 0.5, near_m, far_m)
    return far_tex, np.full(shape, far_m), ((near_tex, alpha, near_m),), truth


def edges_scene(shape, near_m: float = 0.80, far_m: float = 0.95, seed: int = 0):
    """The paper's scene with various edges (sec. III-B, Figs. 9-11), one band each.

    - top: a soft shadow edge (penumbra, erf profile SHADOW_WIDTH_PX wide) on a white plane;
    - middle: an occlusion edge, a dark card in front of a white far plane;
    - bottom: a printed grey ramp edge (linear, RAMP_WIDTH_PX) on a plane.

    The edges are vertical, at the image centre. Each band is its own plane, composited
    as an occluder over the far plane, so band borders are physical occlusions rather
    than seams. Returns (far radiance, far depth map, occluders, true depth map, bands)
    where bands maps an edge name to (row slice, depth that blurs the edge: the shadowed
    plane, the occluding card, the printed plane). ``seed`` is unused (no texture).
    """
    h, w = shape
    span = far_m - near_m
    x = np.arange(w) - w / 2.0
    third = h // 3
    rows = {"shadow edge": slice(0, third), "occlusion edge": slice(third, 2 * third),
            "printed grey edge": slice(2 * third, h)}
    back_depth = far_m - 0.1 * span
    profile = {"shadow edge": 0.25 + 0.6 * 0.5 * (1 + erf(x / SHADOW_WIDTH_PX)),
               "printed grey edge": np.clip(0.5 + x / RAMP_WIDTH_PX * 0.6, 0.2, 0.8)}
    plane_depth = {"shadow edge": near_m + 0.6 * span, "printed grey edge": near_m + 0.3 * span,
                   "occlusion edge": near_m + 0.15 * span}
    occluders, truth = [], np.full(shape, back_depth)
    for name, r in rows.items():
        alpha = np.zeros(shape)
        if name == "occlusion edge":
            alpha[r, : w // 2] = 1.0  # the card covers the left half of the band
            rad = np.full(shape, 0.12)
        else:
            alpha[r] = 1.0
            rad = np.broadcast_to(profile[name][None, :], shape).copy()
        occluders.append((rad, alpha, plane_depth[name]))
        truth[alpha > 0.5] = plane_depth[name]
    bands = {k: (rows[k], plane_depth[k]) for k in rows}
    return np.full(shape, 0.85), np.full(shape, back_depth), tuple(occluders), truth, bands


def scene_truth(kind: str, shape, seed: int = 0, near_m: float = 0.80, far_m: float = 0.95):
    """(radiance, depth map to render, occluders, true depth map) of a named scene.

    'slanted' = the paper's alphabet sheet, far_m at the left to near_m at the right
    (sec. III-A); 'step' = a near plane occluding a far one, STEP_INSET inside the range
    (an occlusion edge, sec. III-B); 'edges' = shadow, occlusion and grey ramp edges
    (sec. III-B, see :func:`edges_scene`).
    """
    if kind == "slanted":
        depth = slanted_plane_depth(shape, far_m, near_m)
        return text_texture(shape, seed), depth, (), depth
    if kind == "step":
        inset = STEP_INSET * (far_m - near_m)
        return step_scene(shape, near_m + inset, far_m - inset, seed)
    if kind == "edges":
        return edges_scene(shape, near_m, far_m, seed)[:4]
    raise InputError(f"scene {kind!r} is not one of {', '.join(SCENES)}")
