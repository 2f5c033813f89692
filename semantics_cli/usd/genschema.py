"""Regenerate ``semantics_cli/usd/schema_plugin/generatedSchema.usda`` and ``plugInfo.json`` from ``schema.usda``.

usdGenSchema (shipped by usd-core, needs jinja2) writes CMake placeholders into
plugInfo.json; a resource-only plugin needs them replaced by "" / "." / ".".
Run as ``python -m semantics_cli.usd.genschema [OUT_DIR]``; both files are
written through :mod:`semantics_cli.io.atomic`.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from semantics_cli.io.atomic import write_bytes, write_text

PLACEHOLDERS = {
    "@PLUG_INFO_LIBRARY_PATH@": "",
    "@PLUG_INFO_RESOURCE_PATH@": ".",
    "@PLUG_INFO_ROOT@": ".",
}


def generate(source: Path, out_dir: Path) -> None:
    """Run usdGenSchema on ``source`` and write plugInfo.json and generatedSchema.usda into ``out_dir``."""
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [sys.executable, "-m", "pxr.Usd.usdGenSchema", str(source), tmp],
            check=True,
            capture_output=True,
            text=True,
        )
        plug = Path(tmp, "plugInfo.json").read_text()
        for k, v in PLACEHOLDERS.items():
            plug = plug.replace(k, v)
        write_text(Path(out_dir, "plugInfo.json"), plug)
        write_bytes(Path(out_dir, "generatedSchema.usda"), Path(tmp, "generatedSchema.usda").read_bytes())


if __name__ == "__main__":
    root = Path(__file__).resolve().parent / "schema_plugin"
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else root
    generate(root / "schema.usda", out)
