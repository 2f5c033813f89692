"""Blender's OpenSubdiv as the subdivision peer: the ``subdivision-peer`` section (``make bench-peers``).

Blender imports a USD stage with ``bpy.ops.wm.usd_import(import_subdivision=True)``:
every subdivision mesh gets a Subdivision Surface modifier (OpenSubdiv,
creases and corners from the mesh's tags). :func:`main` — the child process,
``python -m semantics_cli.tools.bench.blender_subdiv JOB``, run by an
interpreter with ``bpy`` (``SCENESEM_BPY_PYTHON``, as for the Cycles peer) —
sets each modifier to level 5 on the limit surface at quality 10 (Blender's
default 3 evaluates OpenSubdiv's patches isolated 3 levels deep, which near
extraordinary vertices puts limit points up to 2 % of the object's size off:
measured on the example's box), evaluates the mesh at each frame and saves its
vertices (in the object's own space: the prim's local space) and triangles.

:func:`run` (the bench process) places those meshes with the stage's own
transforms, ray casts one pixel-centre ray per pixel through them (the
renderer's id AOV), and compares with the id AOV of scenesem's refined surface
(automatic levels, and level 5 like Blender's) and of the cage; the figure is
the share of pixels whose object agrees. The scene is the subdivision example
(:mod:`semantics_cli.usd.example_subdiv`: creases, a semi-sharp edge, a corner,
a boundary, animated points).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

#: Blender's subdivision level of the peer's limit meshes.
BLENDER_LEVEL = 5
#: The modifier's quality (patch isolation depth; Blender's default 3, the maximum 10: the exact limit).
BLENDER_QUALITY = 10
TITLE = "Subdivision surfaces vs Blender 5.0's OpenSubdiv (issue 21 §2)"


# ------------------------------------------------------------------ the bench process
def blender_limit_meshes(python: str, usd: Path, frames, folder: Path, timeout: float = 1800.0) -> dict:
    """``{(object name, frame): (vertices (n, 3) float64 object space, triangles (t, 3) int64)}`` from Blender."""
    folder.mkdir(parents=True, exist_ok=True)
    job = folder / "job.json"
    out = folder / "meshes.npz"
    job.write_text(json.dumps({"usd": str(Path(usd).resolve()), "frames": [float(t) for t in frames],
                               "level": BLENDER_LEVEL, "quality": BLENDER_QUALITY, "out": str(out),
                               "result": str(folder / "result.json")}))
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[3])  # the folder holding the semantics_cli package
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    res = subprocess.run([python, "-m", "semantics_cli.tools.bench.blender_subdiv", str(job)], capture_output=True,
                         text=True, timeout=timeout, env=env)
    if res.returncode != 0:
        tail = " | ".join((res.stderr or res.stdout).strip().splitlines()[-3:])
        raise RuntimeError(f"Blender's import failed (exit {res.returncode}): {tail[:400]}")
    result = json.loads((folder / "result.json").read_text())
    arrays = np.load(out)
    meshes = {}
    for entry in result["meshes"]:  # objects x frames
        key = entry["key"]
        meshes[(entry["name"], float(entry["frame"]))] = (arrays[f"{key}_v"].astype(np.float64),
                                                          arrays[f"{key}_t"].astype(np.int64))
    meshes["version"] = result["version"]
    return meshes


def _reference_frame(frame, meshes: dict, t: float):
    """``frame`` with every object whose name Blender gave a mesh replaced by that mesh (world space)."""
    from semantics_cli.model.scene import FrameScene

    verts, tris, objs = [], [], []
    offset = 0
    for k, path in enumerate(frame.paths):  # objects (a handful)
        name = path.rsplit("/", 1)[-1]
        if (name, t) in meshes:
            v, tri = meshes[(name, t)]
            m = frame.world_from_object[k]
            v = v @ m[:3, :3].T + m[:3, 3]
        else:
            sel = frame.tri_object == k
            tri_world = frame.triangles[sel]
            used, tri = np.unique(tri_world, return_inverse=True)
            v, tri = frame.vertices[used], tri.reshape(-1, 3)
        verts.append(v)
        tris.append(tri + offset)
        objs.append(np.full(tri.shape[0], k, dtype=np.int32))
        offset += v.shape[0]
    vertices, triangles = np.concatenate(verts), np.concatenate(tris)
    return FrameScene(time=t, paths=frame.paths, anchors=frame.anchors, vertices=vertices, triangles=triangles,
                      tri_object=np.concatenate(objs), world_from_object=frame.world_from_object,
                      bounds=frame.bounds, present=frame.present, material_index=frame.material_index)


def _ids(frame, camera) -> np.ndarray:
    from semantics_cli.render import RenderConfig, render_frame

    return np.asarray(render_frame(frame, camera, RenderConfig(spp=1, aovs=frozenset({"object_id"}))).object_id)


def run(ctx, sec) -> None:
    """Measure into ``sec`` (see the module docstring); skipped without a ``bpy`` interpreter."""
    from semantics_cli.model.subdiv.levels import SubdivisionOptions
    from semantics_cli.tools.bench.cycles_export import BPY_PYTHON_ENV
    from semantics_cli.tools.bench.report import Table, fmt
    from semantics_cli.usd.example_subdiv import build_subdiv
    from semantics_cli.usd.stage import StageScene

    python = os.environ.get(BPY_PYTHON_ENV)
    if not python:
        sec.status = "skipped"
        sec.notes.append(f"no Python with bpy: set {BPY_PYTHON_ENV} (make bench-peers installs bpy into .venv-bpy)")
        return
    folder = ctx.dir("subdivision-peer")
    usd = folder / "subdiv.usda"
    build_subdiv(usd)
    frames = (1.0, 2.0, 3.0)
    meshes = blender_limit_meshes(python, usd, frames, folder / "blender")
    w, h = (640, 360) if not ctx.cfg.quick else (160, 90)
    table = Table(f"Id AOV of the subdivision example at {w}×{h} against a ray cast of Blender {meshes['version']}'s "
                  f"level-{BLENDER_LEVEL} limit meshes (OpenSubdiv), share of pixels whose object agrees",
                  ["frame", "scenesem auto (levels)", f"scenesem level {BLENDER_LEVEL}", "cage (baseline)",
                   "pixels on objects"])
    stages = {name: StageScene.open(usd, subdivision=opt) for name, opt in
              (("auto", SubdivisionOptions()), ("level", SubdivisionOptions(level=BLENDER_LEVEL)),
               ("cage", SubdivisionOptions(level=0)))}
    worst = 1.0
    for t in frames:  # the example's frames
        cam = stages["auto"].camera(stages["auto"].cameras()[0], t, w, h)
        frames_of = {name: st.frame(t, camera=cam) for name, st in stages.items()}
        want = _ids(_reference_frame(frames_of["cage"], meshes, t), cam)
        got = {name: _ids(f, cam) for name, f in frames_of.items()}
        agree = {name: float((ids == want).mean()) for name, ids in got.items()}
        worst = min(worst, agree["auto"])
        levels = "/".join(str(frames_of["auto"].subdivision_levels.get(p, 0)) for p in stages["auto"].subdivision_prims)
        table.rows.append([f"{t:g}", f"{100 * agree['auto']:.2f} % ({levels})", f"{100 * agree['level']:.2f} %",
                           f"{100 * agree['cage']:.2f} %", fmt(int((want >= 0).sum()))])
        for name, value in agree.items():
            ctx.record("subdivision-peer", f"{name} frame {t:g}", "id_agreement", value, "")
    table.notes.append("Blender's meshes are evaluated in each object's space and placed with the stage's transforms "
                       "(the ray cast is scenesem's, so only the surfaces differ). Target: >= 99.5 % at every frame "
                       f"({'met' if worst >= 0.995 else 'missed'}: worst {100 * worst:.2f} %).")
    sec.tables.append(table)
    sec.tables.append(_vertex_table(ctx, usd, meshes, frames[0]))


def _vertex_table(ctx, usd: Path, meshes: dict, t: float):
    """Blender's level-5 limit vertices against scenesem's (same level, object space): nearest distances."""
    from semantics_cli.tools.bench.report import Table, fmt
    from semantics_cli.usd.subdivision import local_limit_points

    table = Table(f"Level-{BLENDER_LEVEL} limit vertices at frame {t:g}, object space: Blender (float32) against "
                  "scenesem, distance of 2,000 sampled Blender vertices to the nearest scenesem vertex",
                  ["object", "tags", "vertices (Blender / scenesem)", "max distance", "median", "object size"])
    tags = {"Ring": "animated points", "Box": "4 infinitely sharp edges, 1 semi-sharp (2), 1 corner",
            "Sheet": "open boundary (edgeAndCorner)"}
    rng = np.random.default_rng(0)
    for name in ("Ring", "Box", "Sheet"):  # the example's meshes
        if (name, t) not in meshes:
            continue
        theirs = meshes[(name, t)][0]
        mine = np.unique(local_limit_points(usd, f"/World/{name}", t, BLENDER_LEVEL), axis=0)
        sample = theirs[rng.choice(theirs.shape[0], size=min(2000, theirs.shape[0]), replace=False)]
        nearest = np.concatenate([np.sqrt(((c[:, None, :] - mine[None]) ** 2).sum(-1)).min(axis=1)
                                  for c in np.array_split(sample, 40)])  # chunks of the sample
        size = float(np.linalg.norm(mine.max(axis=0) - mine.min(axis=0)))
        table.rows.append([name, tags[name], f"{theirs.shape[0]:,} / {mine.shape[0]:,}", fmt(float(nearest.max())),
                           fmt(float(np.median(nearest))), fmt(size)])
        ctx.record("subdivision-peer", name, "max_vertex_distance", float(nearest.max()), "")
    table.notes.append("Distances at float32 precision (~1e-7 of the size) mean the same limit points: the same "
                       "refinement rules, creases, corners and boundary rules as OpenSubdiv's.")
    return table


# ------------------------------------------------------------------ the child (bpy)
def main(argv: list[str] | None = None) -> int:
    """The child: import the stage with subdivision, evaluate each mesh at the job's level per frame, save it."""
    import bpy

    job = json.loads(Path((argv or sys.argv[1:])[0]).read_text())
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=job["usd"], import_subdivision=True)
    scene = bpy.context.scene
    arrays, entries = {}, []
    for t in job["frames"]:  # frames
        scene.frame_set(int(round(t)))
        for obj in scene.objects:  # objects
            if obj.type != "MESH":
                continue
            for mod in obj.modifiers:
                if mod.type == "SUBSURF":
                    mod.levels = mod.render_levels = int(job["level"])
                    mod.use_limit_surface = True
                    if job.get("quality"):
                        mod.quality = int(job["quality"])
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        for obj in scene.objects:  # objects
            if obj.type != "MESH":
                continue
            evaluated = obj.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            mesh.calc_loop_triangles()
            verts = np.zeros(len(mesh.vertices) * 3, dtype=np.float32)
            mesh.vertices.foreach_get("co", verts)
            tris = np.zeros(len(mesh.loop_triangles) * 3, dtype=np.int32)
            mesh.loop_triangles.foreach_get("vertices", tris)
            key = f"m{len(entries)}"
            arrays[f"{key}_v"] = verts.reshape(-1, 3)
            arrays[f"{key}_t"] = tris.reshape(-1, 3)
            entries.append({"key": key, "name": obj.name, "frame": t,
                            "subsurf": any(m.type == "SUBSURF" for m in obj.modifiers)})
            evaluated.to_mesh_clear()
    np.savez(job["out"], **arrays)
    Path(job["result"]).write_text(json.dumps({"version": bpy.app.version_string, "meshes": entries}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
