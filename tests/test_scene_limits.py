"""Scene input at the edges of what float32 and int32 hold (issue 13, items 7, 8, 11, 15).

Every bad scene file is one SceneError line naming the file and the key, never another
exception; what is accepted renders without NaN, a clamped image lies in [0, 1], and the
odd-but-valid cases (tiny direction vectors, a tiny near plane) agree with Mesa.
"""

import copy
import json
import random

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxphong as jp
import scenes
from test_mesa import assert_matches_mesa

SPOT = jp.example_path("meshes/spot.obj")


def write(tmp_path, data, name="scene.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


def minimal(**extra):
    return {"mesh": {"path": SPOT}, "image": {"width": 32, "height": 32}, **extra}


def refused(tmp_path, data, message):
    path = write(tmp_path, data)
    with pytest.raises(jp.SceneError, match=message) as info:
        jp.load_scene(path)
    text = str(info.value)
    assert text.startswith(path + ": ") and "\n" not in text and "((" not in text and "])" not in text
    return text


# ----------------------------------------------------------------------------- item 7: float32 range

@pytest.mark.parametrize("data,message", [
    (minimal(material={"diffuse": [1e39, 0, 0]}), r"material\.diffuse\[0\]: 1e\+39 is out of range \[-1e\+12, 1e\+12\]"),
    (minimal(light_model={"ambient": [0, -1e13, 0]}), r"light_model\.ambient\[1\]: -1e\+13 is out of range"),
    (minimal(camera={"eye": [0, 0, 1e39]}), r"camera\.eye\[2\]: 1e\+39 is out of range \[-1e\+18, 1e\+18\]"),
    (minimal(lights=[{"position": [1e39, 0, 0, 0]}]), r"lights\[0\]\.position\[0\]: 1e\+39 is out of range"),
    (minimal(lights=[{"position": [1, 0, 0, 1e-30]}]),
     r"lights\[0\]\.position: the light's point xyz / w = \[1e\+30, 0, 0\] is out of range \[-1e\+18, 1e\+18\]"),
    (minimal(lights=[{"spot_direction": [0, 0, -1e19]}]), r"lights\[0\]\.spot_direction\[2\]: -1e\+19 is out of range"),
    (minimal(lights=[{"quadratic_attenuation": 1e39}]),
     r"lights\[0\]\.quadratic_attenuation: 1e\+39 is outside float32's range \[0, 3\.4028235e\+38\]"),
    (minimal(lights=[{"constant_attenuation": -0.5}]),
     r"lights\[0\]\.constant_attenuation: -0\.5 is out of range \[0, 3\.4028235e\+38\]"),
    (minimal(lights=[{"position": [1e-40, 0, 1, 0]}]),
     (r"lights\[0\]\.position\[0\]: 1e-40 is too small for float32: a nonzero number needs a magnitude of "
      r"at least 1\.1754944e-38 \(or write 0\)")),
])
def test_numbers_past_float32_are_refused_naming_key_and_range(tmp_path, data, message):
    refused(tmp_path, data, message)


def test_mesh_vertices_past_the_coordinate_limit_are_refused(tmp_path):
    (tmp_path / "far.obj").write_text("v 0 0 0\nv 1e20 0 0\nv 0 1 0\nf 1 2 3\n")
    refused(tmp_path, {"mesh": {"path": "far.obj"}},
            r"mesh\.path: far\.obj: vertex 2 has coordinate 1e\+20, out of range \[-1e\+18, 1e\+18\]")


@pytest.mark.parametrize("make,name", [
    (lambda: jp.Camera(eye=[0, 0, 1e39]), "Camera.eye"),
    (lambda: jp.Camera(near=float("nan")), "Camera.near"),
    (lambda: jp.Light(position=[0, 0, 1e39, 1]), "Light.position"),
    (lambda: jp.Light(diffuse=np.array([1, 1, np.inf])), "Light.diffuse"),
    (lambda: jp.Material(specular=[2e38, 2e38, 1e39]), "Material.specular"),
    (lambda: jp.Material(shininess=1e300), "Material.shininess"),
    (lambda: jp.LightModel(ambient=[0, 0, -1e40]), "LightModel.ambient"),
])
def test_python_constructors_refuse_values_float32_cannot_hold(make, name):
    with pytest.raises(ValueError, match=name + r": .* is not a finite float32 number"):
        make()


def test_extreme_accepted_values_render_without_nan(tmp_path):
    data = minimal(shading="phong",
                   material={"diffuse": [1e12, -1e12, 0.5], "specular": [1e12, 1e12, 1e12], "shininess": 128},
                   lights=[{"position": [1e18, 1e18, 1e18, 1], "diffuse": [1e12, 1e12, -1e12],
                            "quadratic_attenuation": 3e38, "constant_attenuation": 0},
                           {"position": [0, 0, 1e-18, 1e-18], "linear_attenuation": 1.2e-38,
                            "constant_attenuation": 0},
                           {"position": [0, 0, 1.2e-38, 0]}])
    scene = jp.load_scene(write(tmp_path, data))
    clamped, unclamped = (np.asarray(jp.render(scene, clamp=c)) for c in (True, False))
    assert not np.isnan(unclamped).any() and (clamped[..., 3] > 0).mean() > 0.1
    assert 0 <= clamped.min() and clamped.max() <= 1


# ----------------------------------------------------------------------------- item 7: tiny vectors

def _tiny_scene(shading, scale):
    """spot under a directional light and a spot light; `scale` multiplies the light
    direction, the spot direction and the camera's up (OpenGL uses only their directions)."""
    cam = dict(scenes.CAMERAS["spot"], up=[0, scale, 0])
    data = {"image": {"width": 96, "height": 80}, "camera": cam, "mesh": {"path": SPOT}, "shading": shading,
            "material": scenes.MATERIAL,
            "lights": [{"position": [scale, scale, scale, 0], "ambient": [0.05, 0.05, 0.05, 1]},
                       {"position": [0, 3, 3, 1], "spot_direction": [0, -scale, -scale], "spot_cutoff": 25,
                        "spot_exponent": 8, "diffuse": [0.6, 0.5, 0.4, 1]}]}
    return jp.scene_from_dict(data, source=f"tiny {scale}")


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_tiny_direction_vectors_are_directions(shading):
    # Before: |v|^2 of 1e-20 components underflowed, the camera's up and the light became
    # zero vectors: a blank image, an ignored light.
    tiny, unit = (np.asarray(jp.render(_tiny_scene(shading, s))) for s in (1e-20, 1.0))
    assert (tiny[..., 3] > 0).mean() > 0.1
    np.testing.assert_allclose(tiny, unit, atol=2e-6)


@pytest.mark.parametrize("shading", ["flat", "gouraud"])
def test_tiny_direction_vectors_match_mesa(mesa, shading):
    # Fixed-function OpenGL normalises them (phong is the test's own GLSL shader, whose
    # normalize() in llvmpipe flushes 1e-20^2 to zero: not OpenGL's lighting).
    assert_matches_mesa(mesa, _tiny_scene(shading, 1e-20))


def test_tiny_direction_vectors_have_finite_gradients():
    scene = _tiny_scene("phong", 1e-20)
    # Compiled as one program (op by op, the gradient of a render took a minute).
    grads = jp.filter_jit(eqx.filter_grad(lambda s: jp.render(s).sum()))(scene)
    for leaf in jax.tree.leaves((grads.lights, grads.camera)):
        assert np.isfinite(np.asarray(leaf)).all()
    zero = jax.grad(lambda d: jp._math.normalize(d).sum())(jnp.zeros(3))
    assert np.array_equal(np.asarray(zero), np.zeros(3))


@pytest.mark.parametrize("camera,message", [
    ({"up": [0, 0, 0]}, r"camera\.up: is the zero vector"),
    ({"up": [0, 0, 2]}, r"camera\.up: is parallel to the view direction"),
    ({"eye": [1, 1, 1], "target": [0, 0, 0], "up": [1, 1, 1.00001]},
     r"camera\.up: is too nearly parallel to the view direction \(.* degrees off it\)"),
    ({"eye": [1, 0, 0], "target": [1 + 1e-9, 0, 0]}, r"camera\.target: equals camera\.eye in float32"),
])
def test_degenerate_cameras_are_refused(tmp_path, camera, message):
    refused(tmp_path, minimal(camera=camera), message)


def test_up_nearly_along_the_view_axis_is_fine_when_axis_aligned(tmp_path):
    # Looking almost straight down with up = y: no cancellation, float32 finds the roll.
    scene = jp.load_scene(write(tmp_path, minimal(camera={"eye": [0, 3, 1e-4], "target": [0, 0, 0]})))
    assert (np.asarray(jp.render(scene))[..., 3] > 0).mean() > 0.05


# ----------------------------------------------------------------------------- item 8: near plane

def _teapot_inside(near):
    scene = scenes.make("teapot", "directional", "gouraud", size=(160, 120), light_model={"two_side": True})
    return scene.replace(camera=jp.Camera(eye=[0.5, 1.5, 2.5], target=[0, 1.2, -1], fovy_deg=70,
                                          near=near, far=30))


def test_a_near_plane_float32_cannot_resolve_is_refused(tmp_path):
    refused(tmp_path, minimal(camera={"near": 1e-7}),
            r"camera\.near: 1e-07 is too small for camera\.far = 100: near / far must be at least 2\^-24")
    refused(tmp_path, minimal(camera={"near": 1e-19, "far": 1e-18}), r"camera\.near: 1e-19 is out of range \[1e-18, 1e\+18\]")
    jp.load_scene(write(tmp_path, minimal(camera={"near": 100 * 2.0 ** -24})))


def test_tiny_near_plane_draws_what_mesa_draws(mesa):
    # near = 1e-8 (from Python; a scene file refuses it): every window depth rounds to 1,
    # the far plane's, and Mesa draws nothing. Before: depths interpolated from corners all
    # at 1 came out 1 - 2e-7 and a third of the image was drawn.
    scene = _teapot_inside(1e-8)
    ours, ref = np.asarray(jp.render(scene)), mesa.render(scene)
    assert 0 <= ours.min() and ours.max() <= 1
    assert not (ref[..., 3] > 0).any()
    np.testing.assert_array_equal(ours[..., 3] > 0, ref[..., 3] > 0)
    np.testing.assert_allclose(ours, ref, atol=1e-6)


def test_near_plane_at_the_limit_matches_mesa(mesa):
    assert_matches_mesa(mesa, _teapot_inside(30 * 2.0 ** -24))


def _ground(tmp_path, size):
    S = size
    (tmp_path / f"g{S:g}.obj").write_text(
        f"v {-S} -1 {-S}\nv {S} -1 {-S}\nv {S} -1 {S}\nv {-S} -1 {S}\nf 1 3 2\nf 1 4 3\n")
    return jp.scene_from_dict({
        "mesh": {"path": f"g{S:g}.obj"}, "image": {"width": 160, "height": 120}, "shading": "phong",
        "camera": {"eye": [0.1, 0, 0.2], "target": [0, -0.5, -3], "near": 0.01, "far": 100},
        "lights": [{"position": [0, 2, 0, 1], "quadratic_attenuation": 0.5}],
        "light_model": {"two_side": True}}, base_dir=str(tmp_path), source="ground")


def test_near_clipping_of_triangles_far_larger_than_near(tmp_path):
    # A ground plane of 2e6 units clipped by a near plane at 0.01: interpolating the clipped
    # vertex's w (1e6 to 0.01) left it wrong by ~0.06 in float32, of either sign (a third of
    # the sky was drawn as ground). Within the far plane it is the same picture as a ground
    # of 2e4 units.
    small, huge = (np.asarray(jp.render(_ground(tmp_path, s))) for s in (1e4, 1e6))
    assert 0.5 < (small[..., 3] > 0).mean() < 0.8
    assert ((small[..., 3] > 0) == (huge[..., 3] > 0)).mean() > 0.995


@pytest.mark.parametrize("mesh", ["bunny", "spot", "teapot"])
def test_clamped_gouraud_lies_in_0_1(mesh):
    # Interpolating clamped vertex colours with weights that sum to 1 only to rounding gave
    # 1 + 1 ulp (and up to 1.00013 on the bunny).
    scene = scenes.make(mesh, "directional", "gouraud", size=(160, 128),
                        material={**scenes.MATERIAL, "shininess": 128, "specular": [1, 1, 1, 1]})
    image = np.asarray(jp.render(scene))
    assert image.min() >= 0 and image.max() <= 1


def test_tiny_near_plane_clamped_gouraud_lies_in_0_1():
    image = np.asarray(jp.render(_teapot_inside(1e-6)))
    assert image.min() >= 0 and image.max() <= 1 and (image[..., 3] > 0).mean() > 0.5


# ----------------------------------------------------------------------------- item 11: sizes and parsing

@pytest.mark.parametrize("data,message", [
    (minimal(image={"width": 100000, "height": 100000}), r"image\.width: 100000 is out of range \[1, 16384\]"),
    (minimal(image={"width": 30000, "height": 30000}), r"image\.width: 30000 is out of range \[1, 16384\]"),
    (minimal(image={"width": 16, "height": 10 ** 30}), r"image\.height: 1\.000\.\.\.e\+30 \(31 digits\) is out of range"),
    (minimal(image={"width": 1e30}), r"image\.width: expected a positive integer, got 1e\+30"),
    ('{"mesh": {"path": "%s"}, "material": {"shininess": 1%s}}' % (SPOT, "0" * 400),
     r"material\.shininess: 1\.000\.\.\.e\+400 \(401 digits\) is out of range \[0, 128\]"),
    ('{"mesh": {"path": "%s"}, "material": {"shininess": 1e400}}' % SPOT,
     r"material\.shininess: expected a finite number, got inf"),
    ('{"mesh": {"path": "%s"}, "material": {"shininess": 1%s}}' % (SPOT, "0" * 5000), r"not a usable JSON file"),
    ("[" * 100000 + "]" * 100000, r"the file's top level: nested too deeply to read"),
    ('{"mesh": {"path": "%s"}, "lights": %s}' % (SPOT, "[" * 200 + "]" * 200),
     r"the file's top level: nested more than 64 levels deep"),
    ('{"mesh": {"path": "%s"}, "shading": "flat", "shading": "phong"}' % SPOT, r": shading: appears more than once"),
    ('{"mesh": {"path": "%s"}, "camera": {"near": 1, "near": 2}}' % SPOT, r": camera\.near: appears more than once"),
])
def test_sizes_and_numbers_past_int32_and_float64_are_one_line(tmp_path, data, message):
    refused(tmp_path, data, message)


def test_scene_replace_refuses_an_image_too_large():
    scene = scenes.make("spot", "directional", "gouraud", size=(16, 16))
    with pytest.raises(jp.SceneError, match=r"image width 30000 is out of range \[1, 16384\]"):
        scene.replace(width=30000, height=30000)
    with pytest.raises(jp.SceneError, match="image height must be an integer, got True"):
        scene.replace(height=True)
    assert scene.replace(width=16384).width == 16384
    with pytest.raises(ValueError, match="at most 16384 a side"):
        jp.rasterize(scene.mesh, scene.camera, 30000, 30000)


@pytest.mark.parametrize("size", ["30000x30000", "16385x2", "100000x100000"])
def test_cli_size_past_the_limit_is_one_line(tmp_path, capsys, size):
    from jaxphong.cli import main
    code = main(["--no-cache", "render", "--out", str(tmp_path / "x.png"), "--size", size])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--size: width and height must be at most 16384" in err[0]
    assert not (tmp_path / "x.png").exists()


def test_cli_scene_file_too_large_is_one_line(tmp_path, capsys):
    from jaxphong.cli import main
    path = write(tmp_path, minimal(image={"width": 100000, "height": 100000}))
    code = main(["--no-cache", "render", path, "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "image.width: 100000 is out of range [1, 16384]" in err[0]


# ----------------------------------------------------------------------------- item 15: messages

@pytest.mark.parametrize("data,message", [
    (minimal(lights=[{"spot_cutoff": 90.0000001}]),
     r"lights\[0\]\.spot_cutoff: 90\.0000001 is not in \[0, 90\] and not 180$"),
    (minimal(camera={"fovy_deg": 180}), r"camera\.fovy_deg: 180 is out of range \[1e-06, 179\.9\]$"),
    (minimal(camera={"fovy_deg": 0}), r"camera\.fovy_deg: 0 is out of range \[1e-06, 179\.9\]$"),
    (minimal(camera={"far": 0}), r"camera\.far: 0 is out of range \(0, 1e\+18\]$"),
    (minimal(material={"shininess": 128.00000000000003}), r"material\.shininess: 128\.00000000000003 is out of range \[0, 128\]$"),
    ([1, 2], r": the file's top level: expected an object, got list$"),
    ("null", r": the file's top level: expected an object, got null$"),
    (minimal(image=None), r": image: expected an object, got null$"),
    (minimal(lights=[{"position": "up"}]), r'lights\[0\]\.position: expected a list of 4 numbers, got "up"$'),
    (minimal(lights=[{"diffuse": list(range(1000))}]), r"lights\[0\]\.diffuse: expected a list of 3 or 4 numbers, got \[0, 1, 2, .*\.\.\.$"),
])
def test_messages_say_what_is_there(tmp_path, data, message):
    refused(tmp_path, data, message)


# ----------------------------------------------------------------------------- every bad file: SceneError

_BASE = {
    "image": {"width": 8, "height": 8}, "background": [0, 0, 0, 0],
    "camera": {"eye": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fovy_deg": 45, "near": 0.1, "far": 100},
    "mesh": {"path": "x.obj"}, "shading": "gouraud", "specular_model": "blinn",
    "light_model": {"ambient": [0.2, 0.2, 0.2, 1], "local_viewer": False, "two_side": False},
    "lights": [{"ambient": [0, 0, 0, 1], "diffuse": [1, 1, 1, 1], "specular": [1, 1, 1, 1], "position": [0, 0, 1, 0],
                "spot_direction": [0, 0, -1], "spot_exponent": 0, "spot_cutoff": 180, "constant_attenuation": 1,
                "linear_attenuation": 0, "quadratic_attenuation": 0}],
    "material": {"ambient": [0.2, 0.2, 0.2, 1], "diffuse": [0.8, 0.8, 0.8, 1], "specular": [0, 0, 0, 1],
                 "emission": [0, 0, 0, 1], "shininess": 0},
}
_ODD = [None, True, "", "x" * 500, 0, -0.0, -1, 1e-39, 5e-324, 1e-20, 1e39, 1e308, 10 ** 400, 2 ** 63,
        float("nan"), float("inf"), [], [1], [1, 2, 3], [1, 2, 3, 4, 5], [[1]], {}, {"a": 1}, [None] * 3,
        [1e39] * 3, [1e-20] * 3, [0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1e-30], 179.95, 90.0000001, 180, 16385,
        1e30, 2.0 ** -25, 1e-19]


def _paths(d, prefix=()):
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        yield prefix + (k,)
        yield from _paths(v, prefix + (k,))


def test_any_damaged_scene_is_a_scene_error_of_one_line():
    mesh = jp.load_obj(SPOT)
    rng, paths = random.Random(0), list(_paths(_BASE))
    for _ in range(600):
        data = copy.deepcopy(_BASE)
        for _ in range(rng.choice([1, 1, 2, 3])):
            *parent, last = rng.choice(paths)
            try:
                node = data
                for k in parent:
                    node = node[k]
                node[last] = copy.deepcopy(rng.choice(_ODD))
            except (KeyError, IndexError, TypeError):
                pass
        try:
            jp.scene_from_dict(data, mesh=mesh, source="f.json")
        except jp.SceneError as e:
            assert str(e).startswith("f.json: ") and "\n" not in str(e) and len(str(e)) < 400, str(e)


# The Python constructors refuse what OpenGL refuses (glMaterial / glLight raise
# GL_INVALID_VALUE and keep the old state; gluPerspective needs 0 < near < far), as the
# scene reader does, instead of drawing something else.
@pytest.mark.parametrize("make,message", [
    (lambda: jp.Material(shininess=200.0), r"Material.shininess: 200 is outside OpenGL's range \(must be >= 0 and <= 128\)"),
    (lambda: jp.Material(shininess=-1.0), r"Material.shininess: -1 is outside"),
    (lambda: jp.Light(position=[0, 0, 5, 1], spot_cutoff=120.0), r"Light.spot_cutoff: 120 .* <= 90 or 180"),
    (lambda: jp.Light(position=[[0, 0, 5, 1], [1, 0, 5, 1]], spot_exponent=[2.0, 129.0]),
     r"Light.spot_exponent: 129 is outside"),
    (lambda: jp.Light(position=[0, 0, 5, 1], linear_attenuation=-0.1), r"Light.linear_attenuation: -0.1 is outside"),
    (lambda: jp.Light(position=[[0, 0, 5, 0], [0, 0, 5, 1]], constant_attenuation=0.0),
     r"Light 1: a positional light's constant, linear and quadratic attenuation are all zero"),
    (lambda: jp.Camera(near=0.0), r"Camera.near: 0 is outside gluPerspective's range \(must be > 0\)"),
    (lambda: jp.Camera(near=10.0, far=1.0), r"Camera.far \(1\) must be greater than Camera.near \(10\)"),
    (lambda: jp.Camera(fovy_deg=180.0), r"Camera.fovy_deg: 180 is outside"),
    (lambda: jp.Camera(eye=(1, 2, 3), target=(1, 2, 3)), r"Camera.target equals Camera.eye"),
])
def test_constructors_refuse_what_opengl_refuses(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_constructors_accept_opengl_edges_and_do_not_look_at_traced_values():
    jp.Material(shininess=128.0), jp.Material(shininess=0.0)
    jp.Light(position=[0, 0, 5, 1], spot_cutoff=180.0, spot_exponent=128.0)
    jp.Light(position=[0, 0, 1, 0], constant_attenuation=0.0)  # directional: not attenuated
    # Under jit the values are unknown: built as before (a fit's values are kept in range by
    # their transforms, not by these checks).
    out = jax.jit(lambda s: jp.Material(shininess=s).shininess * 2)(jnp.asarray(300.0))
    assert float(out) == 600.0
