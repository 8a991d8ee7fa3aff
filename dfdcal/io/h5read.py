"""Guarded reading of dfdcal's HDF5 artifacts (measurements.h5, psf.h5): hostile files give
one ``InputError`` naming the file, never a traceback, a hang or an unbounded allocation.

The primitives (``open_hdf5``, ``member``, ``dataset_problem``, ``safe_attrs`` and the caps)
are the stand-alone depth runtime's, which must carry them to read tables alone; this module
applies them to the other formats and turns every problem into an ``InputError``
(docs/hardening.md).
"""

from __future__ import annotations

import json

import h5py
import numpy as np

from dfdcal.depth.runtime import (MAX_READ_BYTES, Unreadable, chunk_problem, dataset_problem, member,
                                  member_names, open_hdf5, safe_attrs)
from dfdcal.errors import InputError

#: One dataset of measurements.h5 / psf.h5: the largest, the posterior samples of a long
#: emcee run (10^6 draws x 10 parameters x 8 bytes = 80 MB), fit 4 x under this cap.
MAX_DATASET_BYTES = 1 << 28
#: What h5py, numpy and json may raise on a hostile file after the metadata checks.
READ_ERRORS = (OSError, RuntimeError, ValueError, TypeError, KeyError, IndexError,
               AttributeError, MemoryError, OverflowError, UnicodeError)
_MISSING = object()


class H5Reader:
    """An open dfdcal HDF5 file, read through checked accessors; a context manager that
    converts any reading error into an ``InputError`` naming the file and ``hint`` (what
    to pass instead)."""

    def __init__(self, path, hint: str):
        self.path, self.hint = path, hint
        self.budget = MAX_READ_BYTES
        self.file = None

    def __enter__(self) -> "H5Reader":
        self.file, problem = open_hdf5(self.path)
        if self.file is None:
            self.fail("", problem)
        return self

    def __exit__(self, kind, exc, tb):
        if self.file is not None:
            self.file.close()
        if kind is not None and issubclass(kind, READ_ERRORS) and not issubclass(kind, InputError):
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise InputError(f"{self.path}: cannot be read ({kind.__name__}: {first}); "
                             f"{self.hint}") from None
        return False

    def fail(self, where: str, problem: str):
        """Raise the InputError for ``problem`` at object ``where`` ('' = the file)."""
        raise InputError(f"{self.path}: {where + ': ' if where else ''}{problem}; {self.hint}")

    def get(self, group, name: str, kind=h5py.Group, required: bool = True):
        """The hard-linked member ``name`` of ``group``, of type ``kind`` (None when absent
        and not ``required``); links are refused, never followed."""
        where = f"{group.name.rstrip('/')}/{name}"
        obj, problem = member(group, name)
        if problem:
            self.fail(where, problem)
        if obj is None:
            if required:
                self.fail(where, "required object is missing")
            return None
        if not isinstance(obj, kind):
            self.fail(where, f"MUST be a {'group' if kind is h5py.Group else 'dataset'}")
        return obj

    def names(self, group) -> list[str]:
        """The member names of ``group`` (capped in number, not resolved)."""
        names, problem = member_names(group)
        if problem:
            self.fail(group.name, problem)
        return names

    def attrs(self, obj) -> dict:
        """``safe_attrs`` of ``obj``, or the InputError saying why they cannot be read."""
        values, problem = safe_attrs(obj)
        if problem:
            self.fail(obj.name, problem)
        return values

    def data(self, group, name: str, kinds: str = "fiu", required: bool = True):
        """A dataset's data after its metadata checks (``dataset_problem``), within the
        per-dataset and per-file byte caps; None when absent and not ``required``."""
        ds = self.get(group, name, h5py.Dataset, required)
        if ds is None:
            return None
        problem = dataset_problem(ds, min(MAX_DATASET_BYTES, self.budget), kinds) \
            or chunk_problem(ds)
        if problem:
            self.fail(ds.name, problem)
        try:
            value = ds[()]
        except OSError as e:
            self.fail(ds.name, "cannot be read, its Fletcher-32 checksum or compressed data is "
                      f"corrupted ({str(e).splitlines()[0]})")
        self.budget -= np.asarray(value).nbytes
        return value

    def floats(self, group, name: str, ndim: int | None = None, required: bool = True):
        """A numeric dataset as float64, of rank ``ndim`` when given."""
        v = self.data(group, name, required=required)
        if v is None:
            return None
        v = np.asarray(v, np.float64)
        if ndim is not None and v.ndim != ndim:
            self.fail(f"{group.name.rstrip('/')}/{name}", f"has {v.ndim} dimensions, expected {ndim}")
        return v

    def value(self, attrs: dict, key: str, where: str, kind: str, default=_MISSING):
        """Attribute ``key`` of ``attrs`` as ``kind`` ("text", "number" or "json": a JSON
        string, decoded); ``default`` when absent. InputError when it is absent without a
        default, unreadable or of another type."""
        if key not in attrs:
            if default is _MISSING:
                self.fail(where, f"required attribute {key} is missing")
            return default
        v = attrs[key]
        if isinstance(v, Unreadable):
            self.fail(where, f"attribute {key} {v}")
        if not isinstance(v, _KINDS[kind]):
            self.fail(where, f"attribute {key} is {v!r:.40}, expected {_NAMES[kind]}")
        if kind != "json":
            return v
        try:
            return json.loads(v)
        except ValueError:
            self.fail(where, f"attribute {key} is not valid JSON")


_KINDS = {"text": str, "json": str, "number": (int, float)}
_NAMES = {"text": "a string", "json": "a JSON string", "number": "a number"}
