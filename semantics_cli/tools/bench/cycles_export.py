"""Blender Cycles on one scenesem frame, for the ``peers`` section.

Built from the frame itself (like :mod:`.mitsuba_export`), not through
Blender's USD importer (it turns opacity into cut-out alpha, so the glass would
not be glass). Three layers, so that only the last needs Blender:

* :func:`blender_scene` maps a :class:`~semantics_cli.model.scene.FrameScene` and
  its camera to plain data: what Blender gets, object by object (mesh in object
  space and its world matrix, Principled BSDF inputs, lights as sun / point /
  area with their power, the camera's lens and sensor). :func:`cycles_settings`
  gives the render settings. Neither imports ``bpy``: they are tested without it.
* :func:`render_cycles` (the bench process) writes that data to a job folder
  (JSON + NPZ), runs a child Python that has ``bpy`` on it, and reads the float
  EXRs back with :mod:`semantics_cli.io.exr`. A child process, because ``bpy``
  bundles its own USD and OpenImageIO and pins ``numpy < 2``: it lives best in
  its own virtual environment (``SCENESEM_BPY_PYTHON`` names its interpreter).
* :func:`main` (the child, ``python -m semantics_cli.tools.bench.cycles_export
  JOB``) imports ``bpy``, builds the scene through its data API and renders it
  with Cycles on the CPU; only the render call is timed.

Units (each checked with Cycles 5.0.1 on a white Lambert plane, direct light
only): a sun's strength is the irradiance on a surface facing it; a point light
of power P and radius r (soft falloff off) has radiance ``P / (4 pi^2 r^2)``; an
area light of power P and area A radiance ``P / (pi A)``; emission strength x
colour is radiance.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time as _time
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from semantics_cli.model.camera import Camera
    from semantics_cli.model.scene import FrameScene, Material

#: Names the interpreter that has ``bpy`` (else the bench's own, when ``bpy`` imports there).
BPY_PYTHON_ENV = "SCENESEM_BPY_PYTHON"

#: Cycles' Gaussian pixel filter of width w samples offsets with density ``exp(-2 (6 x / 3w)^2)``,
#: ``|x| <= 1.5 w`` (intern/cycles/scene/film.cpp widens the Gaussian's range 3x): sigma = w / 4
#: (checked on a rendered step edge). scenesem's has sigma 0.5 px, so w = 2 px.
GAUSSIAN_SIGMA_PER_WIDTH = 1.0 / 4.0
SCENESEM_GAUSSIAN_SIGMA = 0.5
FILTER_WIDTH = SCENESEM_GAUSSIAN_SIGMA / GAUSSIAN_SIGMA_PER_WIDTH

#: Principled BSDF inputs of the grey default material (scenesem's ``Material()``).
_DEFAULT_MATERIAL_NAME = "scenesem_default"


def max_bounces(max_depth: int) -> int:
    """Cycles ``max_bounces`` for scenesem's ``--max-depth``: Cycles' 0 bounces is direct light (one scattering)."""
    return max(0, int(max_depth) - 1)


def cycles_settings(spp: int, max_depth: int, seed: int, threads: int = 2) -> dict:
    """Render settings of one Cycles render: ``scene.cycles`` and ``scene.render`` attributes.

    Unbiased and matched to scenesem's: the same path length, no clamping, no
    glossy filter, caustics on, no denoising, no adaptive sampling, no light
    threshold (Cycles' default 0.01 drops faint light samples), a fixed seed,
    scenesem's Gaussian (sigma 0.5 px). Light tree and path guiding stay at
    Cycles' defaults (on, off).
    """
    b = max_bounces(max_depth)
    return {
        "cycles": {
            "device": "CPU", "samples": int(spp), "seed": int(seed), "use_animated_seed": False,
            "max_bounces": b, "diffuse_bounces": b, "glossy_bounces": b, "transmission_bounces": b,
            "transparent_max_bounces": b, "volume_bounces": 0,
            "sample_clamp_direct": 0.0, "sample_clamp_indirect": 0.0, "blur_glossy": 0.0,
            "caustics_reflective": True, "caustics_refractive": True,
            "use_denoising": False, "use_adaptive_sampling": False, "light_sampling_threshold": 0.0,
            "pixel_filter_type": "GAUSSIAN", "filter_width": FILTER_WIDTH,
        },
        # no persistent data: with it, Cycles 5.0.1 returns the previous image when only samples or seed change
        "render": {"threads_mode": "FIXED", "threads": int(threads), "use_persistent_data": False,
                   "film_transparent": False},
    }  # fmt: skip


def _rigid(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 4x4 matrix with its axes made unit length, and those axes' lengths (the scale it dropped)."""
    m = np.array(m, dtype=np.float64)
    scale = np.linalg.norm(m[:3, :3], axis=0)
    out = m.copy()
    out[:3, :3] = m[:3, :3] / np.where(scale > 0, scale, 1.0)
    return out, scale


def _rgb_power(value: np.ndarray) -> tuple[list[float], float]:
    """Blender's colour (max channel 1) and scalar (energy or strength) whose product is ``value``."""
    value = np.maximum(np.asarray(value, dtype=np.float64), 0.0)
    peak = float(value.max())
    if peak <= 0:
        return [1.0, 1.0, 1.0], 0.0
    return (value / peak).tolist(), peak


def material_inputs(mat: Material, lambert: bool = False) -> dict:
    """Principled BSDF inputs for one scenesem material, as ``render/bsdf.py`` reads it.

    Glass (opacity < 1): smooth, clear transmission of index ``ior`` (the
    diffuse colour does not tint it). Metallic workflow: base colour, metallic,
    roughness, IOR. Specular workflow: F0 = specularColor, as Blender's IOR of
    the brightest channel times a specular tint of the colour; black specular is
    Lambert (Specular IOR Level 0). ``lambert``: every opaque material Lambert.
    Emission: colour x strength = emissiveColor. Clearcoat is ignored, as in scenesem.
    """
    base = np.clip(np.asarray(mat.diffuse_color, dtype=np.float64), 0.0, 1.0)
    eta = float(mat.ior) if mat.ior > 0 else 1.5
    emit_color, emit_strength = _rgb_power(np.asarray(mat.emissive_color, dtype=np.float64))
    d = {"Base Color": [*base.tolist(), 1.0], "Metallic": 0.0, "Roughness": float(np.clip(mat.roughness, 0, 1)),
         "IOR": eta, "Specular IOR Level": 0.5, "Specular Tint": [1.0, 1.0, 1.0, 1.0], "Transmission Weight": 0.0,
         "Coat Weight": 0.0, "Emission Color": [*emit_color, 1.0], "Emission Strength": emit_strength}
    if mat.is_dielectric:
        d.update({"Base Color": [1.0, 1.0, 1.0, 1.0], "Roughness": 0.0, "Transmission Weight": 1.0})
    elif lambert:
        d.update({"Specular IOR Level": 0.0})
    elif mat.use_specular_workflow:
        spec = np.clip(np.asarray(mat.specular_color, dtype=np.float64), 0.0, 1.0)
        peak = float(spec.max())
        if peak <= 0:
            d["Specular IOR Level"] = 0.0
        else:
            root = np.sqrt(min(peak, 0.999))
            d.update({"IOR": float((1 + root) / (1 - root)), "Specular Tint": [*(spec / peak).tolist(), 1.0]})
    else:
        d["Metallic"] = float(np.clip(mat.metallic, 0.0, 1.0))
    return d


def principled_f0(inputs: dict) -> np.ndarray:
    """Blender's Principled F0 of a dielectric (metallic 0) material from its inputs (for tests and notes)."""
    eta = inputs["IOR"]
    return ((eta - 1) / (eta + 1)) ** 2 * 2.0 * inputs["Specular IOR Level"] * np.asarray(inputs["Specular Tint"][:3])


def _light(light, notes: list[str]) -> dict | None:
    """One UsdLux light as a Blender light (units as ``render/lights.py``), or None (a dome: the world)."""
    m, scale = _rigid(light.world_from_light)
    lin = np.maximum(np.asarray(light.radiance, dtype=np.float64), 0.0)
    uniform = float(np.cbrt(abs(np.linalg.det(np.asarray(light.world_from_light)[:3, :3]))))
    if light.kind == "distant":
        # a delta sun of the irradiance scenesem's cone gives (it is NEE-only there: no sun caustics either)
        from semantics_cli.render.lights import DistantLight  # the renderer's own units (parent process only)

        color, strength = _rgb_power(DistantLight(light).perpendicular_irradiance)
        if light.angle:
            notes.append(f"{light.path}: the {light.angle:g} deg sun is a delta sun in Cycles (angle 0): scenesem "
                         "never hits distant lights with scattered rays either, so neither renders sun caustics")
        return {"type": "SUN", "name": light.path, "matrix_world": m.tolist(), "color": color, "energy": strength,
                "angle": 0.0}
    if light.kind == "sphere":
        r = float(light.radius * uniform)
        if light.treat_as_point or r <= 0:
            inten = lin / 4.0 if light.normalize else lin * np.pi * r * r
            color, power = _rgb_power(4.0 * np.pi * inten)  # intensity I = P / (4 pi) at radius 0
            r = 0.0
        else:
            rad = lin / (4.0 * np.pi * r * r) if light.normalize else lin
            color, power = _rgb_power(rad * 4.0 * np.pi**2 * r * r)  # radiance = P / (4 pi^2 r^2)
        return {"type": "POINT", "name": light.path, "matrix_world": m.tolist(), "color": color, "energy": power,
                "radius": r, "use_soft_falloff": False, "normalize": True}
    if light.kind in ("rect", "disk"):
        if light.kind == "rect":
            sx, sy = float(light.width * scale[0]), float(light.height * scale[1])
            area = sx * sy
        else:
            sx, sy = float(2 * light.radius * scale[0]), float(2 * light.radius * scale[1])
            area = np.pi * sx * sy / 4.0
        rad = lin / area if light.normalize else lin
        color, power = _rgb_power(rad * np.pi * area)  # radiance = P / (pi A), one-sided along local -Z
        return {"type": "AREA", "name": light.path, "matrix_world": m.tolist(), "color": color, "energy": power,
                "shape": "RECTANGLE" if light.kind == "rect" else "ELLIPSE", "size": sx, "size_y": sy,
                "spread": float(np.pi), "normalize": True}
    return None


def blender_scene(frame: FrameScene, camera: Camera, notes: list[str], lambert: bool = False) -> dict:
    """What Blender gets for ``frame`` seen through ``camera``: plain data, no ``bpy``.

    Returns
    -------
    dict
        ``objects``: per object with triangles, ``name`` (its path),
        ``matrix_world`` (4x4 list, ``frame.world_from_object``), ``vertices``
        ((v, 3) float64 in object space), ``normals`` (object space or None),
        ``triangles`` ((t, 3) int32), ``material`` (index into ``materials``);
        ``materials``: Principled BSDF inputs (:func:`material_inputs`; the last
        is scenesem's default ``Material()``, for objects without one);
        ``lights``: see :func:`_light`; ``world``: background colour (a dome
        light's radiance, else black); ``camera``: ``type``, ``lens`` (mm),
        ``sensor_fit`` ``HORIZONTAL``, ``sensor_width``/``sensor_height`` (the
        conformed apertures), ``ortho_scale``, ``shift_x``/``shift_y``,
        ``clip_start``/``clip_end``, ``matrix_world``; ``resolution`` (w, h).
        What cannot be mapped is said in ``notes``.
    """
    from semantics_cli.model.scene import flatten_instances

    frame = flatten_instances(frame)  # the peers get every copy's triangles
    from semantics_cli.model.camera import APERTURE_UNIT
    from semantics_cli.model.scene import Material

    mats = [material_inputs(m, lambert) for m in frame.materials]
    mats.append(material_inputs(Material(), lambert))
    default = len(mats) - 1
    objects = []
    order = np.argsort(frame.tri_object, kind="stable")
    starts = np.searchsorted(frame.tri_object[order], np.arange(frame.num_objects + 1))
    for k in range(frame.num_objects):  # loop over objects (prims)
        tris = frame.triangles[order[starts[k]:starts[k + 1]]]
        if tris.shape[0] == 0:
            continue
        used, local_index = np.unique(tris.ravel(), return_inverse=True)
        world = np.asarray(frame.world_from_object[k], dtype=np.float64)
        if not np.isfinite(world).all() or abs(np.linalg.det(world[:3, :3])) < 1e-12:
            world = np.eye(4)
        inv = np.linalg.inv(world)
        verts = frame.vertices[used] @ inv[:3, :3].T + inv[:3, 3]
        normals = None
        if frame.normals is not None:
            n = frame.normals[used] @ world[:3, :3]  # the inverse transpose of object-from-world
            normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        index = int(frame.material_index[k]) if k < len(frame.material_index) else -1
        objects.append({"name": frame.paths[k], "matrix_world": world.tolist(), "vertices": verts,
                        "normals": normals, "triangles": local_index.reshape(-1, 3).astype(np.int32),
                        "material": index if 0 <= index < default else default})
    lights, world = [], [0.0, 0.0, 0.0]
    for light in frame.lights:  # loop over lights
        if light.kind == "dome":
            world = np.maximum(np.asarray(light.radiance, dtype=np.float64), 0.0).tolist()
            continue
        mapped = _light(light, notes)
        if mapped is not None:
            lights.append(mapped)
    rigid_cam, _ = _rigid(camera.world_from_cam)
    ha, va = float(camera.horizontal_aperture), float(camera.vertical_aperture)
    cam = {"type": "ORTHO" if camera.is_orthographic else "PERSP", "lens": float(camera.focal_length),
           "sensor_fit": "HORIZONTAL", "sensor_width": ha, "sensor_height": va,
           "ortho_scale": ha * APERTURE_UNIT,
           # Blender's shift is a fraction of the fitted (horizontal) film size, on both axes
           "shift_x": float(camera.horizontal_offset) / ha, "shift_y": float(camera.vertical_offset) / ha,
           "clip_start": float(camera.near), "clip_end": float(camera.far), "matrix_world": rigid_cam.tolist()}
    return {"objects": objects, "materials": mats, "lights": lights, "world": world, "camera": cam,
            "resolution": [int(camera.width), int(camera.height)]}


# ----------------------------------------------------------------------------- the bench side
def bpy_python(timeout: float = 120.0) -> tuple[str | None, str]:
    """The interpreter that imports ``bpy`` and Blender's version; or None and why not.

    ``SCENESEM_BPY_PYTHON`` when set, else this interpreter when ``bpy`` is on
    its path. Probed in a child process (``bpy`` is never imported here).
    """
    import importlib.util

    python = os.environ.get(BPY_PYTHON_ENV) or (sys.executable if importlib.util.find_spec("bpy") else None)
    if not python:
        return None, f"bpy not found (pip install bpy==5.0.1 into a Python 3.11 venv; {BPY_PYTHON_ENV} names it)"
    probe = "import bpy, sys; sys.stdout.write('\\nBLENDER ' + bpy.app.version_string + '\\n')"
    try:
        res = subprocess.run([python, "-c", probe], capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"{python}: {exc}"
    version = next((ln[8:] for ln in res.stdout.splitlines() if ln.startswith("BLENDER ")), "")
    if res.returncode != 0 or not version:
        last = (res.stderr.strip().splitlines() or [""])[-1]
        return None, f"{python} did not import bpy (exit {res.returncode}): {last[:160]}"
    return python, version


def write_job(folder: Path, scene: dict, renders: list[dict]) -> Path:
    """The child's job: ``job.json`` (scene without arrays, renders) and ``arrays.npz`` (meshes)."""
    from semantics_cli.io.atomic import write_bytes, write_text

    folder.mkdir(parents=True, exist_ok=True)
    arrays, objects = {}, []
    for i, ob in enumerate(scene["objects"]):  # loop over objects
        arrays[f"v{i}"] = np.asarray(ob["vertices"], dtype=np.float32)
        arrays[f"t{i}"] = np.asarray(ob["triangles"], dtype=np.int32)
        if ob["normals"] is not None:
            arrays[f"n{i}"] = np.asarray(ob["normals"], dtype=np.float32)
        objects.append({k: v for k, v in ob.items() if k not in ("vertices", "normals", "triangles")}
                       | {"arrays": i, "has_normals": ob["normals"] is not None})
    buf = BytesIO()
    np.savez(buf, **arrays)
    write_bytes(folder / "arrays.npz", buf.getvalue())
    job = {"scene": {**scene, "objects": objects}, "arrays": str(folder / "arrays.npz"), "renders": renders,
           "result": str(folder / "result.json")}
    write_text(folder / "job.json", json.dumps(job))
    return folder / "job.json"


def render_cycles(frame: FrameScene, camera: Camera, spps: tuple[int, ...], depth: int, seed: int, folder: Path,
                  notes: list[str], python: str, lambert: bool = False, threads: int = 2,
                  timeout: float = 3600.0) -> list[dict]:
    """Render ``frame`` with Cycles once per sample count, in a child ``python`` that has ``bpy``.

    Returns
    -------
    list of dict
        ``spp``, ``seconds`` (the render call alone, after a 1-spp warm-up
        render of the same scene; not the bpy import nor the scene build: it
        does include Cycles' own sync and BVH build), ``warmup_seconds`` (that
        1-spp render: an upper bound of the sync and BVH build),
        ``image`` ((height, width, 3) float64, read back from Blender's float
        EXR) and ``renderer`` (``Blender <version> Cycles CPU``).
    """
    from semantics_cli.io.exr import read_exr_channels

    said: list[str] = []
    scene = blender_scene(frame, camera, said, lambert)
    notes.extend(n for n in dict.fromkeys(said) if n not in notes)  # once per run, not once per render
    renders = [{"settings": cycles_settings(spp, depth, seed, threads), "exr": str(folder / f"spp{spp}_s{seed}.exr"),
                "spp": int(spp)} for spp in spps]
    job = write_job(folder, scene, renders)
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[3])  # the folder holding the semantics_cli package
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    res = subprocess.run([python, "-m", "semantics_cli.tools.bench.cycles_export", str(job)], capture_output=True,
                         text=True, timeout=timeout, env=env)
    if res.returncode != 0:
        tail = " | ".join((res.stderr or res.stdout).strip().splitlines()[-3:])
        raise RuntimeError(f"the Cycles render failed (exit {res.returncode}): {tail[:400]}")
    result = json.loads(Path(job).with_name("result.json").read_text())
    runs = []
    for r, out in zip(renders, result["renders"], strict=True):  # loop over sample counts
        img = read_exr_channels(r["exr"], ["R", "G", "B"]).astype(np.float64)
        runs.append({"spp": r["spp"], "seconds": out["seconds"], "warmup_seconds": out["warmup_seconds"], "image": img,
                     "renderer": f"Blender {result['version']} Cycles CPU"})
    return runs


# ----------------------------------------------------------------------------- the child (bpy)
def _set(target, values: dict) -> None:
    for k, v in values.items():  # loop over a handful of settings
        setattr(target, k, v)


def build_blender_scene(bpy, scene: dict, arrays) -> None:
    """Replace Blender's current scene content with ``scene`` (from :func:`blender_scene`) via the data API."""
    from mathutils import Matrix

    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.render.resolution_x, sc.render.resolution_y = scene["resolution"]
    sc.render.resolution_percentage = 100
    sc.render.pixel_aspect_x = sc.render.pixel_aspect_y = 1.0
    sc.view_settings.view_transform = "Standard"
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.render.image_settings.color_depth = "32"
    sc.render.image_settings.exr_codec = "ZIP"
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*scene["world"], 1.0)
    bg.inputs["Strength"].default_value = 1.0
    sc.world = world
    materials = []
    for i, inputs in enumerate(scene["materials"]):  # loop over materials
        mat = bpy.data.materials.new(f"material_{i}")
        mat.use_nodes = True
        bsdf = mat.node_tree.nodes["Principled BSDF"]
        for name, value in inputs.items():  # loop over inputs
            bsdf.inputs[name].default_value = value
        materials.append(mat)
    for ob in scene["objects"]:  # loop over objects
        i = ob["arrays"]
        verts, tris = arrays[f"v{i}"], arrays[f"t{i}"]
        me = bpy.data.meshes.new(ob["name"])
        me.vertices.add(verts.shape[0])
        me.vertices.foreach_set("co", verts.ravel())
        me.loops.add(tris.size)
        me.loops.foreach_set("vertex_index", tris.ravel())
        me.polygons.add(tris.shape[0])
        me.polygons.foreach_set("loop_start", np.arange(0, tris.size, 3, dtype=np.int32))
        me.update(calc_edges=True)
        if ob["has_normals"]:
            me.polygons.foreach_set("use_smooth", np.ones(tris.shape[0], dtype=bool))
            me.normals_split_custom_set_from_vertices(arrays[f"n{i}"].tolist())
        me.materials.append(materials[ob["material"]])
        obj = bpy.data.objects.new(ob["name"], me)
        obj.matrix_world = Matrix(ob["matrix_world"])
        sc.collection.objects.link(obj)
    for lt in scene["lights"]:  # loop over lights
        data = bpy.data.lights.new(lt["name"], lt["type"])
        data.color = lt["color"]
        data.energy = lt["energy"]
        if lt["type"] == "SUN":
            data.angle = lt["angle"]
        elif lt["type"] == "POINT":
            _set(data, {"shadow_soft_size": lt["radius"], "use_soft_falloff": lt["use_soft_falloff"],
                        "normalize": lt["normalize"]})
        else:
            _set(data, {k: lt[k] for k in ("shape", "size", "size_y", "spread", "normalize")})
        obj = bpy.data.objects.new(lt["name"], data)
        obj.matrix_world = Matrix(lt["matrix_world"])
        sc.collection.objects.link(obj)
    c = scene["camera"]
    cam = bpy.data.cameras.new("camera")
    _set(cam, {k: c[k] for k in ("type", "lens", "sensor_fit", "sensor_width", "sensor_height", "ortho_scale",
                                  "shift_x", "shift_y", "clip_start", "clip_end")})
    obj = bpy.data.objects.new("camera", cam)
    obj.matrix_world = Matrix(c["matrix_world"])
    sc.collection.objects.link(obj)
    sc.camera = obj


def main(argv: list[str] | None = None) -> int:
    """The child: build the job's scene, then per render a 1-spp warm-up and the timed render, saved as EXR."""
    import bpy

    job = json.loads(Path((argv or sys.argv[1:])[0]).read_text())
    arrays = np.load(job["arrays"])
    build_blender_scene(bpy, job["scene"], arrays)
    sc = bpy.context.scene
    out = []
    for r in job["renders"]:  # loop over sample counts
        _set(sc.cycles, r["settings"]["cycles"])
        _set(sc.render, r["settings"]["render"])
        spp = sc.cycles.samples
        sc.cycles.samples = 1
        t0 = _time.perf_counter()
        bpy.ops.render.render()  # warm-up (first render of the process)
        warmup = _time.perf_counter() - t0
        sc.cycles.samples = spp
        t0 = _time.perf_counter()
        bpy.ops.render.render()
        seconds = _time.perf_counter() - t0
        bpy.data.images["Render Result"].save_render(r["exr"])
        out.append({"seconds": seconds, "warmup_seconds": warmup, "threads": sc.render.threads})
    Path(job["result"]).write_text(json.dumps({"version": bpy.app.version_string, "renders": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
