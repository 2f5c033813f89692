"""Layer boundaries, read from the code's own imports (ast), so the tree keeps reading as the pipeline.

Third-party engines stay in one place each: pxr only in usd/, embreex only in the Embree adapter,
click only in cli/, OpenImageIO only in io/, Blender's bpy (and its mathutils) only in the two Blender children
(the Cycles exporter and the OpenSubdiv peer, each run in a child process with bpy), numba only where the renderer's
kernels are compiled (``render/jit.py``, which every kernel module imports: it is kept out of ``render/kernels.py``
so the sibling kernel modules and the kernels import it without an import loop) and in the ray streams of the own Embree binding (``render/embree/kernels.py``: the compiled loops that
call Embree's C functions belong with the binding, not with the shading kernels).
Between the project's packages imports flow one way:

    cli -> tools -> {pipeline, dataset} -> {usd, frameblock, io} -> render -> model -> errors

(``frameblock`` may use ``render``: the ``visible`` coverage casts the renderer's own primary rays;
``usd`` may use ``io`` for the one atomic writer.) ``model`` holds plain data and imports nothing
of the project but the error types.
"""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "semantics_cli"

ENGINES = {
    "pxr": lambda rel: rel.startswith("usd/"),
    "embreex": lambda rel: rel == "render/accel_embree.py",
    "click": lambda rel: rel.startswith("cli/"),
    "OpenImageIO": lambda rel: rel.startswith("io/"),
    "pyoidn": lambda rel: rel == "render/denoise.py",
    "bpy": lambda rel: rel in ("tools/bench/cycles_export.py", "tools/bench/blender_subdiv.py"),
    "mathutils": lambda rel: rel == "tools/bench/cycles_export.py",
    "numba": lambda rel: rel in ("render/jit.py", "render/embree/kernels.py"),
    "llvmlite": lambda rel: rel == "render/embree/kernels.py",
}

#: package -> the project's packages it may import (besides itself)
ALLOWED = {
    "errors": set(),
    "model": {"errors"},
    "render": {"errors", "model"},
    "io": {"errors", "model"},
    "frameblock": {"errors", "model", "render"},
    "usd": {"errors", "model", "io"},
    "pipeline": {"errors", "model", "render", "io", "frameblock", "usd"},
    # the Python API over a run's outputs (JSON + EXR only: no pxr, no Embree)
    "dataset": {"errors", "model", "io"},
    "tools": {"errors", "model", "render", "io", "frameblock", "usd", "pipeline", "dataset"},
    "cli": {"errors", "model", "render", "io", "frameblock", "usd", "pipeline", "tools", "dataset"},
}
TOP_LEVEL_FILES = {"__init__.py", "__main__.py"}


def _imports(path: Path) -> set[str]:
    """Dotted names of every absolute import in a file (function-local ones too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


def _package(rel: str) -> str:
    first = rel.split("/")[0]
    return first[:-3] if first.endswith(".py") else first


def _files():
    return sorted(p for p in PKG.rglob("*.py"))


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_engines_stay_in_their_package(engine):
    offenders = [
        p.relative_to(PKG).as_posix()
        for p in _files()
        if engine in {m.split(".")[0] for m in _imports(p)} and not ENGINES[engine](p.relative_to(PKG).as_posix())
    ]
    assert not offenders, f"{engine} imported by {offenders}"


def test_packages_import_downward_only():
    offenders = []
    for p in _files():
        rel = p.relative_to(PKG).as_posix()
        if rel in TOP_LEVEL_FILES:
            continue
        src = _package(rel)
        assert src in ALLOWED, f"{rel}: a new package, give it a place in ALLOWED"
        for mod in _imports(p):
            parts = mod.split(".")
            if parts[0] != "semantics_cli" or len(parts) < 2:
                continue
            dst = parts[1]
            if dst != src and dst not in ALLOWED[src]:
                offenders.append(f"{rel} imports {mod}")
    assert not offenders, offenders


def test_rules_are_live():
    # each allowed file really imports its engine, and a forbidden edge would be seen: the checks above can fail
    assert "pxr" in {m.split(".")[0] for m in _imports(PKG / "usd" / "stage.py")}
    assert "embreex" in _imports(PKG / "render" / "accel_embree.py")
    assert {"numba", "llvmlite"} <= _imports(PKG / "render" / "embree" / "kernels.py")
    assert "numba" in _imports(PKG / "render" / "jit.py")
    assert "click" in _imports(PKG / "cli" / "app.py")
    assert "OpenImageIO" in _imports(PKG / "io" / "exr.py")
    assert "pyoidn" in _imports(PKG / "render" / "denoise.py")
    assert "bpy" in _imports(PKG / "tools" / "bench" / "cycles_export.py")
    assert "semantics_cli.pipeline.sheet" in _imports(PKG / "pipeline" / "run.py")
    assert "pipeline" not in ALLOWED["model"] and "tools" not in ALLOWED["pipeline"]
    assert any(m.startswith("semantics_cli.tools") for m in _imports(PKG / "cli" / "tools.py"))
