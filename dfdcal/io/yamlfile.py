"""The one reader of dfdcal's YAML files (captures manifests, chart specs)."""

from __future__ import annotations

from pathlib import Path

import yaml

from dfdcal.errors import InputError
from dfdcal.io.inputs import read_text


def read_yaml(path, what: str, expected: str):
    """Parse ``path`` as YAML and return its document.

    Raises ``InputError`` naming the file when it is missing, not a regular file of bounded
    size (dfdcal.io.inputs.read_text) or not YAML; ``what`` names the kind of file
    ("manifest", "chart spec") and ``expected`` says what to pass instead. The caller
    checks the document's shape.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(read_text(path, expected))
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except yaml.YAMLError as e:
        raise InputError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    return doc
