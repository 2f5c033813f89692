"""Mitsuba 3 exporter of one scenesem frame, and the Mitsuba renders of the ``peers`` section.

:func:`scene_dict` maps a :class:`~semantics_cli.model.scene.FrameScene` and its
camera to a Mitsuba scene dict (meshes as PLY files written by :func:`write_ply`),
:func:`render_mitsuba` renders it at a few sample counts. This module imports
``mitsuba`` (not a dependency of scenesem) at its top: the ``peers`` section
imports it only when Mitsuba is installed.
"""

from __future__ import annotations

import functools
import subprocess
import sys
import time as _time
from pathlib import Path

import mitsuba as mi
import numpy as np

from semantics_cli.io.atomic import write_bytes
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene, flatten_instances
from semantics_cli.render.lights import DistantLight

#: The Mitsuba variants the peers section renders with: CPU without a JIT, and the LLVM JIT (when it loads).
VARIANT = "scalar_rgb"
LLVM_VARIANT = "llvm_ad_rgb"


def write_ply(path: Path, vertices: np.ndarray, normals: np.ndarray | None, triangles: np.ndarray) -> None:
    """A binary little-endian PLY of one triangle mesh (float32 positions/normals, int32 indices)."""
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals is not None else [])
    vtx = np.zeros(vertices.shape[0], dtype=[(n, "<f4") for n in names])
    for i, n in enumerate(names[:3]):
        vtx[n] = vertices[:, i]
    if normals is not None:
        for i, n in enumerate(names[3:]):
            vtx[n] = normals[:, i]
    faces = np.zeros(triangles.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = triangles
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {vtx.size}"]
    header += [f"property float {n}" for n in names]
    header += [f"element face {faces.size}", "property list uchar int vertex_indices", "end_header"]
    write_bytes(path, ("\n".join(header) + "\n").encode("ascii") + vtx.tobytes() + faces.tobytes())


def scene_dict(frame: FrameScene, camera: Camera, spp: int, max_depth: int, seed: int, folder: Path,
               notes: list[str], lambert: bool = False, rfilter: str = "gaussian") -> dict:
    """The frame as a Mitsuba 3 scene dict, mapped as scenesem's renderer reads it.

    Meshes go through PLY files in ``folder`` (one per object); glass ->
    ``dielectric``, the diffuse + GGX lobes -> ``principled``, no material ->
    grey ``diffuse``; lights follow ``render/lights.py``'s units (Mitsuba's sphere
    emitters occlude, scenesem's do not). Depth: Mitsuba counts the camera
    segment, so its ``max_depth`` is scenesem's + 1. ``lambert`` maps every
    opaque material to ``diffuse`` (the units check of the ``peers`` section). ``rfilter``: the film's
    reconstruction filter (Mitsuba's ``gaussian`` default, or ``box``).
    What cannot be mapped is said in ``notes``.
    """
    frame = flatten_instances(frame)  # the peers get every copy's triangles
    def xf(m: np.ndarray):
        return mi.ScalarTransform4f(np.asarray(m, dtype=np.float64).tolist())

    d: dict = {"type": "scene"}
    ha, fl = camera.horizontal_aperture, camera.focal_length
    if camera.is_orthographic or camera.horizontal_offset or camera.vertical_offset:
        notes.append("the camera is orthographic or has film offsets: Mitsuba gets a centred perspective camera")
    pos = camera.world_from_cam[:3, 3]
    fwd = -camera.world_from_cam[:3, 2]
    up = camera.world_from_cam[:3, 1]
    d["camera"] = {
        "type": "perspective", "fov_axis": "x", "fov": float(np.degrees(2.0 * np.arctan(0.5 * ha / fl))),
        "near_clip": float(max(camera.near, 1e-4)), "far_clip": float(camera.far),
        "to_world": mi.ScalarTransform4f().look_at(origin=pos.tolist(), target=(pos + fwd).tolist(), up=up.tolist()),
        "film": {"type": "hdrfilm", "width": int(camera.width), "height": int(camera.height),
                 "rfilter": {"type": rfilter}, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
    }  # fmt: skip
    d["integrator"] = {"type": "path", "max_depth": int(max_depth) + 1, "rr_depth": 4}
    mats = list(frame.materials)
    for k in range(frame.num_objects):  # loop over objects (prims)
        tris = frame.triangles[frame.tri_object == k]
        if tris.shape[0] == 0:
            continue
        used, local = np.unique(tris.ravel(), return_inverse=True)
        ply = folder / f"object_{k:05d}.ply"
        normals = frame.normals[used] if frame.normals is not None else None
        write_ply(ply, frame.vertices[used], normals, local.reshape(-1, 3).astype(np.int32))
        mi_index = int(frame.material_index[k]) if k < len(frame.material_index) else -1
        mat = mats[mi_index] if 0 <= mi_index < len(mats) else None
        shape: dict = {"type": "ply", "filename": str(ply), "face_normals": normals is None}
        if mat is None:
            shape["bsdf"] = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.18, 0.18, 0.18]}}
        elif mat.is_dielectric:
            shape["bsdf"] = {"type": "dielectric", "int_ior": float(mat.ior if mat.ior > 0 else 1.5), "ext_ior": 1.0}
        elif lambert:
            shape["bsdf"] = {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(mat.diffuse_color)}}
        else:
            shape["bsdf"] = {"type": "principled", "base_color": {"type": "rgb", "value": list(mat.diffuse_color)},
                             "roughness": float(mat.roughness), "metallic": float(mat.metallic),
                             "eta": float(mat.ior if mat.ior > 1 else 1.5)}
        if mat is not None and any(c > 0 for c in mat.emissive_color):
            shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": list(mat.emissive_color)}}
        d[f"object_{k}"] = shape
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # Mitsuba's rectangle/disk face +Z, UsdLux ones emit along -Z
    for i, light in enumerate(frame.lights):  # loop over lights
        m = np.asarray(light.world_from_light, dtype=np.float64)
        lin = np.asarray(light.radiance, dtype=np.float64)
        scale = abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0)
        if light.kind == "distant":
            irr = DistantLight(light).perpendicular_irradiance  # the renderer's own units
            d[f"light_{i}"] = {"type": "directional", "direction": (-m[:3, 2]).tolist(),
                               "irradiance": {"type": "rgb", "value": irr.tolist()}}
        elif light.kind == "sphere":
            r = light.radius * scale
            area = 4.0 * np.pi * r * r
            if light.treat_as_point:
                inten = lin / 4.0 if light.normalize else lin * np.pi * r * r
                d[f"light_{i}"] = {"type": "point", "position": m[:3, 3].tolist(),
                                   "intensity": {"type": "rgb", "value": inten.tolist()}}
            else:
                rad = lin / area if light.normalize else lin
                d[f"light_{i}"] = {"type": "sphere", "center": m[:3, 3].tolist(), "radius": float(r),
                                   "emitter": {"type": "area", "radiance": {"type": "rgb", "value": rad.tolist()}},
                                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}}}
        elif light.kind in ("rect", "disk"):
            sx, sy = (light.width / 2, light.height / 2) if light.kind == "rect" else (light.radius, light.radius)
            to_world = m @ np.diag([sx, sy, 1.0, 1.0]) @ flip
            area = (4 * sx * sy if light.kind == "rect" else np.pi * sx * sy) * abs(np.linalg.det(m[:3, :3])) ** (2 / 3)
            rad = lin / area if light.normalize else lin
            d[f"light_{i}"] = {"type": "rectangle" if light.kind == "rect" else "disk", "to_world": xf(to_world),
                               "emitter": {"type": "area", "radiance": {"type": "rgb", "value": rad.tolist()}}}
        elif light.kind == "dome":
            d[f"light_{i}"] = {"type": "constant", "radiance": {"type": "rgb", "value": lin.tolist()}}
    return d


_LLVM_PROBE = (
    "import mitsuba as mi\n"
    f"mi.set_variant({LLVM_VARIANT!r})\n"
    "mi.render(mi.load_dict(mi.cornell_box()), spp=1)\n"
)


@functools.cache
def llvm_available(timeout: float = 300.0) -> tuple[bool, str]:
    """Whether Mitsuba's ``llvm_ad_rgb`` variant renders here, and why not.

    Probed in a child process: Dr.Jit needs an LLVM shared library (it picks the
    newest it finds, or ``DRJIT_LIBLLVM_PATH``), and some LLVM versions abort the
    process while compiling a kernel (LLVM 14/15: 'Cannot select fminimum', on AVX-512 Xeons and AVX2 EPYCs
    alike; Debian's libllvm19 works). Probed once per process.
    """
    try:
        res = subprocess.run([sys.executable, "-c", _LLVM_PROBE], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"the llvm_ad_rgb probe did not finish in {timeout:g} s"
    if res.returncode == 0:
        return True, ""
    lines = [ln for ln in (res.stderr or "").splitlines() if ln.strip()]
    first = next((ln for ln in lines if "LLVM" in ln or "error" in ln.lower()), lines[0] if lines else "")
    return False, f"the llvm_ad_rgb probe failed (exit {res.returncode}): {first.strip()[:160]}"


def render_mitsuba(frame: FrameScene, camera: Camera, spps: tuple[int, ...], depth: int, seed: int, folder: Path,
                   notes: list[str], lambert: bool = False, variant: str = VARIANT,
                   rfilter: str = "gaussian") -> list[dict]:
    """Render ``frame`` with Mitsuba once per sample count.

    Returns
    -------
    list of dict
        ``spp``, ``seconds`` (the render alone, not the scene load), ``image``
        ((height, width, c) float64) and ``renderer`` (name, version, variant).
    """
    mi.set_variant(variant)
    runs = []
    for spp in spps:  # loop over sample counts
        scene = mi.load_dict(scene_dict(frame, camera, spp, depth, seed, folder, notes, lambert, rfilter))
        t0 = _time.perf_counter()
        img = mi.render(scene, spp=spp, seed=seed)
        arr = np.array(img, dtype=np.float64)
        runs.append({"spp": spp, "seconds": _time.perf_counter() - t0,
                     "image": arr.reshape(camera.height, camera.width, -1),
                     "renderer": f"Mitsuba {mi.__version__} {variant}"})
    return runs


def trace_rates(frame: FrameScene, camera: Camera, closest, shadow, folder: Path, notes: list[str],
                repeats: int = 2, variant: str = LLVM_VARIANT) -> dict:
    """Mitsuba's own ray tracer (its Embree, through ``variant``'s wavefront) on scenesem's recorded rays.

    ``closest`` and ``shadow`` are (origins, directions, extents) triples of float32 rows (the peers bench's
    Embree-only bound records them). Returns closest-hit and occlusion rays/s on Mitsuba's own threads
    (``scene.ray_intersect_preliminary`` / ``scene.ray_test`` over the whole batch, evaluated), and on one thread.
    """
    import drjit as dr

    mi.set_variant(variant)
    scene = mi.load_dict(scene_dict(frame, camera, 1, 1, 0, folder, notes))

    def rays(triple):
        o, d, t = triple
        ray = mi.Ray3f(mi.Point3f(o[:, 0], o[:, 1], o[:, 2]), mi.Vector3f(d[:, 0], d[:, 1], d[:, 2]))
        ray.maxt = mi.Float(np.minimum(t, np.float32(3e38)))
        dr.eval(ray)
        return ray

    rc, rs = rays(closest), rays(shadow)

    def seconds(query, ray) -> float:
        best = np.inf
        for _ in range(repeats + 1):  # the first call compiles the kernel
            t0 = _time.perf_counter()
            dr.eval(query(ray))
            dr.sync_thread()
            best = min(best, _time.perf_counter() - t0)
        return best

    threads = dr.thread_count()
    out = {}
    for label, count in (("", threads), ("_1_thread", 1)):  # Mitsuba's pool, then one thread
        dr.set_thread_count(count)
        try:
            c = seconds(lambda r: scene.ray_intersect_preliminary(r).t, rc)
            s = seconds(scene.ray_test, rs)
        finally:
            dr.set_thread_count(threads)
        out[f"mitsuba_closest_rays_per_second{label}"] = closest[0].shape[0] / c if c > 0 else 0.0
        out[f"mitsuba_occlusion_rays_per_second{label}"] = shadow[0].shape[0] / s if s > 0 else 0.0
    out["mitsuba_threads"] = threads
    return out
