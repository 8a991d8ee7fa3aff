"""Captures manifest: typed parsing and one-line errors naming the entry."""

import numpy as np
import pytest
import yaml

from dfdcal.errors import InputError
from dfdcal.io.images import write_image
from dfdcal.io.manifest import load_manifest


def _write(tmp_path, doc, frames=("a_0.png", "a_1.png", "b_0.png")):
    for name in frames:
        write_image(tmp_path / name, np.zeros((8, 8), np.uint8))
    (tmp_path / "chart.yaml").write_text("width_mm: 10\n")
    p = tmp_path / "manifest.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def _doc(**over):
    doc = {"camera": {"focal_length_mm": 50.0, "focus_distance_m": 1.0, "pixel_pitch_um": 12.0,
                      "response": "gamma:2.2", "black_level": 64, "white_level": 4095},
           "target": "chart.yaml",
           "captures": [{"images": ["a_*.png"], "distance_m": 0.8, "f_number": 2.0},
                        {"images": ["b_*.png"], "distance_m": 0.8, "f_number": 1.3}]}
    doc.update(over)
    return doc


def test_valid_manifest_parses_to_typed_objects(tmp_path):
    m = load_manifest(_write(tmp_path, _doc()))
    assert m.camera.focal_length_m == pytest.approx(0.05) and m.camera.f_numbers == (2.0, 1.3)
    assert m.response == "gamma:2.2" and m.black_level == 64 and m.white_level == 4095
    assert [len(c.images) for c in m.captures] == [2, 1]
    assert m.captures[0].images[0].name == "a_0.png"


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(extra=1), "unknown key"),
    (lambda d: d["camera"].pop("pixel_pitch_um"), "missing pixel_pitch_um"),
    (lambda d: d["captures"][0].update(distance_m=-0.8), r"captures\[0\].distance_m: must be positive"),
    (lambda d: d["captures"][1].update(images=["nothing_*.png"]), r"captures\[1\].images: pattern"),
    (lambda d: d["captures"][0].update(colour="red"), r"captures\[0\]: unknown key"),
    (lambda d: d["camera"].update(response="log"), "response"),
    (lambda d: d["captures"].append(dict(d["captures"][1], f_number=1.4)), "3 f-numbers"),
    (lambda d: d["captures"][0].update(roi=[1, 2, 3]), r"roi: expected \[x, y, w, h\]"),
    (lambda d: d.update(target="missing.yaml"), "does not exist"),
    (lambda d: d["captures"][0].update(page=-1), r"captures\[0\].page: expected a page number"),
    (lambda d: d["camera"].update(page="first"), r"camera.page: expected a page number"),
    (lambda d: d["camera"].update(black_level=5000), "must exceed black_level"),
])
def test_bad_manifest_is_one_clear_line(tmp_path, mutate, message):
    doc = _doc()
    mutate(doc)
    with pytest.raises(InputError, match=message) as e:
        load_manifest(_write(tmp_path, doc))
    assert "manifest.yaml" in str(e.value) and "\n" not in str(e.value)


def test_roi_captures_need_no_target(tmp_path):
    doc = _doc()
    del doc["target"]
    for c in doc["captures"]:
        c["roi"] = [0, 0, 8, 8]
    assert load_manifest(_write(tmp_path, doc)).target is None


def test_levels_default_to_the_files_and_pages_are_per_capture_or_camera_wide(tmp_path):
    """No black/white level: None (read from each file: 0 and the bit depth's max code, or a
    RAW file's levels); camera.page applies to every capture that names none."""
    doc = _doc()
    for key in ("black_level", "white_level"):
        del doc["camera"][key]
    doc["camera"]["page"] = 1
    doc["captures"][0]["page"] = 0
    m = load_manifest(_write(tmp_path, doc))
    assert m.black_level is None and m.white_level is None
    assert [c.page for c in m.captures] == [0, 1]


def test_one_f_number_is_a_camera_of_one_aperture(tmp_path):
    """An MTF-only calibration: both captures at f/2 give a camera with f_numbers (2.0,)."""
    doc = _doc()
    doc["captures"][1]["f_number"] = 2.0
    m = load_manifest(_write(tmp_path, doc))
    assert m.camera.f_numbers == (2.0,) and m.f_numbers == (2.0,)
