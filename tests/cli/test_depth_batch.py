"""`dfdcal depth` over many pairs: list files, globs, videos; one table load, one estimator
per image shape, per-pair lines, bad pairs reported and skipped, exit code 2."""

import _tables as T
import cv2
import numpy as np
import pytest
from _cli import run_cli as _cli

import dfdcal.depth.batch as batch
import dfdcal.depth.runtime as runtime
from dfdcal.io.depthmaps import read_map
from dfdcal.io.format import seal

SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def table_path(tmp_path_factory):
    return T.write(tmp_path_factory.mktemp("t") / "table.h5")


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    """Three simulated pairs named like a capture folder (*_f2.0.png / *_f1.3.png), the
    third smaller (another image shape); and one image 2 of the wrong size."""
    d = tmp_path_factory.mktemp("captures")
    shapes = {0: (80, 200), 1: (80, 200), 2: (72, 150)}
    truth = {}
    for seed in SEEDS:
        i1, i2, depth = T.slanted_pair(shape=shapes[seed], seed=seed)
        truth[f"s{seed}_f2.0"] = depth
        cv2.imwrite(str(d / f"s{seed}_f2.0.png"), np.rint(i1).astype(np.uint16))
        cv2.imwrite(str(d / f"s{seed}_f1.3.png"), np.rint(i2).astype(np.uint16))
    cv2.imwrite(str(d / "bad_f1.3.png"), np.zeros((50, 60), np.uint16))
    return d, truth


@pytest.fixture
def builds(monkeypatch):
    """Count estimator builds (the estimator itself is today's)."""
    made = []
    real = batch.make_estimator

    def counting(table, shape, **options):
        made.append(tuple(shape))
        return real(table, shape, **options)

    monkeypatch.setattr(batch, "make_estimator", counting)
    return made


def test_pair_list_one_estimator_per_shape_and_a_bad_pair(table_path, captures, tmp_path,
                                                          capsys, builds, monkeypatch):
    d, truth = captures
    loads = []
    real_load = runtime.load_table
    monkeypatch.setattr(runtime, "load_table", lambda p: loads.append(p) or real_load(p))
    lst = d / "pairs.csv"
    lst.write_text("# image1, image2[, output]\n"
                   "s0_f2.0.png,s0_f1.3.png\n\n"
                   "s2_f2.0.png, s2_f1.3.png\n"
                   "s0_f2.0.png,bad_f1.3.png,odd.tiff\n"
                   "s1_f2.0.png,s1_f1.3.png\n")
    code, out, err = _cli(["depth", table_path, "--pairs", lst, "-o", tmp_path, "--jobs", 2,
                           "--window", T.WINDOW, "--method", "ratio", "--depth-mm", tmp_path], capsys)
    assert code == 2
    # one table load; an estimator per shape and per pair thread (2 jobs), lines in order
    assert len(loads) == 1 and set(builds) == {(72, 150), (80, 200)}
    assert all(builds.count(shape) <= 2 for shape in builds)
    errors = [ln for ln in err.splitlines() if "error" in ln]
    assert len(errors) == 2 and "bad_f1.3.png" in errors[0] and "same size" in errors[0]
    assert "1 of 4 pairs failed" in errors[1]
    lines = [ln for ln in out.splitlines() if "% with depth" in ln]
    assert [ln.split(":")[0] for ln in lines] == ["s0_f2.0", "s2_f2.0", "s1_f2.0"]
    assert all(" m, " in ln and ln.split(" -> ")[0].endswith(" s") for ln in lines)
    assert "3 of 4 pairs" in out
    assert not (tmp_path / "odd.tiff").exists()
    for name in ("s0_f2.0", "s1_f2.0", "s2_f2.0"):
        depth, meta = read_map(tmp_path / f"{name}.tiff")
        ok = np.isfinite(depth)
        assert ok.mean() > 0.2 and meta["units"] == "m"
        rel = np.sqrt(np.mean(((depth[ok] - truth[name][ok]) / truth[name][ok]) ** 2))
        assert rel < 0.01                  # the runtime's own accuracy, not this code's
        assert (tmp_path / f"{name}_mm.png").exists()


def test_fail_fast_stops_at_the_first_bad_pair(table_path, captures, tmp_path, capsys):
    d, _ = captures
    lst = d / "bad-first.txt"
    lst.write_text("s0_f2.0.png,missing.png\ns1_f2.0.png,s1_f1.3.png\n")
    code, out, err = _cli(["depth", table_path, "--pairs", lst, "-o", tmp_path / "o",
                           "--fail-fast", "--jobs", 1, "--window", T.WINDOW], capsys)
    assert code == 2 and "missing.png" in err and "--fail-fast" in err
    assert not (tmp_path / "o").exists()


def test_glob_with_partner_and_templates(table_path, captures, tmp_path, capsys):
    d, _ = captures
    code, out, err = _cli(["depth", table_path, "--glob", d / "s*_f2.0.png",
                           "--partner", "_f2.0=_f1.3", "-o", tmp_path / "{name}_depth.tiff",
                           "--confidence", tmp_path / "{name}_c.npy", "--colour", tmp_path,
                           "--window", T.WINDOW, "--method", "ratio"], capsys)
    assert code == 0, err
    for seed in SEEDS:
        depth, _ = read_map(tmp_path / f"s{seed}_f2.0_depth.tiff")
        assert np.load(tmp_path / f"s{seed}_f2.0_c.npy").shape == depth.shape
        colour = cv2.imread(str(tmp_path / f"s{seed}_f2.0_colour.png"))
        assert colour.shape == (*depth.shape, 3)


@pytest.mark.parametrize("args,word", [
    (["--glob2", "{d}/s*_f1.3.png", "--glob", "{d}/*.png"], "counts must be equal"),
    (["--glob", "{d}/none*.png", "--partner", "a=b"], "matches no file"),
    (["--glob", "{d}/s*_f2.0.png", "--partner", "f2.0"], "OLD=NEW"),
    (["{d}/s0_f2.0.png", "--pairs", "{d}/pairs.csv"], "exactly one source"),
    (["{d}/s0_f2.0.png", "{d}/s0_f1.3.png", "--confidence", "{d}/c.jpg"], ".npy"),
    (["--glob", "{d}/s*_f2.0.png", "--partner", "_f2.0=_f1.3", "--window", "9"], "larger than"),
])
def test_bad_sources_exit_2_with_one_line(table_path, captures, tmp_path, capsys, args, word):
    d, _ = captures
    code, _, err = _cli(["depth", table_path, *[a.format(d=d) for a in args],
                         "-o", tmp_path / "x"], capsys)
    assert code == 2 and err.count("\n") == 1 and word in err, err
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """Two lossless (FFV1) 8-bit grey videos of 3 frames, a sheet moving across frames."""
    d = tmp_path_factory.mktemp("video")
    paths = [d / "f2.avi", d / "f1p3.avi"]
    frames = []
    for seed in range(3):
        i1, i2, _ = T.slanted_pair(seed=seed)
        scale = 200.0 / max(i1.max(), i2.max())        # 8-bit video: fill the range
        frames.append([np.clip(np.rint(i * scale), 0, 255).astype(np.uint8) for i in (i1, i2)])
    for k, path in enumerate(paths):
        w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10, (200, 80), isColor=False)
        for f in frames:
            w.write(f[k])
        w.release()
    return paths, frames


@pytest.mark.parametrize("stack", ["depth.tif", "depth.npz"])
def test_videos_give_a_stack_equal_to_frame_by_frame_estimates(table_path, videos, tmp_path,
                                                                capsys, stack):
    (v1, v2), frames = videos
    code, out, err = _cli(["depth", table_path, "--video", v1, v2, "-o", tmp_path / stack,
                           "--window", T.WINDOW, "--method", "ratio"], capsys)
    assert code == 0, err
    data, meta = read_map(tmp_path / stack)
    table = runtime.load_table(table_path)
    assert data.shape == (3, 80, 200) and meta["units"] == "m"
    assert meta["table_id"] == table.table_id
    for n, (f1, f2) in enumerate(frames):     # the decoded frames are the written ones (lossless)
        ref = runtime.estimate_depth(table, f1, f2, window=T.WINDOW, method="ratio")
        np.testing.assert_allclose(data[n], ref.depth.astype(np.float32), rtol=1e-6, equal_nan=True)
    assert out.count("frame_00000") == 3


def test_videos_per_frame_and_a_mismatched_length(table_path, videos, tmp_path, capsys):
    (v1, v2), frames = videos
    code, _, err = _cli(["depth", table_path, "--video", v1, v2, "-o", tmp_path,
                         "--window", T.WINDOW, "--method", "ratio"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.glob("frame_*.tiff")) == [
        "frame_000000.tiff", "frame_000001.tiff", "frame_000002.tiff"]
    short = tmp_path / "short.avi"
    w = cv2.VideoWriter(str(short), cv2.VideoWriter_fourcc(*"FFV1"), 10, (200, 80), isColor=False)
    w.write(frames[0][1])
    w.release()
    code, _, err = _cli(["depth", table_path, "--video", v1, short, "-o", tmp_path / "s.tif"],
                        capsys)
    assert code == 2 and "3 frames" in err and "1" in err and not (tmp_path / "s.tif").exists()


def test_sigma_map_from_the_tables_depth_sigma(table_path, captures, tmp_path, capsys):
    import shutil

    import h5py

    d, _ = captures
    args = [d / "s0_f2.0.png", d / "s0_f1.3.png", "-o", tmp_path / "d.tiff", "--sigma",
            tmp_path / "s.tiff", "--window", T.WINDOW]
    code, _, err = _cli(["depth", table_path, *args], capsys)
    assert code == 0, err                   # without /depth_sigma_m: the runtime's own sigma
    depth, _ = read_map(tmp_path / "d.tiff")
    own, _ = read_map(tmp_path / "s.tiff")
    np.testing.assert_array_equal(np.isnan(own), np.isnan(depth))
    (tmp_path / "d.tiff").unlink()
    code, _, err = _cli(["depth", table_path, *args, "--method", "inverse-filter"], capsys)
    assert code == 2 and "depth_sigma_m" in err and err.count("\n") == 1   # the baseline has none
    assert not (tmp_path / "d.tiff").exists()                  # refused before any output
    with_sigma = shutil.copy(table_path, tmp_path / "sigma.h5")
    with h5py.File(with_sigma, "a") as f:
        f.create_dataset("depth_sigma_m", data=np.linspace(1e-3, 2e-3, T.ENTRIES),
                         compression="gzip", shuffle=True, fletcher32=True)
        seal(f)                  # as the writer would: the new dataset is part of the hash
    code, _, err = _cli(["depth", with_sigma, *args], capsys)
    assert code == 0, err
    depth, _ = read_map(tmp_path / "d.tiff")
    sigma, meta = read_map(tmp_path / "s.tiff")
    assert meta["units"] == "m" and meta["quantity"] == "depth_sigma"
    np.testing.assert_array_equal(np.isnan(sigma), np.isnan(depth))
    # the table's 1-2 mm combined in quadrature with the runtime's own
    assert np.nanmin(sigma) >= 1e-3 - 1e-9
    ok = np.isfinite(depth)
    assert np.all(sigma[ok] ** 2 - own[ok] ** 2 <= (2e-3) ** 2 * (1 + 1e-4))
    assert np.all(sigma[ok] ** 2 - own[ok] ** 2 >= (1e-3) ** 2 * (1 - 1e-4))


def test_estimator_options_reach_the_runtime(table_path, captures, tmp_path, capsys):
    """--threshold, --gain-degree, --no-recentre and --no-place give the library's map with
    those keywords; the inverse-filter baseline, which has none of them, refuses them."""
    from dfdcal.depth.run import frame_reader

    d, _ = captures
    table = runtime.load_table(table_path)
    reader, _ = frame_reader(table, None, None, None, False)
    i1, i2 = reader(batch.Pair("s0", str(d / "s0_f2.0.png"), str(d / "s0_f1.3.png")))
    pair = [d / "s0_f2.0.png", d / "s0_f1.3.png", "-o", tmp_path / "d.tiff", "--window", T.WINDOW]
    options = {"threshold": 0.35, "gain_degree": 0, "recentre": False, "place": False}
    code, _, err = _cli(["depth", table_path, *pair, "--threshold", "0.35", "--gain-degree",
                         "0", "--no-recentre", "--no-place"], capsys)
    assert code == 0, err
    depth, _ = read_map(tmp_path / "d.tiff")
    want = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, **options).depth
    np.testing.assert_allclose(depth, want, rtol=1e-6, equal_nan=True)   # float32 TIFF
    default = runtime.estimate_depth(table, i1, i2, window=T.WINDOW)
    assert np.isnan(depth).sum() > np.isnan(default.depth).sum()   # the higher threshold
    (tmp_path / "d.tiff").unlink()
    code, _, err = _cli(["depth", table_path, *pair, "--method", "inverse-filter",
                         "--no-place"], capsys)
    assert code == 2 and "--place" in err and err.count("\n") == 1
    assert not (tmp_path / "d.tiff").exists()
