"""The one camera codec (dfdcal.io.camera): the same key names in every file."""

import json

import h5py
import pytest
import yaml

from dfdcal.io import camera as codec
from dfdcal.io.manifest import dump_manifest, load_manifest
from dfdcal.optics.camera import REFERENCE_CAMERA as CAM, Camera


def _psf_record():
    from dfdcal.io.psffile import PSFRecord
    from dfdcal.optics.families import get_family, param_names

    return PSFRecord("pillbox-gauss", param_names(get_family("pillbox-gauss")),
                     [0.05, 1.0, 2.0, 1.3, 0.5, 0.0], 1.0, CAM)


def test_both_f_number_spellings_round_trip():
    pair = codec.to_dict(CAM)
    assert list(pair) == ["focal_length_m", "focus_distance_m", "pixel_pitch_m", "f_number_1",
                          "f_number_2"]
    listed = codec.to_dict(CAM, f_numbers="list")
    assert list(listed) == ["focal_length_m", "focus_distance_m", "pixel_pitch_m", "f_numbers"]
    assert listed["f_numbers"] == [2.0, 1.3]
    assert codec.from_dict(pair) == codec.from_dict(json.loads(json.dumps(listed))) == CAM
    with pytest.raises(ValueError):
        codec.to_dict(CAM, f_numbers="tuple")


def test_manifest_lengths_round_trip_exactly(tmp_path):
    cam = Camera(0.0351, 1.25, 4.3e-6, (2.8, 1.8))
    lengths = codec.to_manifest(cam)
    assert lengths == {"focal_length_mm": 35.1, "focus_distance_m": 1.25, "pixel_pitch_um": 4.3}
    assert codec.from_manifest(lengths, cam.f_numbers) == Camera(35.1 * 1e-3, 1.25, 4.3 * 1e-6,
                                                                 (2.8, 1.8))
    (tmp_path / "a.png").write_bytes(b"")
    (tmp_path / "b.png").write_bytes(b"")
    from dfdcal.io.manifest import CaptureSpec
    caps = [CaptureSpec("a", (tmp_path / "a.png",), 0.9, 2.8, (0, 0, 4, 4)),
            CaptureSpec("b", (tmp_path / "b.png",), 0.9, 1.8, (0, 0, 4, 4))]
    dump_manifest(tmp_path / "m.yaml", cam, caps)
    doc = yaml.safe_load((tmp_path / "m.yaml").read_text())
    assert {k: doc["camera"][k] for k in lengths} == lengths
    assert load_manifest(tmp_path / "m.yaml").camera == codec.from_manifest(lengths, (2.8, 1.8))


def test_table_measurements_and_psf_files_store_the_camera_with_the_codec(tmp_path):
    import _tables as T
    from dfdcal.io.measurements import MeasurementSet, read_measurements, write_measurements
    from dfdcal.io.psffile import read_psf_file, write_psf_file
    from dfdcal.io.table import write_table

    with h5py.File(write_table(tmp_path / "t.h5", T.table_object()), "r") as f:
        assert dict(f["camera"].attrs) == codec.to_dict(CAM)
    write_measurements(tmp_path / "m.h5", MeasurementSet(CAM))
    with h5py.File(tmp_path / "m.h5", "r") as f:
        stored = json.loads(f.attrs["camera"])
    assert {k: stored[k] for k in codec.to_dict(CAM, "list")} == codec.to_dict(CAM, "list")
    assert read_measurements(tmp_path / "m.h5").camera == CAM
    write_psf_file(tmp_path / "p.h5", _psf_record())
    with h5py.File(tmp_path / "p.h5", "r") as f:
        assert json.loads(f.attrs["nominal_camera"]) == codec.to_dict(CAM, "list")
    assert read_psf_file(tmp_path / "p.h5").nominal_camera == CAM
