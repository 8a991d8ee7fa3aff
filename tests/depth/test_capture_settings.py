"""`dfdcal depth` applies the calibration's capture settings stored in a 1.1 table (/capture):
the same linearization by default, a warning when told otherwise, and frames of another size
refused with one line unless --allow-size-mismatch."""

import dataclasses

import cv2
import numpy as np
import pytest

import _tables as T
import dfdcal.io.table as tableio
from dfdcal.depth.run import run_depth
from dfdcal.errors import InputError
from dfdcal.io.response import encode
from dfdcal.io.settings import CaptureSettings

SHAPE = (80, 200)
# A 12-bit camera with a gamma response and a black level: none of the old defaults.
SETTINGS = CaptureSettings("gamma:2.2", 256.0, 4095.0, "luma", (SHAPE[1], SHAPE[0]))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("settings")
    table = dataclasses.replace(T.table_object(), capture=SETTINGS)
    tableio.write_table(d / "t.h5", table)
    i1, i2, _ = T.slanted_pair(SHAPE)
    scale = 0.9 / max(i1.max(), i2.max())        # linear exposure in [0, 0.9] of white
    out = {"table": d / "t.h5"}
    for name, img in (("i1", i1), ("i2", i2), ("i1_crop", i1[:, :-6]), ("i2_crop", i2[:, :-6])):
        dn = SETTINGS.black_level + (SETTINGS.white_level - SETTINGS.black_level) * encode(
            img * scale, SETTINGS.response)
        out[name] = d / f"{name}.png"
        cv2.imwrite(str(out[name]), np.rint(dn).astype(np.uint16))
    return out


def test_the_table_settings_are_the_default_linearization(files):
    default = run_depth(files["table"], files["i1"], files["i2"], window=T.WINDOW)
    told = run_depth(files["table"], files["i1"], files["i2"], window=T.WINDOW,
                     response="gamma:2.2", black_level=256.0, white=4095.0)
    assert default.warnings == () and told.warnings == ()
    assert np.array_equal(default.result.depth, told.result.depth, equal_nan=True)
    assert default.table.capture["white_level"] == 4095.0


def test_a_contradicting_option_is_used_with_a_warning(files):
    run = run_depth(files["table"], files["i1"], files["i2"], window=T.WINDOW,
                    response="linear")
    assert any("--response linear differs from gamma:2.2" in w for w in run.warnings)
    default = run_depth(files["table"], files["i1"], files["i2"], window=T.WINDOW)
    # a different linearization changes the depth map (it is not ignored)
    assert not np.array_equal(run.result.depth, default.result.depth, equal_nan=True)


def test_frames_of_another_size_are_refused_in_one_line(files):
    with pytest.raises(InputError) as e:
        run_depth(files["table"], files["i1_crop"], files["i2_crop"], window=T.WINDOW)
    msg = str(e.value)
    assert "\n" not in msg and "194x80" in msg and "200x80" in msg
    assert "--allow-size-mismatch" in msg
    run = run_depth(files["table"], files["i1_crop"], files["i2_crop"], window=T.WINDOW,
                    allow_size_mismatch=True)
    assert any("calibrated at 200x80" in w for w in run.warnings)


def test_cli_size_mismatch_exits_2_and_the_option_overrides(files, tmp_path, capsys):
    from dfdcal.cli import main

    out = tmp_path / "d.npy"
    args = ["depth", str(files["table"]), str(files["i1_crop"]), str(files["i2_crop"]),
            "-o", str(out), "--window", str(T.WINDOW)]
    with pytest.raises(SystemExit) as e:
        main(args)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert e.value.code == 2 and len(err) == 1 and "--allow-size-mismatch" in err[0]
    assert not out.exists()
    main(args + ["--allow-size-mismatch"])
    assert "warning" in capsys.readouterr().err and out.exists()


def test_a_table_without_settings_keeps_the_old_defaults(tmp_path):
    """1.0 tables (and tables from a built-in model) have no /capture: linear, black 0,
    white level from the data, any size."""
    path = T.write(tmp_path / "plain.h5")
    i1, i2, _ = T.slanted_pair(SHAPE)
    for name, img in (("a", i1), ("b", i2)):
        cv2.imwrite(str(tmp_path / f"{name}.png"), np.rint(img).astype(np.uint16))
    run = run_depth(path, tmp_path / "a.png", tmp_path / "b.png", window=T.WINDOW)
    assert run.table.capture is None and run.warnings == ()
