"""The shared rules of dfdcal files (dfdcal.io.format): version check and timestamps."""

import re

import h5py
import pytest

from dfdcal.depth import runtime
from dfdcal.errors import InputError
from dfdcal.io.format import check_version, seal, utc_now
from dfdcal.io.measurements import MeasurementSet, read_measurements, write_measurements
from dfdcal.io.psffile import read_psf_file, write_psf_file
from dfdcal.optics.camera import REFERENCE_CAMERA as CAM

UTC = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ$")

def _psf_record():
    from dfdcal.io.psffile import PSFRecord
    from dfdcal.optics.families import get_family, param_names

    return PSFRecord("pillbox-gauss", param_names(get_family("pillbox-gauss")),
                     [0.05, 1.0, 2.0, 1.3, 0.5, 0.0], 1.0, CAM)



def test_one_timestamp_style_the_table_validator_accepts():
    assert UTC.match(utc_now()) and runtime._UTC.match(utc_now())


def test_newer_minor_is_read_other_majors_are_refused():
    ok = {"format": "dfdcal-x", "format_version": "1.9"}
    check_version("f.h5", ok, "dfdcal-x", "1.0", "dfdcal x")
    with pytest.raises(InputError, match=r"^f\.h5: format_version 2\.0 is newer than this reader"):
        check_version("f.h5", ok | {"format_version": "2.0"}, "dfdcal-x", "1.0", "dfdcal x")
    with pytest.raises(InputError, match="older than any version"):
        check_version("f.h5", ok | {"format_version": "0.3"}, "dfdcal-x", "1.0", "dfdcal x")
    with pytest.raises(InputError, match="MAJOR.MINOR"):
        check_version("f.h5", ok | {"format_version": "one"}, "dfdcal-x", "1.0", "dfdcal x")
    with pytest.raises(InputError, match="expected 'dfdcal-x' .pass the file written by `dfdcal x`"):
        check_version("f.h5", ok | {"format": "other"}, "dfdcal-x", "1.0", "dfdcal x")


@pytest.mark.parametrize("kind", ["measurements", "psf"])
def test_measurements_and_psf_readers_apply_the_version_check(kind, tmp_path):
    path = tmp_path / f"{kind}.h5"
    if kind == "measurements":
        write_measurements(path, MeasurementSet(CAM))
        read = read_measurements
    else:
        write_psf_file(path, _psf_record())
        read = read_psf_file
        with h5py.File(path, "r") as f:
            assert UTC.match(f.attrs["created_utc"])
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = "1.3"
        seal(f)              # as a 1.3 writer would: the version is part of the content hash
    read(path)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = "2.0"
    with pytest.raises(InputError, match="newer than this reader"):
        read(path)
    with h5py.File(path, "r+") as f:
        f.attrs["format"] = "dfdcal-h3-table"
    with pytest.raises(InputError, match="root attribute format is 'dfdcal-h3-table'"):
        read(path)
