"""dfdcal.depth.batch: the estimator seam, pair lists, the estimator cache."""

import threading

import cv2
import numpy as np
import pytest

import dfdcal.depth.batch as batch
import dfdcal.depth.runtime as runtime
from dfdcal.errors import InputError

import _tables as T


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    return runtime.load_table(T.write(tmp_path_factory.mktemp("t") / "table.h5"))


def test_make_estimator_is_the_runtimes_estimator_exact_by_default(table):
    i1, i2, _ = T.slanted_pair(shape=(60, 90))
    est = batch.make_estimator(table, i1.shape, method="ratio", window=T.WINDOW, threads=1)
    assert isinstance(est, runtime.DepthEstimator)
    ref = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method="ratio")
    np.testing.assert_array_equal(est.estimate(i1, i2).depth, ref.depth)
    with pytest.raises(TypeError):       # real options are never dropped silently
        batch.make_estimator(table, (60, 90), no_such_option=64)


def test_cache_builds_once_per_shape_and_thread(monkeypatch, table):
    made = []
    monkeypatch.setattr(batch, "make_estimator", lambda t, shape, **o: made.append(shape) or object())
    cache = batch.EstimatorCache(table, method="ratio")
    a, b = cache.get((10, 20)), cache.get([10, 20])
    assert a is b and cache.get((20, 10)) is not a
    other = []
    th = threading.Thread(target=lambda: other.append(cache.get((10, 20))))
    th.start()
    th.join()
    assert other[0] is not a and made == [(10, 20), (20, 10), (10, 20)]


def test_pair_list_comments_relative_paths_and_output_column(tmp_path):
    lst = tmp_path / "sub" / "pairs.txt"
    lst.parent.mkdir()
    lst.write_text("# a comment\n\n a.png , b.png\nx/c.png,x/d.png,maps/c_depth.tiff\n")
    p1, p2 = batch.pairs_from_list(lst)
    assert (p1.name, p1.image1, p1.image2, p1.output) == (
        "a", str(lst.parent / "a.png"), str(lst.parent / "b.png"), None)
    assert p2.name == "c_depth" and p2.output == str(lst.parent / "maps/c_depth.tiff")


@pytest.mark.parametrize("text,word", [("a.png\n", "line 1"), ("a.png,b.png,c,d\n", "line 1"),
                                       ("# only\n", "no pairs"), ("a.png,b\nq/a.png,c\n", "twice")])
def test_bad_pair_lists_name_the_line(tmp_path, text, word):
    lst = tmp_path / "pairs.csv"
    lst.write_text(text)
    with pytest.raises(InputError, match=word) as e:
        batch.pairs_from_list(lst)
    assert "pairs.csv" in str(e.value)


def test_outputs_folder_or_template(tmp_path):
    pair = batch.Pair("p", "a.png", "b.png")
    out = batch.Outputs(depth=str(tmp_path), confidence=str(tmp_path / "{name}-c.npy"))
    assert out.paths(pair) == {"depth": tmp_path / "p.tiff", "confidence": tmp_path / "p-c.npy"}


def test_frame_reader_undoes_the_response_per_channel_before_luminance(tmp_path):
    """sRGB pure red (255, 0, 0) is linear red 1.0, so its luminance is the Rec. 709 red
    weight 0.2126 (luma of the encoded values, then linearized, gives 0.2126^2.4-ish)."""
    from dfdcal.depth.run import FrameReader

    red = np.zeros((8, 8, 3), np.uint8)
    red[..., 2] = 255                          # OpenCV stores BGR
    path = str(tmp_path / "red.png")
    cv2.imwrite(path, red)
    i1, i2 = FrameReader(response="srgb")(batch.Pair("red", path, path))
    np.testing.assert_allclose(i1, 0.2126, rtol=1e-9)
    np.testing.assert_array_equal(i1, i2)


def test_video_frames_are_linearized_like_files(tmp_path):
    """A decoded video frame (BGR DN, as dfdcal.io.video yields it) goes through the file
    path's linearization: per channel, then luminance -- the same values as the frame
    written to a PNG and read back, for every response and channel."""
    from dfdcal.depth.run import FrameReader

    rng = np.random.default_rng(3)
    frame = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    path = str(tmp_path / "f.png")
    cv2.imwrite(path, frame)
    for response in ("srgb", "gamma:2.2", "linear"):
        for channel in ("luma", "r", "g", "b"):
            reader = FrameReader(response=response, black_level=4.0, channel=channel)
            from_file = reader(batch.Pair("file", path, path))
            from_video = reader(batch.Pair("frame_000000", frame, frame))
            np.testing.assert_array_equal(from_video[0], from_file[0])
    red = np.zeros((2, 2, 3), np.uint8)
    red[..., 2] = 255
    np.testing.assert_allclose(FrameReader(response="srgb")(batch.Pair("v", red, red))[0],
                               0.2126, rtol=1e-9)
