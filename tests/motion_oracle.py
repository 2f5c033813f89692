"""An independent oracle of the motion AOV, and the stages the motion tests render.

The oracle reads the stage with the USD API alone (``ComputePointsAtTime``,
``ComputeLocalToWorldTransform``, ``ComputeInstanceTransformsAtTime``,
``Gf.Camera``/``Gf.Frustum``), fan-triangulates every face itself, casts every
pixel centre by brute force (Moller-Trumbore against every triangle), carries
the hit point on its triangle (same barycentrics) to the other time, and
projects it with that time's ``Gf.Frustum`` view and projection matrices.
Nothing of ``semantics_cli`` is used.
"""

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom  # noqa: E402

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)

CUBE_POINTS = [(x, y, z) for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)]
CUBE_COUNTS = [4] * 6
CUBE_INDICES = [0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5]
WIDTH, HEIGHT = 96, 64


def _cube(stage, path, scale=1.0):
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([tuple(scale * c for c in p) for p in CUBE_POINTS])
    m.CreateFaceVertexCountsAttr(CUBE_COUNTS)
    m.CreateFaceVertexIndicesAttr(CUBE_INDICES)
    m.CreateSubdivisionSchemeAttr("none")
    return m


def _grid(n, size, z=0.0):
    """(n+1)^2 points of a size x size grid in the xy plane and its quads."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    pts = np.array([(x, y, z) for y in xs for x in xs])
    quads = [(j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i)
             for j in range(n) for i in range(n)]
    return pts, quads


def build_motion_stage(path, camera_motion=True):
    """Frames 1..3 at 24 tcps: a static wall, a box on animated xforms, a sheet with time-sampled points, a
    box moved by velocities and accelerations (one points sample), a PointInstancer moved by velocities, a
    native instance on an animated xform, and a camera that moves, turns and zooms."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(3)
    stage.SetTimeCodesPerSecond(24)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    wall_pts, wall_quads = _grid(4, 12.0, z=-4.0)  # the camera sees past its edges: background
    wall = UsdGeom.Mesh.Define(stage, "/Wall")
    wall.CreatePointsAttr([tuple(p) for p in wall_pts])
    wall.CreateFaceVertexCountsAttr([4] * len(wall_quads))
    wall.CreateFaceVertexIndicesAttr([i for q in wall_quads for i in q])
    wall.CreateSubdivisionSchemeAttr("none")

    rig = UsdGeom.Xform.Define(stage, "/Rig")
    tr = rig.AddTranslateOp()
    for t, v in ((1, (-2.2, 0.8, 0.0)), (2, (-1.8, 1.1, 0.3)), (3, (-1.3, 1.2, 0.6))):
        tr.Set(Gf.Vec3d(*v), t)
    rot = rig.AddRotateXYZOp()
    for t, v in ((1, (10, 0, 0)), (2, (14, 18, 3)), (3, (18, 40, 5))):
        rot.Set(Gf.Vec3f(*v), t)
    _cube(stage, "/Rig/Box", 1.4)

    sheet_pts, sheet_quads = _grid(3, 2.0)
    sheet = UsdGeom.Mesh.Define(stage, "/Sheet")
    sheet.AddTranslateOp().Set(Gf.Vec3d(2.0, 1.2, 0.5))
    sheet.CreateFaceVertexCountsAttr([4] * len(sheet_quads))
    sheet.CreateFaceVertexIndicesAttr([i for q in sheet_quads for i in q])
    sheet.CreateSubdivisionSchemeAttr("none")
    attr = sheet.CreatePointsAttr()
    for t in (1, 2, 3):
        p = sheet_pts.copy()
        p[:, 2] = 0.4 * np.sin(p[:, 0] * 1.5 + 0.7 * t) * (1 + 0.1 * t)
        p[:, 1] *= 1.0 + 0.08 * t
        attr.Set([tuple(q) for q in p], t)

    vel = _cube(stage, "/Vel", 1.0)
    vel.AddTranslateOp().Set(Gf.Vec3d(-0.5, -1.0, 1.0))
    vel.GetPointsAttr().Set(vel.GetPointsAttr().Get(), 1)  # one sample: the velocities move it
    vel.CreateVelocitiesAttr().Set([(12.0, 6.0, 0.0)] * 8, 1)  # per second: 0.5, 0.25 units per time code
    vel.CreateAccelerationsAttr().Set([(0.0, 0.0, 576.0)] * 8, 1)  # 0.5 dt^2 units at dt time codes

    pi = UsdGeom.PointInstancer.Define(stage, "/PI")
    UsdGeom.Scope.Define(stage, "/PI/Protos")
    _cube(stage, "/PI/Protos/Cube", 1.0)
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/PI/Protos/Cube")])
    pi.CreateProtoIndicesAttr([0, 0])
    pi.CreatePositionsAttr().Set([(1.0, -1.6, 0.0), (2.6, -1.2, 0.8)], 1)
    pi.CreateVelocitiesAttr().Set([(-9.6, 0.0, 0.0), (0.0, 7.2, 0.0)], 1)
    pi.CreateAngularVelocitiesAttr().Set([(0.0, 240.0, 0.0), (120.0, 0.0, 0.0)], 1)  # degrees per second

    proto = stage.CreateClassPrim("/_proto")
    assert proto
    _cube(stage, "/_proto/Geo", 0.8)
    inst = UsdGeom.Xform.Define(stage, "/Inst")
    inst.GetPrim().GetReferences().AddInternalReference("/_proto")
    inst.GetPrim().SetInstanceable(True)
    itr = inst.AddTranslateOp()
    for t, v in ((1, (-3.2, -1.8, 0.0)), (2, (-2.9, -1.6, 0.4)), (3, (-2.5, -1.5, 0.9))):
        itr.Set(Gf.Vec3d(*v), t)

    cam = UsdGeom.Camera.Define(stage, "/Cam")
    ctr = cam.AddTranslateOp()
    crot = cam.AddRotateXYZOp()
    fl = cam.CreateFocalLengthAttr()
    if camera_motion:
        for t, v, r, f in ((1, (0.0, 0.0, 10.0), (0, 0, 0), 30.0), (2, (0.4, 0.15, 9.8), (1, 2, 0.5), 32.0),
                           (3, (0.9, 0.3, 9.5), (2, 4.5, 1.0), 35.0)):
            ctr.Set(Gf.Vec3d(*v), t)
            crot.Set(Gf.Vec3f(*r), t)
            fl.Set(f, t)
    else:
        ctr.Set(Gf.Vec3d(0.0, 0.0, 10.0))
        fl.Set(30.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)  # 36 / 24 = 96 / 64: no conform
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.5, 100.0))
    stage.GetRootLayer().Save()
    return path


# ----------------------------------------------------------------------- the oracle
def _fan(counts, indices):
    """Fan triangles (corner point indices) and their face of every polygon."""
    tris = []
    start = 0
    for c in counts:
        for i in range(1, c - 1):
            tris.append((indices[start], indices[start + i], indices[start + i + 1]))
        start += c
    return np.array(tris, dtype=np.int64)


def _row_points(points, m):
    """Points (n, 3) times a USD row-vector 4x4 matrix."""
    m = np.array(m, dtype=np.float64)
    return points @ m[:3, :3] + m[3, :3]


def oracle_triangles(stage, t):
    """Every rendered triangle at ``t`` as (T, 3, 3) world corners and the object path of each, in a fixed order."""
    tc = Usd.TimeCode(t)
    corners, paths = [], []
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.PointInstancer):
            pi = UsdGeom.PointInstancer(prim)
            xfs = pi.ComputeInstanceTransformsAtTime(tc, tc)
            world = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(tc)
            for target in pi.GetPrototypesRel().GetTargets():
                mesh = UsdGeom.Mesh(stage.GetPrimAtPath(target))
                pts = np.array(mesh.ComputePointsAtTime(tc, tc), dtype=np.float64)
                tri = _fan(mesh.GetFaceVertexCountsAttr().Get(tc), mesh.GetFaceVertexIndicesAttr().Get(tc))
                for k, xf in enumerate(xfs):
                    w = _row_points(pts, xf * world)
                    corners.append(w[tri])
                    paths += [f"{prim.GetPath()}/instance_{k}/{target.name}"] * len(tri)
            continue
        if not prim.IsA(UsdGeom.Mesh) or "/Protos" in str(prim.GetPath()):
            continue
        mesh = UsdGeom.Mesh(prim)
        pts = np.array(mesh.ComputePointsAtTime(tc, tc), dtype=np.float64)
        tri = _fan(mesh.GetFaceVertexCountsAttr().Get(tc), mesh.GetFaceVertexIndicesAttr().Get(tc))
        w = _row_points(pts, UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(tc))
        corners.append(w[tri])
        paths += [str(prim.GetPath())] * len(tri)
    return np.concatenate(corners), np.array(paths)


def oracle_view_projection(stage, t, camera="/Cam"):
    """USD's own (row-vector) view x projection matrix of the camera at ``t``."""
    frustum = UsdGeom.Camera(stage.GetPrimAtPath(camera)).GetCamera(Usd.TimeCode(t)).frustum
    return np.array(frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix(), dtype=np.float64)


def oracle_project(points, vp, width=WIDTH, height=HEIGHT):
    """Pixels (n, 2), x right, y down, and whether in front (w > 0) of world points under ``vp``."""
    h = np.concatenate([points, np.ones((points.shape[0], 1))], axis=1) @ vp
    w = h[:, 3]
    ndc = h[:, :2] / np.where(w > 0, w, 1.0)[:, None]
    px = (ndc[:, 0] + 1.0) * 0.5 * width
    py = (1.0 - ndc[:, 1]) * 0.5 * height
    return np.stack([px, py], axis=1), w > 0


def oracle_cast(corners, vp, width=WIDTH, height=HEIGHT, chunk=1 << 22):
    """Brute-force pixel-centre hits: (h*w,) triangle index (-1: none) and barycentrics u, v.

    Pixels are cast in blocks of about ``chunk`` (pixel, triangle) pairs, so a few thousand triangles stay
    within a few hundred MB."""
    ys, xs = np.divmod(np.arange(width * height), width)
    ndc = np.stack([(xs + 0.5) * 2.0 / width - 1.0, 1.0 - (ys + 0.5) * 2.0 / height], axis=1)
    step = max(1, chunk // max(1, len(corners)))
    parts = [_cast_block(corners, ndc[i:i + step], vp) for i in range(0, len(ndc), step)]  # loop over blocks
    return tuple(np.concatenate(p) for p in zip(*parts, strict=True))


def _cast_block(corners, ndc, vp):
    """:func:`oracle_cast` for the pixel centres ``ndc`` (n, 2)."""
    inv = np.linalg.inv(vp)

    def unproject(z):
        h = np.concatenate([ndc, np.full((ndc.shape[0], 1), z), np.ones((ndc.shape[0], 1))], axis=1) @ inv
        return h[:, :3] / h[:, 3:]

    o = unproject(-1.0)
    d = unproject(1.0) - o
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    e1, e2 = b - a, c - a  # (T, 3)
    pvec = np.cross(d[:, None, :], e2[None])  # (P, T, 3)
    det = np.einsum("ptk,tk->pt", pvec, e1)
    ok = np.abs(det) > 1e-12
    inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = o[:, None, :] - a[None]
    u = np.einsum("ptk,ptk->pt", tvec, pvec) * inv_det
    qvec = np.cross(tvec, e1[None])
    v = np.einsum("pk,ptk->pt", d, qvec) * inv_det
    dist = np.einsum("tk,ptk->pt", e2, qvec) * inv_det
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (dist > 0) & (dist <= 1)
    dist = np.where(hit, dist, np.inf)
    tri = np.argmin(dist, axis=1)
    rows = np.arange(tri.size)
    got = np.isfinite(dist[rows, tri])
    return np.where(got, tri, -1), u[rows, tri], v[rows, tri]


def oracle_flow(stage, t, other):
    """The oracle's flow from ``t`` to ``other``: (h*w, 2) pixels, the hit object's path per pixel ('' none)."""
    corners, paths = oracle_triangles(stage, t)
    other_corners, other_paths = oracle_triangles(stage, other)
    assert (paths == other_paths).all()
    vp, vp_other = oracle_view_projection(stage, t), oracle_view_projection(stage, other)
    tri, u, v = oracle_cast(corners, vp)
    hit = tri >= 0
    flow = np.zeros((tri.size, 2))
    c = corners[tri[hit]]
    co = other_corners[tri[hit]]
    uu, vv = u[hit, None], v[hit, None]
    p = c[:, 0] + uu * (c[:, 1] - c[:, 0]) + vv * (c[:, 2] - c[:, 0])
    po = co[:, 0] + uu * (co[:, 1] - co[:, 0]) + vv * (co[:, 2] - co[:, 0])
    here, _ = oracle_project(p, vp)
    there, _ = oracle_project(po, vp_other)
    flow[hit] = there - here
    names = np.where(hit, paths[np.maximum(tri, 0)], "")
    return flow, names


def interior(names, width=WIDTH, height=HEIGHT):
    """(h*w,) bool: pixels whose 3x3 neighbourhood shows the same object (not background)."""
    grid = names.reshape(height, width)
    same = np.zeros_like(grid, dtype=bool)
    same[1:-1, 1:-1] = grid[1:-1, 1:-1] != ""
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            same[1:-1, 1:-1] &= grid[1 + dy:height - 1 + dy, 1 + dx:width - 1 + dx] == grid[1:-1, 1:-1]
    return same.reshape(-1)


def oracle_occlusion(stage, t, other, tolerance=1e-3, width=WIDTH, height=HEIGHT, camera="/Cam"):
    """The oracle's occlusion from ``t`` to ``other``: (h*w,) bool, True where the carried point is off the
    image or behind the camera at ``other``, or a triangle other than its own crosses the segment from that
    camera's centre to it (nearer than ``1 - tolerance`` of the way). Background pixels are False."""
    corners, _ = oracle_triangles(stage, t)
    other_corners, _ = oracle_triangles(stage, other)
    vp, vp_other = oracle_view_projection(stage, t), oracle_view_projection(stage, other)
    tri, u, v = oracle_cast(corners, vp, width, height)
    hit = np.flatnonzero(tri >= 0)
    co = other_corners[tri[hit]]
    uu, vv = u[hit, None], v[hit, None]
    p = co[:, 0] + uu * (co[:, 1] - co[:, 0]) + vv * (co[:, 2] - co[:, 0])
    pix, front = oracle_project(p, vp_other, width, height)
    inside = front & (pix[:, 0] >= 0) & (pix[:, 0] < width) & (pix[:, 1] >= 0) & (pix[:, 1] < height)
    eye = np.array(UsdGeom.Camera(stage.GetPrimAtPath(camera)).GetCamera(Usd.TimeCode(other)).frustum
                   .GetPosition())
    d = p - eye
    a, b, c = other_corners[:, 0], other_corners[:, 1], other_corners[:, 2]
    e1, e2 = b - a, c - a
    pvec = np.cross(d[:, None, :], e2[None])
    det = np.einsum("ptk,tk->pt", pvec, e1)
    ok = np.abs(det) > 1e-12
    inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = eye[None, None, :] - a[None]
    uu2 = np.einsum("ptk,ptk->pt", tvec, pvec) * inv_det
    qvec = np.cross(tvec, e1[None])
    vv2 = np.einsum("pk,ptk->pt", d, qvec) * inv_det
    dist = np.einsum("tk,ptk->pt", e2, qvec) * inv_det
    blocks = ok & (uu2 >= 0) & (vv2 >= 0) & (uu2 + vv2 <= 1) & (dist > 0) & (dist < 1.0 - tolerance)
    blocks[np.arange(hit.size), tri[hit]] = False  # its own triangle
    out = np.zeros(tri.size, dtype=bool)
    out[hit] = ~inside | blocks.any(axis=1)
    return out


def boundary(mask, width=WIDTH, height=HEIGHT):
    """(h*w,) bool: pixels with a 3x3 neighbour of another value of ``mask`` (edges of the occluded regions)."""
    grid = mask.reshape(height, width)
    pad = np.pad(grid, 1, mode="edge")
    out = np.zeros_like(grid, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out |= pad[1 + dy:height + 1 + dy, 1 + dx:width + 1 + dx] != grid
    return out.reshape(-1)
