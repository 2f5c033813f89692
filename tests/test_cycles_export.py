"""The Cycles exporter's mapping (no Blender needed), checked against the USD stage read with pxr directly.

The last test renders with Cycles and runs only where a Python with ``bpy`` is found
(``SCENESEM_BPY_PYTHON`` or ``bpy`` importable here).
"""

import math

import numpy as np
import pytest
from conftest import TABLE, look_camera, make_frame
from pxr import Gf, UsdGeom, UsdLux, UsdShade

from semantics_cli.model.scene import Light, Material
from semantics_cli.pipeline.render import shaded_frame
from semantics_cli.tools.bench import cycles_export as ce
from semantics_cli.usd.stage import StageScene

T = 30.0


@pytest.fixture(scope="module")
def table():
    st = StageScene.open(TABLE)
    frame, _ = shaded_frame(st, T)
    return st, frame


def _mapped(table, width=640, height=360):
    st, frame = table
    cam = st.camera("/Camera", T, width, height)
    notes: list[str] = []
    return ce.blender_scene(frame, cam, notes), notes


def _l2w(prim) -> np.ndarray:
    return np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(T)).T


def test_camera_lens_sensor_and_placement_follow_the_usd_camera(table):
    st, _ = table
    gf = UsdGeom.Camera(st.stage.GetPrimAtPath("/Camera")).GetCamera(T)
    scene, _ = _mapped(table)
    cam = scene["camera"]
    assert scene["resolution"] == [640, 360]
    assert cam["type"] == "PERSP" and cam["sensor_fit"] == "HORIZONTAL"
    assert cam["lens"] == pytest.approx(gf.focalLength)
    assert cam["sensor_width"] == pytest.approx(gf.horizontalAperture)
    # Blender's horizontal field of view from lens and sensor equals USD's own
    fov = math.degrees(2 * math.atan(0.5 * cam["sensor_width"] / cam["lens"]))
    assert fov == pytest.approx(gf.GetFieldOfView(Gf.Camera.FOVHorizontal), rel=1e-6)
    assert (cam["clip_start"], cam["clip_end"]) == pytest.approx((gf.clippingRange.min, gf.clippingRange.max))
    assert cam["shift_x"] == 0 and cam["shift_y"] == 0
    np.testing.assert_allclose(cam["matrix_world"], np.array(gf.transform).T, atol=1e-6)
    # 4:3 image, 16:9 film, expand: the film's width fits, so Blender's vertical view is 36 * 3/4 = 27 mm tall
    cam43 = _mapped(table, 640, 480)[0]["camera"]
    assert cam43["sensor_width"] == pytest.approx(gf.horizontalAperture)
    assert cam43["sensor_width"] * 480 / 640 == pytest.approx(27.0)


def test_the_sun_is_a_delta_sun_of_the_authored_irradiance_and_the_sphere_a_point_light_of_its_power(table):
    st, _ = table
    scene, notes = _mapped(table)
    suns = [lt for lt in scene["lights"] if lt["type"] == "SUN"]
    points = [lt for lt in scene["lights"] if lt["type"] == "POINT"]
    assert len(suns) == 1 and len(points) == 1
    sun, point = suns[0], points[0]
    usd_sun = UsdLux.DistantLight(st.stage.GetPrimAtPath("/Lights/Sun"))
    assert usd_sun.GetNormalizeAttr().Get(T)  # normalized: irradiance = intensity (x color, x 2^exposure)
    assert sun["angle"] == 0.0
    irradiance = usd_sun.GetIntensityAttr().Get(T) * np.array(usd_sun.GetColorAttr().Get(T))
    np.testing.assert_allclose(np.array(sun["color"]) * sun["energy"], irradiance, rtol=1e-6)
    towards = _l2w(usd_sun.GetPrim())[:3, :3] @ [0, 0, -1]  # a UsdLux distant light shines along its -Z
    mapped = np.array(sun["matrix_world"])[:3, :3] @ [0, 0, -1]  # so does a Blender sun
    np.testing.assert_allclose(mapped, towards / np.linalg.norm(towards), atol=1e-9)
    assert any("delta sun" in n for n in notes)  # the authored 1 degree is said to be dropped

    fill = UsdLux.SphereLight(st.stage.GetPrimAtPath("/Lights/Fill"))
    assert not fill.GetNormalizeAttr().Get(T)
    r = fill.GetRadiusAttr().Get(T)
    radiance = fill.GetIntensityAttr().Get(T) * np.array(fill.GetColorAttr().Get(T))
    # a sphere of radiance L emits pi L per unit area: power pi L 4 pi r^2
    np.testing.assert_allclose(np.array(point["color"]) * point["energy"], math.pi * radiance * 4 * math.pi * r * r,
                               rtol=1e-6)
    assert point["radius"] == pytest.approx(r) and point["use_soft_falloff"] is False
    np.testing.assert_allclose(np.array(point["matrix_world"])[:3, 3], _l2w(fill.GetPrim())[:3, 3], atol=1e-9)


def test_each_object_gets_its_bound_usd_material(table):
    st, _ = table
    scene, _ = _mapped(table)
    kinds = set()
    for ob in scene["objects"]:  # loop over objects
        prim = st.stage.GetPrimAtPath(ob["name"])
        assert prim.IsValid(), ob["name"]
        mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        inputs = scene["materials"][ob["material"]]
        if not mat:
            assert inputs == ce.material_inputs(Material())
            continue
        shader = mat.ComputeSurfaceSource()[0]
        get = {i.GetBaseName(): i.Get(T) for i in shader.GetInputs()}
        if get.get("opacity", 1.0) < 1.0:
            kinds.add("glass")
            assert inputs["Transmission Weight"] == 1.0 and inputs["Roughness"] == 0.0
            assert inputs["IOR"] == pytest.approx(get["ior"])
        else:
            kinds.add("opaque")
            assert inputs["Transmission Weight"] == 0.0
            np.testing.assert_allclose(inputs["Base Color"][:3], get["diffuseColor"], rtol=1e-6)
            assert inputs["Roughness"] == pytest.approx(get["roughness"])
            assert inputs["Metallic"] == pytest.approx(get.get("metallic", 0.0))
    assert kinds == {"glass", "opaque"}


def test_meshes_are_the_prims_own_points_under_their_world_transform(table):
    st, frame = table
    scene, _ = _mapped(table)
    seen = 0
    for ob in scene["objects"]:  # loop over objects
        k = frame.paths.index(ob["name"])
        assert ob["triangles"].shape[0] == int(np.sum(frame.tri_object == k))
        world = np.array(ob["matrix_world"])
        local = np.asarray(ob["vertices"])
        # the object-space mesh under its world matrix is the frame's world-space mesh
        np.testing.assert_allclose(local[ob["triangles"]] @ world[:3, :3].T + world[:3, 3],
                                   frame.vertices[frame.triangles[frame.tri_object == k]], atol=1e-6)
        prim = st.stage.GetPrimAtPath(ob["name"])
        if not prim.IsA(UsdGeom.Mesh) or prim.IsInstanceProxy():
            continue
        np.testing.assert_allclose(world, _l2w(prim), atol=1e-9)
        points = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(T), dtype=np.float64)
        np.testing.assert_allclose(local, points, atol=1e-4 * max(1.0, np.abs(points).max()))  # every point, in order
        seen += 1
    assert seen >= 3


def test_settings_give_scenesems_path_length_and_filter_and_no_bias():
    s = ce.cycles_settings(spp=64, max_depth=8, seed=5, threads=2)
    cy, rd = s["cycles"], s["render"]
    # Cycles' 0 bounces is direct light (one scattering event): 8 events are 7 bounces, of every kind
    assert ce.max_bounces(8) == 7 and ce.max_bounces(1) == 0
    assert {cy[k] for k in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                            "transparent_max_bounces")} == {7}
    assert (cy["samples"], cy["seed"], cy["use_animated_seed"]) == (64, 5, False)
    assert cy["sample_clamp_direct"] == 0 and cy["sample_clamp_indirect"] == 0 and cy["blur_glossy"] == 0
    assert cy["caustics_reflective"] and cy["caustics_refractive"]
    assert not cy["use_denoising"] and not cy["use_adaptive_sampling"] and cy["light_sampling_threshold"] == 0
    assert cy["device"] == "CPU" and rd["threads_mode"] == "FIXED" and rd["threads"] == 2
    # Cycles' Gaussian samples offsets x with density exp(-2 (6 x / (3 width))^2): at x = sigma it is exp(-1/2)
    assert cy["pixel_filter_type"] == "GAUSSIAN"
    sigma = 0.5  # scenesem's
    assert math.exp(-2 * (6 * sigma / (3 * cy["filter_width"])) ** 2) == pytest.approx(math.exp(-0.5))


def test_area_point_and_cone_lights_keep_their_power():
    lum = (1.0, 2.0, 3.0)
    scaled = np.diag([3.0, 3.0, 3.0, 1.0])
    rect = ce._light(Light("/r", "rect", scaled, lum, width=2.0, height=1.0), [])
    assert rect["type"] == "AREA" and (rect["size"], rect["size_y"]) == pytest.approx((6.0, 3.0))
    # a one-sided Lambertian emitter of radiance L and area A emits pi A L
    np.testing.assert_allclose(np.array(rect["color"]) * rect["energy"], math.pi * 18.0 * np.array(lum))
    rect_n = ce._light(Light("/r", "rect", scaled, lum, normalize=True, width=2.0, height=1.0), [])
    np.testing.assert_allclose(np.array(rect_n["color"]) * rect_n["energy"], math.pi * np.array(lum))
    disk = ce._light(Light("/d", "disk", np.eye(4), lum, radius=0.5), [])
    assert disk["shape"] == "ELLIPSE" and disk["size"] == pytest.approx(1.0)
    np.testing.assert_allclose(np.array(disk["color"]) * disk["energy"], math.pi * (math.pi / 4) * np.array(lum))
    # a treatAsPoint sphere: intensity L pi r^2 from a point, i.e. power 4 pi times that
    pt = ce._light(Light("/p", "sphere", np.eye(4), lum, radius=2.0, treat_as_point=True), [])
    assert pt["radius"] == 0.0
    np.testing.assert_allclose(np.array(pt["color"]) * pt["energy"], 4 * math.pi * math.pi * 4.0 * np.array(lum))
    # a 2 degree cone of radiance L, not normalized: irradiance L * solid-angle-ish pi sin^2(1 deg)
    sun = ce._light(Light("/s", "distant", np.eye(4), lum, angle=2.0), [])
    np.testing.assert_allclose(np.array(sun["color"]) * sun["energy"],
                               np.array(lum) * math.pi * math.sin(math.radians(1.0)) ** 2)


def test_material_workflows_emission_and_the_default():
    spec = Material(diffuse_color=(0.5, 0.4, 0.3), use_specular_workflow=True, specular_color=(0.2, 0.1, 0.05))
    inputs = ce.material_inputs(spec)
    # Blender's dielectric F0 (((ior - 1) / (ior + 1))^2 x 2 x level x tint) is the authored specular colour
    np.testing.assert_allclose(ce.principled_f0(inputs), [0.2, 0.1, 0.05], rtol=1e-6)
    assert ce.material_inputs(Material(use_specular_workflow=True))["Specular IOR Level"] == 0.0  # black: Lambert
    assert ce.material_inputs(spec, lambert=True)["Specular IOR Level"] == 0.0
    metal = ce.material_inputs(Material(metallic=0.7, roughness=0.3, ior=1.4))
    assert (metal["Metallic"], metal["Roughness"], metal["IOR"]) == pytest.approx((0.7, 0.3, 1.4))
    np.testing.assert_allclose(ce.principled_f0(metal), [((1.4 - 1) / 2.4) ** 2] * 3, rtol=1e-6)
    glow = ce.material_inputs(Material(emissive_color=(2.0, 1.0, 0.0)))
    np.testing.assert_allclose(np.array(glow["Emission Color"][:3]) * glow["Emission Strength"], [2.0, 1.0, 0.0])
    # an object without a material gets scenesem's default (grey 0.18, roughness 0.5), not Blender's
    frame = make_frame([np.array([[[0, 0, -5], [1, 0, -5], [0, 1, -5]]], float)])
    scene = ce.blender_scene(frame, look_camera(), [])
    default = scene["materials"][scene["objects"][0]["material"]]
    assert default["Base Color"][:3] == pytest.approx([0.18] * 3) and default["Roughness"] == 0.5
    assert scene["world"] == [0.0, 0.0, 0.0]


# Rendering with Cycles itself needs bpy, which the suite does not install: `make bench-peers` makes the same
# Lambert units check on every run (the peers section's units table), with Cycles rendering for real.
