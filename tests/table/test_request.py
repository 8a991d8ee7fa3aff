"""`dfdcal build-table` as one library call: options, defaults, provenance, the file."""

import shlex

import click
import pytest

import dfdcal.io.table as tableio
from dfdcal.cli import build_table_cmd, main
from dfdcal.cli.options import OUTPUT_FLAGS
from dfdcal.errors import InputError
from dfdcal.optics.camera import OpticsError
from dfdcal.table.request import TableRequest, build_table_file


def _long_options(command: click.Command) -> list[str]:
    return [max(p.opts, key=len) for p in command.params if isinstance(p, click.Option)
            and p.name != "help"]


def test_the_recorded_command_spells_out_every_cli_option_and_rebuilds_the_table(tmp_path):
    out = tmp_path / "t.h5"
    t = build_table_file(TableRequest("reference", str(out), 0.9, 0.95, entries=4, kernel_size=13))
    line = t.provenance["command_line"]
    assert line == (f"dfdcal build-table reference --output {out} --near 0.9 --far 0.95 "
                    "--entries 4 --spacing inverse --kernel-size 13 --lambda-smooth 0.001 "
                    "--lambda-tail 0.01 --tail-power 2.0 --method radial --posterior-samples 0 "
                    "--seed 0")
    assert tableio.read_table(out).table_id == t.table_id
    args = shlex.split(line)
    given = [a for a in args if a.startswith("--")]
    assert given == [o for o in _long_options(build_table_cmd)
                     if o not in ("--auto-lambda", *OUTPUT_FLAGS)]
    args[args.index("--output") + 1] = str(tmp_path / "again.h5")
    main(args[1:])
    again = tableio.read_table(tmp_path / "again.h5")
    assert again.table_id == t.table_id
    assert again.provenance["command_line"] == shlex.join(args)


def test_auto_lambda_is_recorded_as_the_flag_not_the_chosen_value(tmp_path):
    t = build_table_file(TableRequest("reference", str(tmp_path / "a.h5"), 0.9, 0.95, entries=4,
                                      kernel_size=13, auto_lambda=True, method="lift"))
    args = shlex.split(t.provenance["command_line"])
    assert "--auto-lambda" in args and "--lambda-smooth" not in args
    assert args[args.index("--method") + 1] == "lift"
    assert "L-curve" in t.regularization["auto"]


@pytest.mark.parametrize("kwargs, match", [
    ({"auto_lambda": True, "lambda_smooth": 0.1}, "do not give --lambda-smooth too"),
    ({"kernel_size": 12}, "--kernel-size 12: must be odd and >= 3 .*try 13"),
    ({"kernel_size": 1}, "--kernel-size 1: must be odd and >= 3 .*try 3"),
])
def test_contradictory_options_are_refused(kwargs, match):
    with pytest.raises(InputError, match=match):
        TableRequest("reference", "x.h5", 0.9, 0.95, **kwargs)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"posterior_samples": 4}, InputError, "reference: has no posterior samples"),
    ({"entries": 1}, InputError, "build-table: a table needs at least 2 entries"),
    ({"far_m": 1.1}, OpticsError, "ambiguous"),
])
def test_bad_requests_raise_and_write_nothing(tmp_path, kwargs, error, match):
    out = tmp_path / "x.h5"
    request = TableRequest("reference", str(out), **({"near_m": 0.9, "far_m": 0.95} | kwargs))
    with pytest.raises(error, match=match):
        build_table_file(request)
    assert not out.exists()


def test_defaults_are_the_documented_ones():
    reg = TableRequest("reference", "x.h5", 0.8, 0.95).regularization()
    assert (reg.lambda_smooth, reg.lambda_tail, reg.tail_power, reg.method) == \
        (1e-3, 1e-2, 2.0, "radial")
    reg = TableRequest("reference", "x.h5", 0.8, 0.95, lambda_tail=0.5, method="2d").regularization()
    assert (reg.lambda_smooth, reg.lambda_tail, reg.method) == (1e-3, 0.5, "2d")
