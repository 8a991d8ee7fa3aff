"""CLI: help lists every command, plan output, one-line errors with exit code 2."""

import json
import subprocess
import sys

import pytest

from dfdcal import __version__
from dfdcal.optics.camera import REFERENCE_CAMERA


def run(*args, input=None):
    return subprocess.run([sys.executable, "-m", "dfdcal", *args], capture_output=True, text=True,
                          input=input, timeout=120)


def test_help_lists_every_command_with_a_description():
    from dfdcal.cli import cli

    r = run("--help")
    assert r.returncode == 0
    for name, cmd in cli.commands.items():
        assert name in r.stdout
        assert cmd.get_short_help_str().strip(), f"{name} has no one-line description"
    assert "plan" in cli.commands and "simulate" in cli.commands


def test_version():
    r = run("--version")
    assert r.returncode == 0 and __version__ in r.stdout


def test_plan_text_and_json_agree():
    text = run("plan")
    assert text.returncode == 0 and "recommended h3 kernel size" in text.stdout
    r = run("plan", "--json")
    data = json.loads(r.stdout)
    row = data["rows"][0]
    assert row["distance_m"] == pytest.approx(0.80)
    assert row["radius2_px"] == pytest.approx(abs(REFERENCE_CAMERA.blur_radius_px(0.8, 1.3)))
    assert data["side"] == "near" and len(data["recommended"]["calibration_distances_m"]) == 11


def test_straddling_range_exits_2_with_one_line():
    r = run("plan", "--near", "0.9", "--far", "1.2")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "ambiguous" in r.stderr and "Traceback" not in r.stderr


def test_bad_manifest_exits_2_with_one_line(tmp_path):
    from dfdcal.cli import cli

    bad = tmp_path / "manifest.yaml"
    bad.write_text("camera: {focal_length_mm: 50}\ncaptures: []\n")
    if "measure" not in cli.commands:
        pytest.skip("measure command not present")
    r = run("measure", str(bad), "-o", str(tmp_path / "m.h5"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "manifest.yaml" in r.stderr
    assert not (tmp_path / "m.h5").exists()


def test_simulate_scene_with_a_pupil_lens(tmp_path):
    """`--psf` takes the 2-D pupil lens variants (dfdcal.simulate.lenses), here on a 35 mm
    f/4-f/2.8 camera with 6 um pixels."""
    r = run("simulate", "scene", str(tmp_path), "--scene", "step", "--psf", "sa-0.5",
            "--size", "96", "64", "--focal-length-mm", "35", "--f1", "4", "--f2", "2.8",
            "--pixel-um", "6", "--frames", "1")
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "scene.yaml").read_text()
    assert "PupilLens" in text and "w040_waves=-0.5" in text
    assert (tmp_path / "image1.png").exists() and (tmp_path / "image2.png").exists()
