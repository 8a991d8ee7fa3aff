"""The chart spec (chart.yaml) written by `dfdcal target`: the one reader and the one writer.

The spec is a YAML mapping; coordinates are millimetres, origin at the chart's top-left
corner, x right, y down. The keys measurement relies on are ``REQUIRED_KEYS``; the full
content (rectangles, edges with their measurement regions, ArUco markers, design values)
is built by :func:`dfdcal.measure.chart.chart_spec`. The reader adds ``_dir``, the folder
of the file, against which ``png`` and ``pdf`` are resolved; the writer leaves out keys
starting with ``_``.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from dfdcal.errors import InputError
from dfdcal.io.atomic import atomic_path
from dfdcal.io.yamlfile import read_yaml

FORMAT = "dfdcal-chart"
FORMAT_VERSION = "1.0"
#: Keys without which a chart cannot be detected and measured.
REQUIRED_KEYS = ("chart_id", "width_mm", "height_mm", "png", "markers", "rectangles", "edges",
                 "roi_half_width_mm", "aruco_dictionary")


def load_spec(path) -> dict:
    """Read a chart.yaml, checking the keys measurement needs.

    Returns the mapping with ``_dir`` set to the file's folder; raises ``InputError``
    naming the file if it is missing, not YAML or not a chart spec.
    """
    path = Path(path)
    spec = read_yaml(path, "chart spec", "chart.yaml written by `dfdcal target`")
    missing = [k for k in REQUIRED_KEYS if not isinstance(spec, dict) or k not in spec]
    if missing:
        raise InputError(f"{path}: not a dfdcal chart spec (missing {', '.join(missing)}); "
                         "make one with `dfdcal target`")
    spec["_dir"] = str(path.parent)
    return spec


def write_spec(path, spec: dict) -> None:
    """Write ``spec`` to ``path`` (atomically), keys in their given order, short lists
    inline; keys starting with ``_`` (added by the reader) are not written."""
    body = {k: v for k, v in spec.items() if not k.startswith("_")}
    with atomic_path(path) as tmp:
        tmp.write_text(yaml.safe_dump(body, sort_keys=False, default_flow_style=None))
