"""The package layout of docs/architecture.md, checked from the code's own imports.

Data flows one way: cli -> demo -> plots -> stages -> io -> optics -> core. A module may
import only from its own layer or the layers below it; the stages (measure, fit, table,
depth, simulate) never import each other; dfdcal.depth.runtime is a stand-alone leaf
(numpy + h5py only) that anyone may import.
"""

import ast
import subprocess
import sys

from _paths import ROOT

PACKAGE = ROOT / "dfdcal"
#: layer of each top-level room; stages share a layer but may not import one another
LAYERS = {"errors": 0, "progress": 0, "runtime": 0, "optics": 1, "io": 2,
          "measure": 3, "fit": 3, "table": 3, "depth": 3, "simulate": 3,
          "plots": 4, "demo": 5, "cli": 6, "launch": 7, "__main__": 8}
STAGES = {"measure", "fit", "table", "depth", "simulate"}
#: ~500 lines: a newcomer reads a module in one sitting. The runtime is the one exception:
#: it is vendored as a single file into other projects (docs/runtime.md).
MAX_LINES = 500
SINGLE_FILE_EXCEPTIONS = {"dfdcal/depth/runtime.py"}
#: only the edges draw: figures in plots/, bars in cli/
DRAWING = {"matplotlib": {"plots"}, "tqdm": {"cli"}, "corner": {"plots"}}


def _room(module: str) -> str:
    parts = module.split(".")
    if parts[:3] == ["dfdcal", "depth", "runtime"]:
        return "runtime"
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else "dfdcal"


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT)
        name = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
        yield rel.as_posix(), name, ast.parse(path.read_text())


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield from (f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names)


MODULES = list(_modules())


def test_imports_flow_down():
    bad = []
    for rel, name, tree in MODULES:
        room = _room(name)
        for target in _imports(tree):
            to = _room(target) if target.startswith("dfdcal.") else "dfdcal"
            if to == "dfdcal":               # third-party, or dfdcal.__version__
                continue
            if LAYERS[to] > LAYERS.get(room, 0):
                bad.append(f"{rel} imports {target}: upward")
            elif room in STAGES and to in STAGES and room != to:
                bad.append(f"{rel} imports {target}: stages do not import each other")
    assert not bad, "\n".join(bad)


def test_only_the_edges_draw():
    bad = [f"{rel} imports {t}" for rel, name, tree in MODULES for t in _imports(tree)
           if t.split(".")[0] in DRAWING and _room(name) not in DRAWING[t.split(".")[0]]]
    assert not bad, "\n".join(bad)


def test_runtime_is_a_stand_alone_leaf():
    tree = ast.parse((PACKAGE / "depth" / "runtime.py").read_text())
    external = {t.split(".")[0] for t in _imports(tree)} - set(sys.stdlib_module_names)
    # numpy + h5py; scipy.fft is used when present, numpy.fft otherwise, and threadpoolctl
    # (one BLAS thread in the fast mode) when present (tests/depth/test_runtime.py runs it
    # without either)
    assert external <= {"numpy", "h5py", "scipy", "threadpoolctl"}, external


def test_modules_are_short():
    long = {rel: n for rel, _, _ in MODULES
            if (n := (ROOT / rel).read_text().count("\n")) > MAX_LINES
            and rel not in SINGLE_FILE_EXCEPTIONS}
    assert not long, long


def test_public_api_imports_lazily():
    code = ("import sys, dfdcal\n"
            "heavy = [m for m in ('cv2', 'nlopt', 'emcee', 'matplotlib') if m in sys.modules]\n"
            "assert not heavy, heavy\n"
            "for n in dfdcal.__all__: getattr(dfdcal, n)\n"
            "assert dfdcal.estimate_depth.__module__ == 'dfdcal.depth.runtime'\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
