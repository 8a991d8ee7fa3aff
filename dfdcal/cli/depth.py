"""`dfdcal depth`: depth maps from image pairs and an h3 table (eq. 72): one pair, a list of
pairs, globs, or two videos."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from dfdcal.cli.bars import progress_bar
from dfdcal.cli.options import output_options
from dfdcal.depth.runtime import MODES
from dfdcal.errors import InputError

#: Extensions of the plot outputs (the maps': dfdcal.depth.batch.OUTPUT_KINDS).
_PLOT_EXTS = (".png",)
#: Default file suffix after the pair's name of the plot outputs given as a folder.
_PLOT_SUFFIX = {"colour": "_colour.png", "preview": "_preview.png"}
_OPTION = {"output": "-o", "depth_mm": "--depth-mm"}

_EPILOG = """\b
Sources of pairs (image 1 = smaller aperture, the table's f_number_1):
  TABLE IMAGE1 IMAGE2 -o depth.tiff                      one pair
  TABLE --pairs pairs.csv -o out/                        lines image1,image2[,output]
  TABLE --glob "cap/*_f2.0.png" --partner _f2.0=_f1.3 -o out/
                                                         image 2 named by substitution
  TABLE --glob "a/*.png" --glob2 "b/*.png" -o out/       both sorted by name and zipped
  TABLE --video f2.avi f1p3.avi -o out/                  frame by frame (or -o depth.tif/.npz:
                                                         one stack, frames x H x W)
\b
With many pairs every output is a folder (files named after image 1's stem, the list's
output column or frame_000123) or a template containing {name}, e.g. "out/{name}_c.tiff".
A bad pair prints one error line and the others still run; the exit code is then 2
(--fail-fast: stop at the first)."""


def _check_exts(single: bool, stacked: bool, paths: dict) -> None:
    from dfdcal.depth.batch import OUTPUT_KINDS
    from dfdcal.io.depthmaps import STACK_EXTS

    for opt, value in paths.items():
        if value is None:
            continue
        is_file = single or (opt == "output" and stacked) or "{name}" in value
        kind = "depth" if opt == "output" else opt
        exts = STACK_EXTS if opt == "output" and stacked else (
            OUTPUT_KINDS[kind][1] if kind in OUTPUT_KINDS else _PLOT_EXTS)
        if is_file and Path(value.replace("{name}", "x")).suffix.lower() not in exts:
            flag = _OPTION.get(opt, "--" + opt.replace("_", "-"))
            raise InputError(f"{flag} {value}: the file name must end in {' or '.join(exts)}")


def _pairs(images, pairs_file, pattern, partner, pattern2, video):
    """(pairs, total, single) from exactly one source."""
    from dfdcal.depth.batch import Pair, pairs_from_globs, pairs_from_list
    from dfdcal.depth.run import video_pairs

    given = [bool(images), bool(pairs_file), bool(pattern), bool(video)]
    if sum(given) != 1:
        raise InputError("give exactly one source of pairs: IMAGE1 IMAGE2, --pairs FILE, "
                         "--glob PATTERN or --video V1 V2 (dfdcal depth --help)")
    if images:
        if len(images) != 2:
            raise InputError(f"expected IMAGE1 IMAGE2 after the table, got {len(images)} image(s)")
        return [Pair(Path(images[0]).stem, images[0], images[1])], 1, True
    if pairs_file:
        found = pairs_from_list(pairs_file)
    elif pattern:
        found = pairs_from_globs(pattern, partner, pattern2)
    else:
        return (*video_pairs(*video), False)
    return found, len(found), False


@click.command(short_help="Depth maps from image pairs (small aperture, large aperture) and a table.",
               epilog=_EPILOG)
@output_options
@click.argument("table", type=click.Path(dir_okay=False))
@click.argument("images", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--pairs", "pairs_file", type=click.Path(dir_okay=False), default=None,
              help="Text/CSV file of pairs, one image1,image2[,output] a line (# comments); "
                   "relative paths are relative to the file.")
@click.option("--glob", "pattern", default=None, metavar="PATTERN",
              help="Image-1 files (quote the pattern), paired by --partner or --glob2.")
@click.option("--partner", default=None, metavar="OLD=NEW",
              help="With --glob: image 2 is image 1's file name with OLD replaced by NEW.")
@click.option("--glob2", "pattern2", default=None, metavar="PATTERN",
              help="With --glob: image-2 files; both lists sorted by name and zipped.")
@click.option("--video", nargs=2, type=click.Path(dir_okay=False), default=None,
              metavar="V1 V2", help="Two videos (image 1, image 2), paired frame by frame.")
@click.option("-o", "--output", required=True, metavar="PATH",
              help="Depth in metres, float32 (.tif/.tiff with units, nodata NaN and the "
                   "table id; or .npy). Many pairs: a folder or a {name} template; videos "
                   "also one .tif/.npz stack.")
@click.option("--method", type=click.Choice(["ratio", "equalize", "inverse-filter"]),
              default=None,
              help="equalize: i1*h2 vs i2*h1 (default: the most accurate, "
                   "docs/runtime-methods.md); ratio: eq. (72) with the table's h3; "
                   "inverse-filter: the paper's baseline, eq. (41)-(62).")
@click.option("--confidence", default=None, metavar="PATH", help="Also the confidence map in [0, 1] (TIFF/.npy).")
@click.option("--sigma", default=None, metavar="PATH",
              help="Also the 1-sigma depth uncertainty in metres: the table's "
                   "/depth_sigma_m (calibration) combined with the runtime's own per-pixel "
                   "one (image noise) (TIFF/.npy; NaN where no depth).")
@click.option("--depth-mm", "depth_mm", default=None, metavar="PATH",
              help="Also a 16-bit PNG of the depth in millimetres (0 = no depth).")
@click.option("--colour", default=None, metavar="PATH",
              help="Also a colour PNG of the depth, pixel-aligned with the image (no axes; "
                   "colours span the table's depth range).")
@click.option("--preview", default=None, metavar="PATH",
              help="Also a figure (PNG) of the depth with a colour bar in metres.")
@click.option("--window", type=int, default=None,
              help="Window side N in pixels, larger than the kernels k [default: 1.5 k, "
                   "odd; 64 for inverse-filter].")
@click.option("--response", default=None,
              help="Camera response of both frames: linear, srgb or gamma:<g> [default: the "
                   "table's calibration setting (/capture), else linear].")
@click.option("--black-level", type=float, default=None,
              help="Black level in DN, subtracted before linearizing [default: the table's "
                   "calibration setting, else 0].")
@click.option("--white-level", type=float, default=None,
              help="White level in DN [default: the table's calibration setting, else the "
              "file's bit depth: 255 for 8-bit, 65535 for 16-bit] (e.g. 4095 for 12-bit data "
              "in 16-bit files).")
@click.option("--allow-size-mismatch", is_flag=True, default=False,
              help="Accept frames of another size than the table's calibration captures "
                   "(a warning instead of an error).")
@click.option("--mode", type=click.Choice(MODES), default="exact", show_default=True,
              help="exact: every window and entry; fast: low-rank kernels on a stride, "
                   "an order of magnitude faster, the same entry at >= 99 % of pixels "
                   "(docs/runtime-speed.md).")
@click.option("--jobs", type=click.IntRange(min=1), default=None,
              help="Pairs processed at once, each on one core [default: the CPU count; "
                   "one pair uses every core].")
@click.option("--threshold", type=click.FloatRange(0.0, 1.0), default=None,
              help="Confidence below which depth is NaN [default: 0.2; 0.3 trades ~6 % of "
                   "the pixels for ~5 % lower error, docs/runtime.md].")
@click.option("--gain-degree", type=click.IntRange(min=0), default=None,
              help="Degree of the brightness-ratio field divided out of image 2 (the "
                   "apertures' different vignetting) [default: 2; 0 = per-window gain only].")
@click.option("--recentre/--no-recentre", default=None,
              help="Move the depth of windows cut by the border to their pixels [default: on].")
@click.option("--place/--no-place", default=None,
              help="Move each window's estimate from where its texture puts it to its centre "
                   "[default: on].")
@click.option("--fail-fast", is_flag=True,
              help="Stop at the first pair that fails (pairs already running finish: with "
                   "--jobs 1 nothing after it is written).")
def depth(table, images, pairs_file, pattern, partner, pattern2, video, output, method,
          confidence, sigma, depth_mm, colour, preview, window, response, black_level,
          white_level, allow_size_mismatch, mode, jobs, threshold, gain_degree, recentre,
          place, fail_fast):
    """Depth maps from IMAGE1 (smaller aperture, the table's f_number_1) and IMAGE2 (larger
    aperture), or from many pairs, with an h3 TABLE from `dfdcal build-table`."""
    from dfdcal.depth.batch import Outputs
    from dfdcal.depth.heap import retain_freed_memory
    from dfdcal.depth.run import run_pairs

    retain_freed_memory()      # before any thread: maps reuse one heap (dfdcal.depth.heap)
    pairs, total, single = _pairs(images, pairs_file, pattern, partner, pattern2, video)
    stacked = bool(video) and Path(output).suffix.lower() in (".tif", ".tiff", ".npz")
    plots = {"colour": colour, "preview": preview}
    _check_exts(single, stacked, {"output": output, "confidence": confidence, "sigma": sigma,
                                  "depth_mm": depth_mm, **plots})
    outputs = Outputs(None if stacked else output, confidence, sigma, depth_mm, single=single)
    run = _Report(single, fail_fast)
    bar = progress_bar("depth", "pair", leave=False, enabled=not single)
    with bar as (progress, _), _stack(stacked, output) as stack:
        linearization = {"response": response, "black_level": black_level,
                         "white": white_level, "allow_size_mismatch": allow_size_mismatch}
        for outcome in run_pairs(table, pairs, outputs, method, window, linearization, total,
                                 stack=stack, keep_result=any(plots.values()), progress=progress,
                                 log=lambda m: click.echo(f"dfdcal: warning: {m}", err=True),
                                 jobs=jobs, mode=mode,
                                 **_estimator_options(method, threshold=threshold,
                                                      gain_degree=gain_degree,
                                                      recentre=recentre, place=place)):
            if outcome.ok and any(plots.values()):
                _write_plots(outcome, plots, single)
            if not run.add(outcome):
                run.finish(None)          # raises inside the stack: no partial stack file
    run.finish(output if stacked else None)


def _estimator_options(method, **given) -> dict:
    """The estimator keywords given on the command line; the inverse-filter baseline has
    none of them (refused in one line)."""
    given = {k: v for k, v in given.items() if v is not None}
    if given and method == "inverse-filter":
        names = ", ".join("--" + k.replace("_", "-") for k in given)
        raise InputError(f"{names}: options of the ratio and equalize methods, not of "
                         "inverse-filter; leave them out or choose another --method")
    return given


def _stack(stacked: bool, output: str):
    import contextlib

    if not stacked:
        return contextlib.nullcontext()
    from dfdcal.io.depthmaps import MapStack

    return MapStack(output)


def _write_plots(outcome, plots: dict, single: bool) -> None:
    from dfdcal.depth.batch import NAME
    from dfdcal.io.atomic import output_dir
    from dfdcal.plots.depth import write_colour_png, write_preview

    r = outcome.result
    for kind, value in plots.items():
        if value is None:
            continue
        path = value if single or NAME in value else str(Path(value) / f"{NAME}{_PLOT_SUFFIX[kind]}")
        path = path.replace(NAME, outcome.name)
        if not single:
            output_dir(Path(path).parent)    # the folder named by --colour/--preview
        if kind == "colour":
            write_colour_png(path, r.depth, outcome.table_range)
        else:
            write_preview(path, r.depth, f"{outcome.name}: {r.method}, window {r.window}")


class _Report:
    """Per-pair lines (stdout; errors on stderr) and the closing count / exit code."""

    def __init__(self, single: bool, fail_fast: bool):
        from tqdm import tqdm

        self.write, self.single, self.fail_fast = tqdm.write, single, fail_fast
        self.done = self.failed = 0
        self.t0 = time.perf_counter()

    def add(self, outcome) -> bool:
        """Report one outcome; False when the run must stop."""
        self.done += 1
        for w in outcome.warnings:
            self.write(f"dfdcal: warning: {outcome.name}: {w}", file=sys.stderr)
        if not outcome.ok:
            self.failed += 1
            if self.single:
                raise InputError(outcome.error)
            self.write(f"dfdcal: error: {outcome.text()}", file=sys.stderr)
            return not self.fail_fast
        where = ", ".join(str(p) for p in outcome.paths.values())
        self.write(f"{outcome.text()}" + (f" -> {where}" if where else ""), file=sys.stdout)
        return True

    def finish(self, stack_path) -> None:
        if self.single:
            return
        dt = time.perf_counter() - self.t0
        ok = self.done - self.failed
        extra = f"; stack {stack_path}" if stack_path else ""
        click.echo(f"depth: {ok} of {self.done} pairs in {dt:.1f} s "
                   f"({self.done / dt if dt else 0:.2f} pairs/s){extra}")
        if self.failed:
            stopped = " (stopped: --fail-fast)" if self.fail_fast else ""
            raise InputError(f"{self.failed} of {self.done} pairs failed, listed above{stopped}")
