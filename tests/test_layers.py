"""Layer boundaries: pxr only in usd/, embreex only in the ray-tracing adapter, click only in the CLI,
OpenImageIO only in the image I/O module."""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "semantics_cli"
RULES = {
    "pxr": lambda rel: rel.startswith("usd/"),
    "embreex": lambda rel: rel == "render/accel_embree.py",
    "click": lambda rel: rel.startswith("cli/"),
    "OpenImageIO": lambda rel: rel.startswith("io/"),
    "pyoidn": lambda rel: rel == "render/denoise.py",
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found


@pytest.mark.parametrize("module", sorted(RULES))
def test_only_allowed_modules_import(module):
    offenders = [
        p.relative_to(PKG).as_posix()
        for p in PKG.rglob("*.py")
        if module in _imports(p) and not RULES[module](p.relative_to(PKG).as_posix())
    ]
    assert not offenders, f"{module} imported by {offenders}"


def test_rules_are_live():
    # each rule's allowed file really imports its module: the check above can fail
    assert "pxr" in _imports(PKG / "usd" / "stage.py")
    assert "embreex" in _imports(PKG / "render" / "accel_embree.py")
    assert "click" in _imports(PKG / "cli" / "app.py")
    assert "OpenImageIO" in _imports(PKG / "io" / "exr.py")
    assert "pyoidn" in _imports(PKG / "render" / "denoise.py")
