"""The only package that imports ``pxr``.

Importing it registers scenesem's codeless ``FrameBlockAPI`` schema plugin
before any pxr module is loaded, so the schema registry always knows it.
Every module in this package imports pxr *after* this file has run.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def schema_dir() -> Path:
    """Folder holding plugInfo.json and generatedSchema.usda: the package's own ``schema_plugin/``.

    It ships inside the package (package data), so a wheel or ``pip install .`` finds it
    wherever it is installed; ``SCENESEM_SCHEMA_DIR`` overrides it (a schema under development).
    """
    override = os.environ.get("SCENESEM_SCHEMA_DIR")
    if override and (Path(override) / "plugInfo.json").is_file():
        return Path(override)
    return Path(__file__).resolve().parent / "schema_plugin"


SCHEMA_DIR = schema_dir()

if "pxr" not in sys.modules:
    _paths = os.environ.get("PXR_PLUGINPATH_NAME", "")
    if str(SCHEMA_DIR) not in _paths.split(os.pathsep):
        os.environ["PXR_PLUGINPATH_NAME"] = os.pathsep.join(p for p in (str(SCHEMA_DIR), _paths) if p)

from pxr import Plug  # noqa: E402

# pxr may have been imported by someone else first: register explicitly too
# (works as long as the schema registry has not been built yet).
Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))
