"""Calibration campaigns: the manifest parses back, progress is reported per capture."""

import cv2
import numpy as np
import pytest

from _paths import CHART_YAML as SHIPPED_CHART
from dfdcal.io.manifest import load_manifest
from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.lens import ThinLens
from dfdcal.simulate.campaign import simulate_calibration

LENS = ThinLens(CAM, sigma_px=0.6)


def test_calibration_manifest_parses_back(tmp_path):
    m = simulate_calibration(tmp_path / "cal", SHIPPED_CHART, LENS, [0.82, 0.9], n_frames=2,
                             image_shape=(96, 128), supersample=2)
    man = load_manifest(m)
    assert len(man.captures) == 4
    assert sorted({c.distance_m for c in man.captures}) == [0.82, 0.9]
    assert man.f_numbers == (2.0, 1.3)
    assert all(len(c.images) == 2 for c in man.captures)
    assert man.camera.focal_length_m == pytest.approx(CAM.focal_length_m)
    assert man.camera.pixel_pitch_m == pytest.approx(CAM.pixel_pitch_m)
    assert man.white_level == 65535 and man.target.name == "chart.yaml"
    frame = cv2.imread(str(man.captures[0].images[0]), cv2.IMREAD_UNCHANGED)
    assert frame.shape == (96, 128) and frame.dtype == np.uint16


def test_calibration_reports_progress_per_capture(tmp_path):
    calls = []
    simulate_calibration(tmp_path / "cal", SHIPPED_CHART, LENS, [0.85], n_frames=1,
                         image_shape=(48, 64), supersample=1,
                         progress=lambda d, t, w: calls.append((d, t, w)))
    assert calls == [(1, 2, "d0.8500_f2"), (2, 2, "d0.8500_f1.3")]
