"""chart.yaml: the one reader checks what measurement needs; the writer round-trips it."""

import pytest
import yaml
from _paths import CHART_YAML

from dfdcal.errors import InputError
from dfdcal.io.chartspec import REQUIRED_KEYS, load_spec, write_spec


def test_shipped_spec_loads_with_its_folder_and_rewrites_to_the_same_bytes(tmp_path):
    spec = load_spec(CHART_YAML)
    assert spec["_dir"] == str(CHART_YAML.parent)
    assert all(k in spec for k in REQUIRED_KEYS)
    write_spec(tmp_path / "chart.yaml", spec)
    assert (tmp_path / "chart.yaml").read_text() == CHART_YAML.read_text()   # no _dir written
    assert load_spec(tmp_path / "chart.yaml")["_dir"] == str(tmp_path)


def test_missing_file_bad_yaml_and_missing_keys_are_input_errors_naming_the_file(tmp_path):
    with pytest.raises(InputError, match="chart spec not found"):
        load_spec(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(InputError, match=r"bad\.yaml: not valid YAML"):
        load_spec(bad)
    spec = yaml.safe_load(CHART_YAML.read_text())
    del spec["edges"], spec["roi_half_width_mm"]
    part = tmp_path / "part.yaml"
    part.write_text(yaml.safe_dump(spec))
    with pytest.raises(InputError, match=r"part\.yaml: not a dfdcal chart spec "
                                         r"\(missing edges, roi_half_width_mm\)"):
        load_spec(part)
    part.write_text("- just a list\n")
    with pytest.raises(InputError, match="missing chart_id"):
        load_spec(part)
