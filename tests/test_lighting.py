"""Closed forms: a plane z = 0 (normal +z) seen by a camera on the z axis.

Expected colours come from `reference.gl_colour` (NumPy, float64) evaluated at the exact
ray-plane intersection of each pixel centre's ray, not from anything jaxphong computes.
"""

import numpy as np
import pytest

import jaxphong as jp
from reference import gl_colour

W, H = 48, 40
EYE_Z = 3.0
FOVY = 50.0


def plane_scene(material, lights, light_model=None, shading="phong", eye_z=EYE_Z,
                specular_model="blinn", back=None):
    quad = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)
    mesh = jp.Mesh(quad, [[0, 1, 2], [0, 2, 3]], normals=np.tile([0.0, 0, 1], (4, 1)))
    data = {
        "image": {"width": W, "height": H},
        "camera": {"eye": [0, 0, eye_z], "target": [0, 0, 0], "up": [0, 1, 0], "fovy_deg": FOVY,
                   "near": 0.5, "far": 10},
        "mesh": {"path": "unused.obj"},
        "shading": shading,
        "specular_model": specular_model,
        "lights": lights,
        "material": material if back is None else {"front": material, "back": back},
        "light_model": light_model or {},
    }
    return jp.scene_from_dict(data, mesh=mesh)


def plane_points(eye_z=EYE_Z):
    """Eye-space intersection of each pixel centre's ray with the plane z = 0 (H*W, 3)."""
    f = 1 / np.tan(np.radians(FOVY) / 2)
    col, row = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    x_ndc = col / W * 2 - 1
    y_ndc = 1 - row / H * 2  # row 0 at the top
    dirs = np.stack([x_ndc * (W / H) / f, y_ndc / f, -np.ones_like(x_ndc)], -1).reshape(-1, 3)
    # The eye is at the origin of eye space and the plane at z_eye = -|eye_z|.
    return dirs * (abs(eye_z) / -dirs[:, 2:3])


def expect(material, lights, light_model=None, eye_z=EYE_Z, specular="blinn", normal_sign=1.0):
    full_material = {**jp._scene.MATERIAL_DEFAULTS, **material}
    full_lights = []
    for l in lights:
        l = {**jp._scene.LIGHT_DEFAULTS, **l}
        p = np.asarray(l["position"], float)
        # world -> eye: the camera looks down -z from (0, 0, eye_z): a translation
        l["position"] = [p[0], p[1], p[2] - eye_z * p[3], p[3]]
        full_lights.append(l)
    lm = {**jp._scene.LIGHT_MODEL_DEFAULTS, **(light_model or {})}
    P = plane_points(eye_z)
    n = np.tile([0.0, 0.0, normal_sign], (len(P), 1))
    return gl_colour(P, n, full_material, full_lights, lm["ambient"], lm["local_viewer"],
                     specular).reshape(H, W, 4)


def check(scene, expected, tol=2e-6):
    image = np.asarray(jp.render(scene))
    assert np.asarray(jp.rasterize_scene(scene).coverage).all()
    np.testing.assert_allclose(image, expected, atol=tol)


@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0, 89.0])
def test_lambert_directional_light_at_known_angle(angle):
    a = np.radians(angle)
    material = {"ambient": [0, 0, 0, 1], "diffuse": [0.9, 0.6, 0.3, 1]}
    lights = [{"position": [np.sin(a), 0, np.cos(a), 0]}]
    scene = plane_scene(material, lights, {"ambient": [0, 0, 0, 1]})
    image = np.asarray(jp.render(scene))
    np.testing.assert_allclose(image[..., :3], np.cos(a) * np.array([0.9, 0.6, 0.3]) + 0 * image[..., :3],
                               atol=2e-6)
    check(scene, expect(material, lights, {"ambient": [0, 0, 0, 1]}))


@pytest.mark.parametrize("k", [(1, 0, 0), (0.5, 0.3, 0), (0.2, 0.1, 0.4), (0, 0, 1)])
def test_attenuation_at_known_distance(k):
    material = {"ambient": [0.2, 0.2, 0.2, 1], "diffuse": [0.5, 0.5, 0.5, 1]}
    lights = [{"position": [0.3, -0.2, 1.5, 1], "ambient": [0.1, 0.1, 0.1, 1], "constant_attenuation": k[0],
               "linear_attenuation": k[1], "quadratic_attenuation": k[2]}]
    scene = plane_scene(material, lights, {"ambient": [0, 0, 0, 1]}, shading="phong")
    check(scene, expect(material, lights, {"ambient": [0, 0, 0, 1]}))
    # the pixel nearest the foot of the light: 1 / (k0 + k1 d + k2 d^2) at d ~= 1.5
    image = np.asarray(jp.render(scene))
    d = 1.5
    peak = image[..., 0].max()
    assert peak == pytest.approx((0.02 + 0.5) / (k[0] + k[1] * d + k[2] * d * d), rel=2e-3)


@pytest.mark.parametrize("cutoff,exponent", [(20.0, 0.0), (35.0, 5.0), (50.0, 30.0)])
def test_spot_cone_edge_and_exponent(cutoff, exponent):
    material = {"ambient": [0, 0, 0, 1], "diffuse": [1, 1, 1, 1]}
    lights = [{"position": [0.2, 0.1, 1.2, 1], "spot_direction": [0, 0, -1], "spot_cutoff": cutoff,
               "spot_exponent": exponent}]
    scene = plane_scene(material, lights, {"ambient": [0, 0, 0, 1]})
    expected = expect(material, lights, {"ambient": [0, 0, 0, 1]})
    assert (expected[..., 0] == 0).mean() > 0.2 and (expected[..., 0] > 0).mean() > 0.05
    # x^30 multiplies float32's relative rounding of x by 30: 2.5e-6 seen at 0.95.
    check(scene, expected, tol=2e-6 * max(1.0, exponent / 10))


@pytest.mark.parametrize("local_viewer", [False, True])
@pytest.mark.parametrize("specular", ["blinn", "phong"])
def test_specular_local_viewer_half_vector(local_viewer, specular):
    material = {"ambient": [0, 0, 0, 1], "diffuse": [0.1, 0.1, 0.1, 1], "specular": [0.8, 0.8, 0.8, 1],
                "shininess": 20}
    lights = [{"position": [0.5, 0.4, 1.0, 1]}]
    lm = {"ambient": [0, 0, 0, 1], "local_viewer": local_viewer}
    scene = plane_scene(material, lights, lm, specular_model=specular)
    expected = expect(material, lights, lm, specular=specular)
    check(scene, expected, tol=1e-5)
    other = expect(material, lights, {**lm, "local_viewer": not local_viewer}, specular=specular)
    assert np.abs(other - expected).max() > 0.05, "local viewer must change the highlight"


@pytest.mark.parametrize("two_side", [False, True])
def test_two_sided_back_faces(two_side):
    front = {"ambient": [0.1, 0, 0, 1], "diffuse": [0.8, 0.2, 0.2, 1]}
    back = {"ambient": [0, 0, 0.1, 1], "diffuse": [0.2, 0.2, 0.8, 1]}
    lights = [{"position": [0.2, 0.3, -1.0, 0]}]  # behind the plane, where the camera is
    lm = {"two_side": two_side, "ambient": [0.2, 0.2, 0.2, 1]}
    scene = plane_scene(front, lights, lm, eye_z=-EYE_Z, back=back)
    fr = jp.rasterize_scene(scene)
    assert not np.asarray(fr.front_facing).any()
    # Seen from -z the eye-space frame is rotated; compare the constant colour directly.
    image = np.asarray(jp.render(scene))
    m = back if two_side else front
    nl = max(np.dot([0, 0, -1.0] if two_side else [0, 0, 1.0], np.array([0.2, 0.3, -1.0]) / np.linalg.norm([0.2, 0.3, -1.0])), 0)
    want = np.array(m["ambient"][:3]) * 0.2 + nl * np.array(m["diffuse"][:3])
    np.testing.assert_allclose(image[..., :3], np.broadcast_to(want, image[..., :3].shape), atol=2e-6)


def test_emission_and_global_ambient_and_alpha():
    material = {"ambient": [0.5, 0.4, 0.3, 1], "diffuse": [0.3, 0.3, 0.3, 0.25], "emission": [0.1, 0.2, 0.05, 1]}
    lights = [{"position": [0, 0, -1, 0], "diffuse": [1, 1, 1, 1]}]  # from behind: no diffuse
    lm = {"ambient": [0.2, 0.4, 0.6, 1]}
    image = np.asarray(jp.render(plane_scene(material, lights, lm)))
    want = np.array([0.1 + 0.5 * 0.2, 0.2 + 0.4 * 0.4, 0.05 + 0.3 * 0.6, 0.25])
    np.testing.assert_allclose(image, np.broadcast_to(want, image.shape), atol=2e-7)


def test_shininess_zero_is_full_specular_where_lit():
    material = {"ambient": [0, 0, 0, 1], "diffuse": [0, 0, 0, 1], "specular": [0.3, 0.3, 0.3, 1], "shininess": 0}
    lights = [{"position": [0.0, 0.0, 1.0, 0]}]
    image = np.asarray(jp.render(plane_scene(material, lights, {"ambient": [0, 0, 0, 1]})))
    np.testing.assert_allclose(image[..., :3], 0.3, atol=1e-7)


def test_clamp_and_unclamped_colour():
    material = {"ambient": [0, 0, 0, 1], "diffuse": [1.0, 0.5, 0.2, 1]}
    lights = [{"position": [0, 0, 1, 0], "diffuse": [3, 3, 3, 1]}]
    scene = plane_scene(material, lights, {"ambient": [0, 0, 0, 1]})
    clamped = np.asarray(jp.render(scene))
    raw = np.asarray(jp.render(scene, clamp=False))
    assert clamped.max() == 1.0 and raw[..., 0].max() == pytest.approx(3.0)
    np.testing.assert_allclose(clamped, np.clip(raw, 0, 1))


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_directional_light_uniform_on_plane_all_shadings(shading):
    material = {"ambient": [0, 0, 0, 1], "diffuse": [0.7, 0.7, 0.7, 1]}
    lights = [{"position": [0.0, 0.6, 0.8, 0]}]
    image = np.asarray(jp.render(plane_scene(material, lights, {"ambient": [0, 0, 0, 1]}, shading=shading)))
    np.testing.assert_allclose(image[..., :3], 0.8 * 0.7, atol=2e-7)
