"""Scene files: defaults, round trips, and one readable error per kind of bad input."""

import json

import numpy as np
import pytest

import jaxphong as jp

SPOT = jp.example_path("meshes/spot.obj")


def write(tmp_path, data, name="scene.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return str(path)


def minimal(**extra):
    return {"mesh": {"path": SPOT}, **extra}


def test_defaults_are_opengls(tmp_path):
    s = jp.load_scene(write(tmp_path, minimal()))
    np.testing.assert_allclose(s.material.diffuse, [0.8, 0.8, 0.8, 1])
    np.testing.assert_allclose(s.material.ambient, [0.2, 0.2, 0.2, 1])
    np.testing.assert_allclose(s.light_model.ambient, [0.2, 0.2, 0.2, 1])
    np.testing.assert_allclose(s.lights.position, [[0, 0, 1, 0]])
    assert s.lights.count == 1 and float(s.lights.spot_cutoff[0]) == 180
    assert (s.width, s.height, s.shading, s.specular_model) == (256, 256, "gouraud", "blinn")


def test_every_light_defaults_to_white_and_colours_take_three_numbers(tmp_path):
    s = jp.load_scene(write(tmp_path, minimal(lights=[{}, {"ambient": [0.1, 0.2, 0.3]}])))
    np.testing.assert_allclose(s.lights.diffuse, [[1, 1, 1, 1]] * 2)
    np.testing.assert_allclose(s.lights.ambient[1], [0.1, 0.2, 0.3, 1])


def test_round_trip(tmp_path):
    data = minimal(shading="phong", specular_model="phong", image={"width": 64, "height": 48},
                   light_model={"two_side": True, "local_viewer": True},
                   lights=[{"position": [1, 2, 3, 1], "spot_cutoff": 30, "spot_exponent": 4,
                            "linear_attenuation": 0.5}],
                   material={"front": {"shininess": 12}, "back": {"diffuse": [0.1, 0.2, 0.3, 0.5]}})
    first = jp.load_scene(write(tmp_path, data))
    out = tmp_path / "again.json"
    jp.save_scene(first, out)
    second = jp.load_scene(out)
    assert jp.scene_to_dict(first) == jp.scene_to_dict(second)
    np.testing.assert_array_equal(np.asarray(jp.render(first)), np.asarray(jp.render(second)))


BAD = [
    ({"mesh": {"path": SPOT}, "colour": 1}, r"colour: unknown key"),
    (minimal(material={"diffuse": [1, 2]}), r"material\.diffuse: expected a list of 3 or 4 numbers"),
    (minimal(material={"diffuse": [1, "a", 0]}), r"material\.diffuse\[1\]: expected a number"),
    (minimal(material={"shininess": -1}), r"material\.shininess: -1 is out of range"),
    (minimal(material={"shininess": 200}), r"material\.shininess: 200 is out of range"),
    (minimal(lights=[{"linear_attenuation": -0.5}]), r"lights\[0\]\.linear_attenuation: -0.5 is out of range"),
    (minimal(lights=[{"spot_cutoff": 120}]), r"lights\[0\]\.spot_cutoff: 120 is not in \[0, 90\] and not 180"),
    (minimal(lights=[{"spot_cutoff": -1}]), r"spot_cutoff: -1 is not in"),
    (minimal(lights=[{"colour": 1}]), r"lights\[0\]\.colour: unknown key"),
    (minimal(image={"width": 0, "height": 10}), r"image\.width: expected a positive integer"),
    (minimal(image={"width": 10.5}), r"image\.width: expected a positive integer"),
    (minimal(shading="smooth"), r"shading: expected one of"),
    (minimal(camera={"near": 0}), r"camera\.near: 0 is out of range"),
    (minimal(camera={"eye": [0, 0, 0], "target": [0, 0, 0]}), r"camera\.target: equals camera\.eye"),
    ({"image": {}}, r"mesh: missing"),
    ({"mesh": {"path": "missing.obj"}}, r"mesh\.path: .*missing\.obj: mesh file not found"),
]


@pytest.mark.parametrize("data,message", BAD)
def test_bad_input_names_file_key_and_problem(tmp_path, data, message):
    path = write(tmp_path, data)
    with pytest.raises(jp.SceneError, match=message) as info:
        jp.load_scene(path)
    assert str(info.value).startswith(path)


def test_nan_is_rejected(tmp_path):
    path = tmp_path / "nan.json"
    path.write_text('{"mesh": {"path": "%s"}, "material": {"shininess": NaN}}' % SPOT)
    with pytest.raises(jp.SceneError, match=r"material\.shininess: expected a finite number"):
        jp.load_scene(path)


def test_not_json_and_missing_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    with pytest.raises(jp.SceneError, match="not valid JSON"):
        jp.load_scene(bad)
    with pytest.raises(jp.SceneError, match="scene file not found"):
        jp.load_scene(tmp_path / "absent.json")


@pytest.mark.parametrize("obj,message", [
    ("", "no faces found"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces found"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "face index out of range"),
])
def test_bad_meshes(tmp_path, obj, message):
    (tmp_path / "m.obj").write_text(obj)
    with pytest.raises(jp.SceneError, match=message):
        jp.load_scene(write(tmp_path, {"mesh": {"path": "m.obj"}}))


def test_mesh_path_is_relative_to_the_scene_file(tmp_path):
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    s = jp.load_scene(write(sub, {"mesh": {"path": "tri.obj"}}))
    assert s.mesh.faces.shape == (1, 3)


def test_scene_file_defaults_are_the_classes_defaults():
    # OpenGL's glMaterial / glLight / glLightModel defaults are written twice: as the
    # Python classes' arguments and as the scene reader's tables. They must agree.
    import inspect

    from jaxphong import _scene
    for cls, table in ((jp.Material, _scene.MATERIAL_DEFAULTS), (jp.Light, _scene.LIGHT_DEFAULTS),
                       (jp.LightModel, _scene.LIGHT_MODEL_DEFAULTS)):
        # (A material's texture is no glMaterial value: the scene reader's `diffuse_map`.)
        arguments = {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items()
                     if k not in ("self", "diffuse_map")}
        assert arguments.keys() == table.keys(), cls
        for k, v in arguments.items():
            np.testing.assert_array_equal(np.asarray(v, float), np.asarray(table[k], float), err_msg=f"{cls.__name__}.{k}")
