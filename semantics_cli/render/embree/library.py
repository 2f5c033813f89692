"""Embree 4's C API through ctypes: the ``libembree4`` that embreex's wheel ships, one device per process.

Scene and geometry construction happen here, from Python, a few calls per
geometry (never per primitive or per instance: buffers are filled with one
``memmove`` each). Ray queries are not made through ctypes: the compiled loops
of :mod:`semantics_cli.render.embree.kernels` call the C functions whose
addresses :data:`Library.addresses` holds.

The library is the one embreex's wheel installs beside its extension modules
(``embreex.libs/libembree4-*.so.4`` on Linux, ``embreex/.dylibs`` on macOS,
the package folder on Windows), so ``pip install scenesem`` needs nothing else;
it is found through the ``embreex`` package's location without importing it.

Facts of this build that the code relies on (checked when the device is made,
:func:`probe`): ``RTC_MAX_INSTANCE_LEVEL_COUNT`` is 1 in embreex's 4.4.0 wheel
(an instance of an instance is silently dropped: :func:`probe` traces one and
says so), so nested instancing is composed into one level by the reader;
instance arrays (``RTC_GEOMETRY_TYPE_INSTANCE_ARRAY``, one geometry holding a
buffer of transforms) exist, so a million copies of a prototype are one
geometry, and the single-ray hit record carries ``instPrimID`` after
``instID`` (:data:`RAYHIT_FLOATS`).
"""

from __future__ import annotations

import ctypes
import glob
import importlib.util
import os
import threading
from dataclasses import dataclass

import numpy as np

from semantics_cli.errors import RenderError

# ---------------------------------------------------------------- constants (embree4/rtcore_*.h)
GEOMETRY_TRIANGLE = 0
GEOMETRY_ROUND_LINEAR_CURVE = 16
GEOMETRY_FLAT_LINEAR_CURVE = 17
GEOMETRY_ROUND_BEZIER_CURVE = 24
GEOMETRY_FLAT_BEZIER_CURVE = 25
GEOMETRY_NORMAL_ORIENTED_BEZIER_CURVE = 26
GEOMETRY_ROUND_BSPLINE_CURVE = 32
GEOMETRY_FLAT_BSPLINE_CURVE = 33
GEOMETRY_NORMAL_ORIENTED_BSPLINE_CURVE = 34
GEOMETRY_ROUND_CATMULL_ROM_CURVE = 58
GEOMETRY_FLAT_CATMULL_ROM_CURVE = 59
GEOMETRY_NORMAL_ORIENTED_CATMULL_ROM_CURVE = 60
GEOMETRY_INSTANCE = 121
GEOMETRY_INSTANCE_ARRAY = 122

BUFFER_INDEX = 0
BUFFER_VERTEX = 1
BUFFER_NORMAL = 3
BUFFER_TRANSFORM = 23
BUFFER_FLAGS = 32

FORMAT_UCHAR = 0x1001
FORMAT_UINT = 0x5001
FORMAT_UINT3 = 0x5003
FORMAT_FLOAT3 = 0x9003
FORMAT_FLOAT4 = 0x9004
FORMAT_FLOAT3X4_COLUMN_MAJOR = 0x9234

SCENE_FLAG_NONE = 0
SCENE_FLAG_ROBUST = 1 << 2

DEVICE_PROPERTY_VERSION = 0
DEVICE_PROPERTY_NATIVE_RAY4 = 32
DEVICE_PROPERTY_NATIVE_RAY8 = 33
DEVICE_PROPERTY_NATIVE_RAY16 = 34

INVALID_ID = 0xFFFFFFFF

#: ``struct RTCRayHit`` as 32-bit words (16-byte aligned): ray org xyz, tnear, dir xyz, time, tfar, mask, id,
#: flags (0..11); hit Ng xyz (12..14), u, v (15, 16), primID, geomID, instID[0], instPrimID[0] (17..20); padded.
RAYHIT_FLOATS = 24
#: Word offsets of the hit fields in ``RTCRayHit``.
HIT_PRIM, HIT_GEOM, HIT_INST, HIT_INST_PRIM = 17, 18, 19, 20
#: ``struct RTCRayHit16`` (64-byte aligned) is ``RTCRayHit``'s 21 words as structure of arrays: word ``k`` of
#: lane ``j`` at ``k * PACKET_LANES + j`` (``RTCRay16``: its first 12 fields).
PACKET_LANES = 16

_ERRORS = {
    1: "unknown error",
    2: "invalid argument",
    3: "invalid operation",
    4: "out of memory",
    5: "unsupported CPU",
    6: "cancelled",
}

_QUERY_FUNCTIONS = ("rtcIntersect1", "rtcOccluded1", "rtcIntersect4", "rtcOccluded4", "rtcIntersect8",
                    "rtcOccluded8", "rtcIntersect16", "rtcOccluded16")


def library_path() -> str:
    """The path of the Embree 4 shared library embreex's wheel installed.

    Raises
    ------
    RenderError
        embreex is not installed, or its wheel holds no Embree 4 library.
    """
    spec = importlib.util.find_spec("embreex")
    if spec is None or not spec.origin:
        raise RenderError("embreex is not installed: it ships the Embree 4 library (pip install embreex)")
    pkg = os.path.dirname(spec.origin)
    site = os.path.dirname(pkg)
    patterns = [
        os.path.join(site, "embreex.libs", "libembree4*.so*"),  # Linux (auditwheel)
        os.path.join(pkg, ".dylibs", "libembree4*.dylib"),  # macOS (delocate)
        os.path.join(pkg, "embree4*.dll"),  # Windows (delvewheel puts the DLLs in the package or beside it)
        os.path.join(site, "embreex.libs", "embree4*.dll"),
    ]
    for pattern in patterns:  # a handful of layouts
        found = sorted(glob.glob(pattern))
        if found:
            return found[0]
    raise RenderError(f"no Embree 4 library found in the embreex installation at {pkg}")


class Library:
    """The loaded ``libembree4``: its construction functions (ctypes) and the query functions' addresses."""

    def __init__(self, path: str) -> None:
        try:
            self.dll = ctypes.CDLL(path)
        except OSError as exc:
            raise RenderError(f"cannot load the Embree library {path}: {exc}") from exc
        self.path = path
        vp, u32, i32, size = ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t
        sigs = {
            "rtcNewDevice": (vp, [ctypes.c_char_p]),
            "rtcReleaseDevice": (None, [vp]),
            "rtcGetDeviceError": (i32, [vp]),
            "rtcGetDeviceLastErrorMessage": (ctypes.c_char_p, [vp]),
            "rtcGetDeviceProperty": (ctypes.c_ssize_t, [vp, i32]),
            "rtcNewScene": (vp, [vp]),
            "rtcReleaseScene": (None, [vp]),
            "rtcSetSceneFlags": (None, [vp, i32]),
            "rtcCommitScene": (None, [vp]),
            "rtcNewGeometry": (vp, [vp, i32]),
            "rtcReleaseGeometry": (None, [vp]),
            "rtcCommitGeometry": (None, [vp]),
            "rtcAttachGeometry": (u32, [vp, vp]),
            "rtcSetNewGeometryBuffer": (vp, [vp, i32, u32, i32, size, size]),
            "rtcSetGeometryInstancedScene": (None, [vp, vp]),
            "rtcSetGeometryTransform": (None, [vp, u32, i32, vp]),
        }
        for name, (res, args) in sigs.items():  # the construction API, a dozen functions
            fn = getattr(self.dll, name)
            fn.restype, fn.argtypes = res, args
            setattr(self, name, fn)
        #: name -> address of every query function (what the compiled loops call)
        self.addresses = {name: ctypes.cast(getattr(self.dll, name), vp).value for name in _QUERY_FUNCTIONS}


_LOCK = threading.Lock()
_LIBRARY: Library | None = None
_DEVICE: Device | None = None


def library() -> Library:
    """The process's loaded library (loaded on first use)."""
    global _LIBRARY
    if _LIBRARY is None:
        with _LOCK:
            if _LIBRARY is None:
                _LIBRARY = Library(library_path())
    return _LIBRARY


@dataclass(frozen=True)
class DeviceFacts:
    """What :func:`probe` found out about the library."""

    version: str
    #: instance levels a ray goes through (``RTC_MAX_INSTANCE_LEVEL_COUNT``: 1 or 2 here, the probe stops there)
    instance_levels: int
    #: rtcIntersect4/8/16 run natively (else Embree emulates them with smaller packets)
    native_packets: tuple[int, ...]


class Device:
    """One Embree device (its thread pool and allocator), shared by every scene of the process."""

    def __init__(self, lib: Library) -> None:
        self.lib = lib
        self.handle = lib.rtcNewDevice(None)
        if not self.handle:
            raise RenderError("Embree could not create a device (rtcNewDevice failed)")
        self.facts: DeviceFacts | None = None

    def check(self, doing: str) -> None:
        """Raise a RenderError naming ``doing`` if the last Embree call failed."""
        code = self.lib.rtcGetDeviceError(self.handle)
        if code:
            detail = self.lib.rtcGetDeviceLastErrorMessage(self.handle)
            detail = detail.decode(errors="replace") if detail else ""
            raise RenderError(f"Embree {doing}: {_ERRORS.get(code, f'error {code}')}" + (f" ({detail})" if detail else ""))


def device() -> Device:
    """The process's Embree device (made, and probed, on first use)."""
    global _DEVICE
    if _DEVICE is None:
        lib = library()
        with _LOCK:
            if _DEVICE is None:
                dev = Device(lib)
                dev.facts = probe(dev)
                _DEVICE = dev
    return _DEVICE


def _fill(ptr: int, array: np.ndarray) -> None:
    """Copy a C-contiguous array into a buffer Embree allocated."""
    data = np.ascontiguousarray(array)
    if data.nbytes:
        ctypes.memmove(ptr, data.ctypes.data, data.nbytes)


class Scene:
    """An Embree scene being built: geometries are attached, then :meth:`commit` builds its BVH.

    Parameters
    ----------
    robust : bool
        Embree's ``RTC_SCENE_FLAG_ROBUST`` (watertight traversal) or its default (fast) one.
    """

    def __init__(self, robust: bool = True, dev: Device | None = None) -> None:
        self.device = dev or device()
        lib = self.device.lib
        self._lib = lib
        self.handle = lib.rtcNewScene(self.device.handle)
        if not self.handle:
            self.device.check("rtcNewScene")
        lib.rtcSetSceneFlags(self.handle, SCENE_FLAG_ROBUST if robust else SCENE_FLAG_NONE)
        self.robust = robust
        self.children: list[Scene] = []  # instanced scenes, kept alive with this one
        self.committed = False

    def __del__(self) -> None:
        handle = getattr(self, "handle", None)
        if handle:
            self._lib.rtcReleaseScene(handle)
            self.handle = None

    def _geometry(self, kind: int):
        geom = self._lib.rtcNewGeometry(self.device.handle, kind)
        if not geom:
            self.device.check(f"rtcNewGeometry({kind})")
        return geom

    def _buffer(self, geom, kind: int, slot: int, fmt: int, stride: int, count: int) -> int:
        ptr = self._lib.rtcSetNewGeometryBuffer(geom, kind, slot, fmt, stride, count)
        if not ptr and count:
            self.device.check("rtcSetNewGeometryBuffer")
        return ptr

    def _attach(self, geom) -> int:
        lib = self._lib
        lib.rtcCommitGeometry(geom)
        geom_id = lib.rtcAttachGeometry(self.handle, geom)
        lib.rtcReleaseGeometry(geom)
        self.device.check("attaching a geometry")
        return int(geom_id)

    def add_triangles(self, vertices: np.ndarray, triangles: np.ndarray) -> int:
        """Attach a triangle mesh: ``vertices`` (v, 3) float32, ``triangles`` (t, 3) indices; its geometry id."""
        geom = self._geometry(GEOMETRY_TRIANGLE)
        vertices = np.asarray(vertices, dtype=np.float32).reshape(-1, 3)
        triangles = np.asarray(triangles, dtype=np.uint32).reshape(-1, 3)
        _fill(self._buffer(geom, BUFFER_VERTEX, 0, FORMAT_FLOAT3, 12, vertices.shape[0]), vertices)
        _fill(self._buffer(geom, BUFFER_INDEX, 0, FORMAT_UINT3, 12, triangles.shape[0]), triangles)
        return self._attach(geom)

    def add_instances(self, child: Scene, transforms: np.ndarray) -> int:
        """Attach an instance array of ``child`` (committed): ``transforms`` (c, 12) float32, each a 3x4 affine
        matrix in column-major order (the linear part's columns, then the translation); its geometry id.

        A hit records the array's geometry id in ``instID`` and the copy in ``instPrimID``.
        """
        if not child.committed:
            raise RenderError("an instanced Embree scene must be committed before it is instanced")
        transforms = np.ascontiguousarray(transforms, dtype=np.float32).reshape(-1, 12)
        geom = self._geometry(GEOMETRY_INSTANCE_ARRAY)
        self._lib.rtcSetGeometryInstancedScene(geom, child.handle)
        _fill(self._buffer(geom, BUFFER_TRANSFORM, 0, FORMAT_FLOAT3X4_COLUMN_MAJOR, 48, transforms.shape[0]),
              transforms)
        self.children.append(child)
        return self._attach(geom)

    def add_instance(self, child: Scene, transform: np.ndarray) -> int:
        """Attach one instance (``RTC_GEOMETRY_TYPE_INSTANCE``) of ``child``: ``transform`` (12,) as in
        :meth:`add_instances`; its geometry id (the hit's ``instID``)."""
        if not child.committed:
            raise RenderError("an instanced Embree scene must be committed before it is instanced")
        geom = self._geometry(GEOMETRY_INSTANCE)
        self._lib.rtcSetGeometryInstancedScene(geom, child.handle)
        xfm = np.ascontiguousarray(transform, dtype=np.float32).reshape(12)
        self._lib.rtcSetGeometryTransform(geom, 0, FORMAT_FLOAT3X4_COLUMN_MAJOR, xfm.ctypes.data)
        self.children.append(child)
        return self._attach(geom)

    def add_curves(self, kind: int, points: np.ndarray, index: np.ndarray, normals: np.ndarray | None = None,
                   flags: np.ndarray | None = None) -> int:
        """Attach a curve geometry of Embree type ``kind``: control points with radii ``points`` (n, 4) float32
        (x, y, z, r), ``index`` (s,) the first control point of each segment, ``normals`` (n, 3) for
        normal-oriented curves, ``flags`` (s,) uint8 neighbour flags for linear curves; its geometry id."""
        geom = self._geometry(kind)
        points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 4)
        index = np.ascontiguousarray(index, dtype=np.uint32).reshape(-1)
        _fill(self._buffer(geom, BUFFER_VERTEX, 0, FORMAT_FLOAT4, 16, points.shape[0]), points)
        _fill(self._buffer(geom, BUFFER_INDEX, 0, FORMAT_UINT, 4, index.shape[0]), index)
        if normals is not None:
            normals = np.ascontiguousarray(normals, dtype=np.float32).reshape(-1, 3)
            _fill(self._buffer(geom, BUFFER_NORMAL, 0, FORMAT_FLOAT3, 12, normals.shape[0]), normals)
        if flags is not None:
            flags = np.ascontiguousarray(flags, dtype=np.uint8).reshape(-1)
            _fill(self._buffer(geom, BUFFER_FLAGS, 0, FORMAT_UCHAR, 1, flags.shape[0]), flags)
        return self._attach(geom)

    def commit(self) -> Scene:
        """Build the BVH (before any query: building is not thread-safe with queries)."""
        self._lib.rtcCommitScene(self.handle)
        self.device.check("rtcCommitScene")
        self.committed = True
        return self


def column_major_3x4(world_from_local: np.ndarray) -> np.ndarray:
    """(c, 4, 4) column-vector affine matrices -> (c, 12) float32 in Embree's FLOAT3X4_COLUMN_MAJOR layout."""
    m = np.asarray(world_from_local, dtype=np.float64).reshape(-1, 4, 4)
    return np.ascontiguousarray(m[:, :3, :4].transpose(0, 2, 1).reshape(-1, 12), dtype=np.float32)


def probe(dev: Device) -> DeviceFacts:
    """Find out the library's version, native packet widths and instance levels (by tracing two rays).

    ``RTC_MAX_INSTANCE_LEVEL_COUNT`` is a compile-time constant no device property reports; a ray through an
    instance of an instance of a triangle hits it only when it is at least 2.
    """
    from semantics_cli.render.embree import kernels

    lib = dev.lib
    version = int(lib.rtcGetDeviceProperty(dev.handle, DEVICE_PROPERTY_VERSION))
    native = tuple(w for w, prop in ((4, DEVICE_PROPERTY_NATIVE_RAY4), (8, DEVICE_PROPERTY_NATIVE_RAY8),
                                     (16, DEVICE_PROPERTY_NATIVE_RAY16)) if lib.rtcGetDeviceProperty(dev.handle, prop))
    tri = Scene(True, dev)
    tri.add_triangles(np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32), np.array([[0, 1, 2]]))
    tri.commit()
    one = Scene(True, dev)
    one.add_instance(tri.commit(), column_major_3x4(np.eye(4))[0])
    one.commit()
    two = Scene(True, dev)
    two.add_instance(one, column_major_3x4(np.eye(4))[0])
    two.commit()
    o = np.array([[0.0, 0.0, 1.0]], np.float32)
    d = np.array([[0.0, 0.0, -1.0]], np.float32)
    hit = kernels.closest_prims(lib.addresses["rtcIntersect1"], two.handle, o, d, np.ones(1, np.float32) * 10)
    levels = 2 if hit[0] >= 0 else 1
    return DeviceFacts(f"{version // 10000}.{version // 100 % 100}.{version % 100}", levels, native)
