"""Sensor model: exposure ratio, shot + read noise, clipping."""

import numpy as np
import pytest

from dfdcal.simulate.sensor import Sensor, expose


def test_exposure_ratio_is_f_number_ratio_squared():
    sensor = Sensor(read_noise_e=0.0)
    rng = np.random.default_rng(2)
    irr = np.full((200, 200), 0.5)
    i1 = expose(irr, 2.0, sensor, rng)[0].astype(float)
    i2 = expose(irr, 1.3, sensor, rng)[0].astype(float)
    assert i2.mean() / i1.mean() == pytest.approx((2.0 / 1.3) ** 2, rel=2e-3)


def test_noise_matches_shot_plus_read_noise():
    sensor = Sensor(full_well_e=20000, read_noise_e=12.0, bit_depth=16)
    rng = np.random.default_rng(3)
    irr = np.full((300, 300), 0.3)
    frame = expose(irr, 1.3, sensor, rng)[0].astype(float)
    gain = sensor.white_level_dn / sensor.full_well_e  # DN per electron
    mean_e = 0.3 * sensor.white_fraction * sensor.full_well_e
    expected_var = (mean_e + 12.0**2) * gain**2 + 1 / 12  # + quantization
    assert frame.mean() == pytest.approx(mean_e * gain, rel=1e-3)
    assert frame.var() == pytest.approx(expected_var, rel=0.03)  # 90k samples: ~0.5 % sd


def test_8bit_clips_at_white_level():
    frame = expose(np.full((10, 10), 3.0), 1.3, Sensor(bit_depth=8), np.random.default_rng(0))[0]
    assert frame.dtype == np.uint8 and frame.max() == 255
