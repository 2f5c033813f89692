"""Shared test helpers: small numpy scenes, paths to optional corpora, and the schema check of every JSON.

Every semantics JSON a test writes (under its ``tmp_path`` or a module fixture's
``tmp_path_factory`` folder) is validated against ``schemas/semantics.schema.json``
when the test (or the session) ends: a document that breaks the schema fails.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
CORPUS = Path(os.environ.get("SCENESEM_CORPUS", SHARED / "corpus"))
TABLE = ROOT / "data" / "table.usda"

needs_corpus = pytest.mark.skipif(not (CORPUS / "usd").exists(), reason="shared corpus not present")


SCHEMA_PATH = ROOT / "schemas" / "semantics.schema.json"
SEMANTICS_SCHEMA = "scenesem.semantics/1"
_VALIDATOR = None
_CHECKED: set = set()


def validate_semantics(doc: dict, where="document") -> dict:
    """Validate a semantics document against the JSON Schema (column tables and objects on their first rows).

    jsonschema in Python takes seconds over 65536-row columns; every row of a column
    has one type, so the first 1024 rows (and the first 256 objects) are checked.
    """
    global _VALIDATOR
    import jsonschema

    if _VALIDATOR is None:
        _VALIDATOR = jsonschema.Draft202012Validator(json.loads(SCHEMA_PATH.read_text()))
    checked = dict(doc)
    if isinstance(doc.get("objects"), list):
        checked["objects"] = doc["objects"][:256]
    for table in ("blocks", "block_objects"):
        if isinstance(doc.get(table), dict):
            checked[table] = {k: (v[:1024] if isinstance(v, list) else v) for k, v in doc[table].items()}
    errors = sorted(_VALIDATOR.iter_errors(checked), key=lambda e: list(e.path))
    assert not errors, f"{where}: {errors[0].message} at {list(errors[0].path)}"
    return doc


def validate_semantics_files(folder: Path) -> int:
    """Validate every semantics JSON below ``folder`` not checked yet; returns how many were checked."""
    n = 0
    for path in Path(folder).rglob("*.json"):
        key = (str(path), path.stat().st_mtime_ns)
        if key in _CHECKED:
            continue
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue  # not JSON (a test of broken files): not a semantics output
        _CHECKED.add(key)
        if isinstance(doc, dict) and doc.get("schema") == SEMANTICS_SCHEMA:
            validate_semantics(doc, str(path))
            n += 1
    return n


@pytest.fixture(autouse=True)
def _semantics_json_follow_the_schema(request):
    """After each test: the semantics JSONs it wrote under its tmp_path follow the schema."""
    folder = request.getfixturevalue("tmp_path") if "tmp_path" in request.fixturenames else None
    yield
    if folder is not None:
        validate_semantics_files(folder)


@pytest.fixture(autouse=True, scope="session")
def _fixture_semantics_json_follow_the_schema(tmp_path_factory):
    """At the end of the session: so do those of module fixtures (tmp_path_factory folders)."""
    yield
    validate_semantics_files(tmp_path_factory.getbasetemp())


def make_frame(objects, time=0.0, dynamic=None, edges=None):
    """A FrameScene from a list of (t, 3, 3) triangle soups, one per object."""
    k = len(objects)
    verts = [np.asarray(o, dtype=np.float64).reshape(-1, 3) for o in objects]
    vertices = np.concatenate(verts) if verts else np.zeros((0, 3))
    triangles = np.arange(vertices.shape[0], dtype=np.int64).reshape(-1, 3)
    tri_object = np.repeat(np.arange(k, dtype=np.int32), [v.shape[0] // 3 for v in verts])
    bounds = np.full((k, 2, 3), np.nan)
    for i, v in enumerate(verts):
        if v.size:
            bounds[i] = [v.min(0), v.max(0)]
    paths = tuple(f"/World/obj{i}" for i in range(k))
    return FrameScene(
        time=time,
        paths=paths,
        anchors=paths,
        vertices=vertices,
        triangles=triangles,
        tri_object=tri_object,
        world_from_object=np.tile(np.eye(4), (k, 1, 1)),
        bounds=bounds,
        present=np.array([v.size > 0 for v in verts]),
        material_index=np.full(k, -1, np.int32),
        dynamic=np.ones(k, bool) if dynamic is None else np.asarray(dynamic),
        edges=edges[0] if edges else None,
        edge_object=edges[1] if edges else None,
    )


def look_camera(width=192, height=108, focal=35.0, near=0.1, far=1000.0, world_from_cam=None, ortho=False):
    """A camera at the origin looking down -Z with a 36 mm wide film."""
    ha = 36.0
    return Camera(
        path="",
        world_from_cam=np.eye(4) if world_from_cam is None else world_from_cam,
        projection="orthographic" if ortho else "perspective",
        focal_length=focal,
        horizontal_aperture=ha,
        vertical_aperture=ha * height / width,
        horizontal_offset=0.0,
        vertical_offset=0.0,
        near=near,
        far=far,
        width=width,
        height=height,
    )
