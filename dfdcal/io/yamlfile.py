"""The one reader of dfdcal's YAML files (captures manifests, chart specs)."""

from __future__ import annotations

from pathlib import Path

import yaml

from dfdcal.errors import InputError


def read_yaml(path, what: str):
    """Parse ``path`` as YAML and return its document.

    Raises ``InputError`` naming the file when it is missing or is not YAML; ``what`` names
    the kind of file ("manifest", "chart spec"). The caller checks the document's shape.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    return doc
