"""The simulator: what a thin-lens camera records of a chart or a textured 3-D scene.

Image formation, in order:

1. geometry (:mod:`~dfdcal.simulate.chart`): a plane at D_o is imaged with magnification
   D_i / D_o, so a chart of known size lands on a known pixel footprint;
2. defocus (:mod:`~dfdcal.simulate.render`): the scatter model, every scene point with its
   own PSF, depth maps rendered in layers uniform in 1/D (eq. 7), occluders composited
   with their blurred coverage; scenes in :mod:`~dfdcal.simulate.scenes`;
3. radiometry (:mod:`~dfdcal.simulate.sensor`): vignetting, exposure proportional to
   1/f^2, shot and read noise, camera response, quantization, clipping;
4. campaigns (:mod:`~dfdcal.simulate.campaign`): the frames, manifest and ground truth of
   a calibration session or a scene.
"""

from dfdcal.simulate.campaign import (read_chart_spec, simulate_calibration, simulate_pair,
                                      simulate_scene)
from dfdcal.simulate.chart import chart_pose, render_chart
from dfdcal.simulate.render import render_depth, render_scene
from dfdcal.simulate.scenes import (SCENES, edges_scene, scene_truth, slanted_plane_depth,
                                    step_scene, text_texture)
from dfdcal.simulate.sensor import Sensor, expose, vignetting_gain

__all__ = ["SCENES", "Sensor", "chart_pose", "edges_scene", "expose", "read_chart_spec",
           "render_chart", "render_depth", "render_scene", "scene_truth", "simulate_calibration",
           "simulate_pair", "simulate_scene", "slanted_plane_depth", "step_scene", "text_texture",
           "vignetting_gain"]
