"""Manifold NEE through glass (render/manifold.py): the chains against closed forms and forward tracing, the
estimator against BSDF sampling alone."""

import numpy as np
import pytest

from semantics_cli.model.scene import Light, Material
from semantics_cli.render import RenderConfig, accel, fused, make_accelerator, render_frame, testscenes
from semantics_cli.render.manifold import ManifoldSolver
from semantics_cli.render.testscenes import Mesh
from semantics_cli.render.wavefront import FrameContext

pytestmark = pytest.mark.skipif(not accel.has_embree, reason="needs Embree")

ETA = 1.5
GLASS = Material(path="/glass", opacity=0.0, ior=ETA)
FLOOR = Material(path="/floor", diffuse_color=(0.5, 0.5, 0.5))
#: a sharp metal: BSDF sampling finds the light through the glass often, so the MIS weights matter
METAL = Material(path="/metal", diffuse_color=(0.9, 0.8, 0.6), metallic=1.0, roughness=0.3)


def _shell(radius: float = 1.0, thickness: float = 0.05) -> Mesh:
    """A glass hemisphere shell (smooth normals, the inner surface facing in) standing on the floor."""
    outer = testscenes.uv_sphere(radius, 16, 48, theta_max=np.pi / 2)
    inner = testscenes.uv_sphere(radius - thickness, 16, 48, theta_max=np.pi / 2)
    inner = Mesh(inner.vertices, inner.triangles[:, ::-1].copy(), -inner.normals)
    return Mesh(np.concatenate([outer.vertices, inner.vertices]),
                np.concatenate([outer.triangles, inner.triangles + outer.vertices.shape[0]]),
                np.concatenate([outer.normals, inner.normals]))


def _frame(glass: Mesh, floor_material: Material = FLOOR, light_radius: float = 0.1, radiance: float = 5.0,
           kind: str = "sphere"):
    floor = testscenes.quad(10.0, 10.0)
    floor = Mesh(floor.vertices, floor.triangles, np.tile([0.0, 0.0, 1.0], (floor.vertices.shape[0], 1)))
    # a rect or disk emits towards its local -Z: the default frame faces down onto the floor
    light = Light(path="/bulb", kind=kind, world_from_light=testscenes.translate(1.0, 0.6, 3.0),
                  radiance=(radiance,) * 3, radius=light_radius, width=2 * light_radius, height=2 * light_radius)
    return testscenes.frame_from_meshes([floor, glass], ["/floor", "/glass"], (floor_material, GLASS), [0, 1], [light])


def _solver(frame):
    acc = make_accelerator(frame)
    ctx = FrameContext(frame, testscenes.table_camera(8, 8), RenderConfig(spp=1), acc)
    return acc, ctx, ManifoldSolver(acc, ctx.table, ctx.tri_material, ctx.materials.kind, ctx.materials.ior, True)


def _fresnel(cos_i, eta):
    cos_t = np.sqrt(1.0 - (1.0 - cos_i * cos_i) / (eta * eta))
    r_par = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    return 0.5 * (r_par * r_par + r_perp * r_perp)


def _lanes(seed: int, n: int, spread: float):
    """``n`` floor points within ``spread`` of the origin, their ray lift (1e-4 up), and light points facing down
    on the bulb of :func:`_frame` (with their normals)."""
    rng = np.random.default_rng(seed)
    d = np.zeros((3, n))
    d[:2] = rng.uniform(-spread, spread, (2, n))
    lift = np.zeros((3, n))
    lift[2] = 1e-4
    y, ny = _light_points(rng, n, np.array([1.0, 0.6, 3.0]), 0.1)
    return d, lift, y, ny


def _light_points(rng, n, centre, radius):
    ny = np.stack([rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n), -np.ones(n)])
    ny /= np.linalg.norm(ny, axis=0)
    return centre[:, None] + radius * ny, ny


def test_a_slab_chain_has_the_closed_form_geometry_term_and_transmittance():
    """Through a parallel slab a ray leaves parallel to itself, shifted: rho(theta) = (H - t) tan(theta)
    + t tan(theta'), so d omega / dA on the light's plane is sin(theta) / (rho d rho / d theta) (axial symmetry),
    and the Fresnel transmittances are those of theta and theta' (sin theta = eta sin theta')."""
    t = 0.2
    slab = testscenes.box((8.0, 8.0, t))
    pts = slab.vertices[slab.triangles].reshape(-1, 3)
    nrm = np.cross(pts[1::3] - pts[0::3], pts[2::3] - pts[0::3])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    slab = Mesh(pts, np.arange(pts.shape[0]).reshape(-1, 3), np.repeat(nrm, 3, axis=0))
    _, _, solver = _solver(_frame(slab.transformed(testscenes.translate(0.0, 0.0, 1.0 + t / 2))))
    n = 16
    d, lift, y, ny = _lanes(3, n, 0.8)
    chains = solver.solve(d, lift, y, ny, 4)
    assert chains.ok.all() and (chains.count == 2).all()
    for i in range(n):  # loop over the lanes (closed form per lane)
        rho = np.hypot(*(y[:2, i] - d[:2, i]))
        height = y[2, i] - d[2, i]

        def radial(theta, height=height):
            return (height - t) * np.tan(theta) + t * np.tan(np.arcsin(np.sin(theta) / ETA))

        lo, hi = 0.0, 1.5
        for _ in range(200):  # bisection for theta
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if radial(mid) < rho else (lo, mid)
        theta = 0.5 * (lo + hi)
        theta_t = np.arcsin(np.sin(theta) / ETA)
        drho = (height - t) / np.cos(theta) ** 2 + t * np.cos(theta) / (ETA * np.cos(theta_t)) / np.cos(theta_t) ** 2
        w = np.array([*(np.sin(theta) * (y[:2, i] - d[:2, i]) / rho), np.cos(theta)])
        g = np.sin(theta) / (rho * drho) * abs(w @ ny[:, i]) / abs(w[2])  # the light's tangent plane, not z's
        assert chains.g[i] == pytest.approx(g, rel=1e-6)
        assert np.linalg.norm(chains.w0[:, i] - w) < 1e-7
        transmit = (1.0 - _fresnel(np.cos(theta), ETA)) * (1.0 - _fresnel(np.cos(theta_t), 1.0 / ETA))
        assert chains.choice[i] == pytest.approx(transmit, rel=1e-7)  # (float32 vertices)
        assert chains.throughput[i] == pytest.approx(transmit, rel=1e-7)  # eta^2 in, 1 / eta^2 out


def _refract(w, n, eta):
    """Snell refraction of the travel direction ``w`` (3,) at a surface of normal ``n`` (either side), ``eta`` the
    index behind over the index in front."""
    if w @ n > 0:
        n = -n
    cos_i = -(w @ n)
    k = 1.0 - (1.0 - cos_i * cos_i) / (eta * eta)
    return w / eta + n * (cos_i / eta - np.sqrt(k))


def test_a_shell_chain_refracts_by_snell_and_its_geometry_term_matches_forward_tracing():
    """Chains through a curved shell with interpolated normals: every vertex obeys Snell's law about the
    shading normal there, and G = d omega / dA_y equals the ratio of a small solid angle of directions leaving D,
    traced forward through the shell by Snell's law, to the area they cover on the light's tangent plane."""
    frame = _frame(_shell())
    acc, ctx, solver = _solver(frame)
    n = 8
    d, lift, y, ny = _lanes(5, n, 0.5)
    chains = solver.solve(d, lift, y, ny, 4)
    assert chains.ok.all() and (chains.count == 2).all()
    table = ctx.table

    def trace(origin, w):
        """Forward: two refractions through the shell (Embree hits, interpolated normals), then the plane."""
        o = origin.copy()
        for eta in (ETA, 1.0 / ETA):  # into the glass, out of it
            hit = acc.intersect(o[:, None].astype(np.float32), w[:, None].astype(np.float32), np.float32(10.0))
            assert hit.prim[0] >= 0
            p = (table.p0[:, hit.prim[0]] + table.e1[:, hit.prim[0]] * hit.u[0]
                 + table.e2[:, hit.prim[0]] * hit.v[0]).astype(np.float64)
            p = o + w * ((p - o) @ w)  # on the ray, in float64
            ns = (table.n0[:, hit.prim[0]] + table.dn1[:, hit.prim[0]] * hit.u[0]
                  + table.dn2[:, hit.prim[0]] * hit.v[0]).astype(np.float64)
            w = _refract(w, ns / np.linalg.norm(ns), eta)
            o = p + w * 1e-5
        return o + w * (((y_i - o) @ ny_i) / (w @ ny_i))

    for i in range(n):  # loop over the lanes
        y_i, ny_i = y[:, i], ny[:, i]
        w0 = chains.w0[:, i]
        s = np.cross(w0, [0.0, 0.0, 1.0] if abs(w0[2]) < 0.9 else [1.0, 0.0, 0.0])
        s /= np.linalg.norm(s)
        u = np.cross(w0, s)
        eps = 1e-4
        dirs = [w0, w0 + eps * s, w0 + eps * u]
        dirs = [v / np.linalg.norm(v) for v in dirs]
        p = [trace(d[:, i] + lift[:, i], v) for v in dirs]
        assert np.linalg.norm(p[0] - y_i) < 1e-4  # the chain's direction reaches its light point
        area = np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))
        solid = np.linalg.norm(np.cross(dirs[1] - dirs[0], dirs[2] - dirs[0]))
        assert chains.g[i] == pytest.approx(solid / area, rel=2e-3)


def _render(frame, camera, spp, seeds, manifold_nee):
    out = []
    for seed in range(seeds):  # loop over independent renders
        cfg = RenderConfig(spp=spp, max_depth=6, seed=100 + seed, aovs=frozenset({"beauty"}), manifold_nee=manifold_nee)
        out.append(render_frame(frame, camera, cfg).beauty[..., :3].astype(np.float64))
    return np.array(out)


@pytest.mark.parametrize("kind", ["sphere", "rect"])
def test_manifold_nee_agrees_with_bsdf_sampling_alone_and_is_less_noisy(kind):
    """The floor seen through the shell, lit by a small light through it (E S S D S S L): a sharp metal floor, so
    both strategies make these paths and the MIS weights must add up to 1 on each. MNEE's mean under the shell
    equals BSDF sampling's (with the caustic light paths, the default) within 4 standard errors, at a small
    fraction of its per-pixel variance; a sphere light (sampled by its cone) and a rect (by area)."""
    frame = _frame(_shell(), METAL, light_radius=0.1, radiance=50.0, kind=kind)
    camera = testscenes.look_at_camera((0.3, -0.2, 6.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), width=16, height=12,
                                       vertical_fov_deg=20.0)
    on = _render(frame, camera, 64, 6, True)
    off = _render(frame, camera, 1024, 6, False)
    region = (slice(3, 9), slice(4, 12))  # the floor under the shell
    m_on, m_off = on[:, region[0], region[1]].mean(axis=(1, 2, 3)), off[:, region[0], region[1]].mean(axis=(1, 2, 3))
    se = np.sqrt(m_on.var(ddof=1) / m_on.size + m_off.var(ddof=1) / m_off.size)
    assert m_off.mean() > 0.02  # the region is lit through the glass
    assert abs(m_on.mean() - m_off.mean()) < 4.0 * se
    # per-pixel variance of one render, scaled to the same samples per pixel
    var_on = on[:, region[0], region[1]].var(axis=0, ddof=1).mean() * 64
    var_off = off[:, region[0], region[1]].var(axis=0, ddof=1).mean() * 1024
    assert var_on < 0.3 * var_off


def test_the_knob_costs_nothing_where_there_is_no_glass_and_runs_the_wavefront_where_there_is():
    cfg = RenderConfig(spp=1, manifold_nee=True)
    plain = testscenes.frame_from_meshes([testscenes.quad(4.0, 4.0)], ["/floor"], (FLOOR,), [0], _frame(_shell()).lights)
    camera = testscenes.table_camera(8, 8)
    ctx = FrameContext(plain, camera, cfg, make_accelerator(plain))
    assert ctx.manifold is None and fused.fallback_reason(ctx) is None
    glassy = _frame(_shell())
    ctx = FrameContext(glassy, camera, cfg, make_accelerator(glassy))
    assert ctx.manifold is not None
    assert fused.fallback_reason(ctx) == "manifold NEE (RenderConfig.manifold_nee)"
    off = FrameContext(glassy, camera, RenderConfig(spp=1), make_accelerator(glassy))
    assert off.manifold is None


def test_the_compiled_solve_makes_the_numpy_references_chains(monkeypatch):
    """``manifold_kernels`` (lane by lane) against ``ManifoldSolver._newton_numpy`` / ``_jacobian`` (all lanes at
    once): the same chains, found or not, on a shell whose small triangles make steps leave them (re-projection)."""
    from semantics_cli.render import kernels

    if not kernels.ACTIVE:
        pytest.skip("numba is not installed: the numpy solve is the only one")
    _, _, solver = _solver(_frame(_shell()))
    n = 400
    d, lift, y, ny = _lanes(11, n, 0.9)
    compiled = solver.solve(d, lift, y, ny, 4)
    monkeypatch.setattr(kernels, "ACTIVE", False)
    reference = solver.solve(d, lift, y, ny, 4)
    assert compiled.ok.sum() > 0.8 * n
    assert (compiled.ok == reference.ok).mean() > 0.99  # (a lane at a basin's edge may go either way)
    both = compiled.ok & reference.ok
    assert np.allclose(compiled.first[:, both], reference.first[:, both], rtol=0, atol=1e-7)
    assert np.allclose(compiled.g[both], reference.g[both], rtol=1e-7)
    assert np.allclose(compiled.throughput[both], reference.throughput[both], rtol=1e-9)


def test_the_glass_bounds_prefilter_never_drops_a_segment_that_crosses_glass(monkeypatch):
    """The seed skips segments that meet no glass object's bounding box: on random segments through and past a
    shell, the seeds with the prefilter are exactly those without it."""
    _, _, solver = _solver(_frame(_shell()))
    rng = np.random.default_rng(17)
    n = 4000
    a = rng.uniform(-3.0, 3.0, (3, n))
    a[2] = rng.uniform(0.01, 3.0, n)
    b = rng.uniform(-3.0, 3.0, (3, n))
    lift = np.zeros((3, n))
    lift += (b - a) * 1e-6
    with_filter = solver.seed(a, lift, b, 4)
    assert solver._meets_glass(a + lift, b).mean() < 0.9  # it filters something
    monkeypatch.setattr(solver, "_meets_glass", lambda p, q: np.ones(p.shape[1], dtype=bool))
    without = solver.seed(a, lift, b, 4)
    assert with_filter[3].sum() > 100
    for got, want in zip(with_filter, without, strict=True):
        assert np.array_equal(got, want)


def test_a_render_with_manifold_nee_is_the_same_for_any_worker_count():
    frame = _frame(_shell(), METAL, light_radius=0.1, radiance=50.0)
    camera = testscenes.look_at_camera((0.3, -0.2, 6.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), width=16, height=12,
                                       vertical_fov_deg=20.0)
    images = []
    for workers, batch in ((1, 1 << 18), (2, 1 << 18), (1, 256)):  # tiles over processes, passes in small batches
        cfg = RenderConfig(spp=8, max_depth=6, seed=3, aovs=frozenset({"beauty"}), manifold_nee=True, workers=workers,
                           batch_size=batch)
        images.append(render_frame(frame, camera, cfg).beauty)
    assert np.array_equal(images[0], images[1])
    assert np.array_equal(images[0], images[2])
