"""Scenes of several objects (a scene file's `meshes`): each OBJ placed by its transform and
concatenated into one mesh, checked against Mesa drawing every object from its own file
under its own modelview matrix; names, bad input, saving, fitting names and the OBJ export."""

import json
import os
import re
import shutil
import warnings

import numpy as np
import pytest

import fitting
import jaxphong as jp
from jaxphong.cli import main
from test_mesa import assert_matches_mesa

EXAMPLE = jp.example_path("objects.json")
EXAMPLES = os.path.dirname(EXAMPLE)
SIZE = 96  # as the Cornell box's Mesa tests (tests/test_materials.py)
BOX_NAMES = ("floor", "ceiling", "backWall", "rightWall", "leftWall", "shortBox", "tallBox", "light")


def example(**changes) -> dict:
    with open(EXAMPLE) as fh:
        data = json.load(fh)
    data["image"] = {"width": SIZE, "height": SIZE}
    data.update(changes)
    return data


def load(data, base_dir=EXAMPLES, **kwargs):
    return jp.scene_from_dict(data, base_dir=base_dir, source="s.json", **kwargs)


class _PerObject:
    """The Mesa reference as `assert_matches_mesa` calls it, drawing each object of a scene
    file under its own modelview (`mesa_gl.scene_objects`)."""

    def __init__(self, mesa, data, base_dir=EXAMPLES):
        self.mesa, self.data, self.base_dir = mesa, data, base_dir

    def _objects(self, scene):
        return self.mesa.scene_objects(self.data, self.base_dir, scene)

    def render(self, scene):
        return self.mesa.render(scene, self._objects(scene))

    def triangle_ids(self, scene):
        return self.mesa.triangle_ids(scene, self._objects(scene))


def two_sided(shading):
    """The example with two-sided lighting and a back material on each spot: the mirrored
    one's faces must stay front-facing outside (its back material would show otherwise)."""
    data = example(shading=shading, light_model={"ambient": [0.1, 0.1, 0.1, 1], "local_viewer": True,
                                                 "two_side": True})
    for obj in data["meshes"][1:3]:
        obj["material"] = {"front": obj["material"], "back": {"diffuse": [0.9, 0.9, 0.1, 1],
                                                              "ambient": [0.9, 0.9, 0.1, 1]}}
    return data


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_objects_match_mesa_drawing_each_under_its_own_modelview(mesa, shading):
    data = two_sided(shading)
    scene = load(data)
    assert [o.name for o in scene.origin.objects] == ["cornell-box", "spot", "mirrored spot", "suzanne"]
    # Each object covers pixels, the mirrored spot with front faces: its winding turned.
    fragments = jp.rasterize_scene(scene)
    triangle, front = np.asarray(fragments.triangle), np.asarray(fragments.front_facing)
    for obj in scene.origin.objects:
        mine = (triangle >= obj.faces[0]) & (triangle < obj.faces[1])
        assert mine.mean() > 0.01, obj.name
        if obj.name != "cornell-box":
            assert front[mine].mean() > 0.98, obj.name
    assert_matches_mesa(_PerObject(mesa, data), scene)


def test_transforms_place_vertices_and_normals_as_opengl_does():
    data = example()
    scene = load(data)
    spot = jp.load_obj(jp.example_path("meshes/spot.obj"))
    v, n = np.asarray(spot.vertices, np.float64), np.asarray(spot.normals, np.float64)
    obj = scene.origin.objects[2]  # scale (-0.4, 0.4, 0.4), rotated -30 about Y, translated
    c, s = np.cos(np.radians(-30)), np.sin(np.radians(-30))
    a = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.diag([-0.4, 0.4, 0.4])
    np.testing.assert_allclose(np.asarray(obj.transform).reshape(4, 4)[:3, :3], a, atol=1e-15)
    start = int(np.asarray(scene.mesh.faces)[obj.faces[0]:obj.faces[1]].min())  # its first vertex
    placed = np.asarray(scene.mesh.vertices)[start:start + len(v)]
    np.testing.assert_allclose(placed, v @ a.T + [0.33, 0.895, 0.38], atol=1e-6)
    expected = n @ np.linalg.inv(a)
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(np.asarray(scene.mesh.normals)[start:start + len(v)], expected, atol=1e-6)
    # Mirrored: corners 0 and 1 swapped, the provoking last vertex kept.
    faces = np.asarray(scene.mesh.faces)[obj.faces[0]:obj.faces[1]] - start
    np.testing.assert_array_equal(faces, np.asarray(spot.faces)[:, [1, 0, 2]])
    # The row-major matrix form, as written.
    np.testing.assert_allclose(np.asarray(scene.origin.objects[3].transform).reshape(4, 4),
                               data["meshes"][3]["transform"])


def test_material_names_one_per_object_file_groups_kept_and_fitting_names_work():
    scene = load(example())
    assert scene.material_names == BOX_NAMES + ("spot", "mirrored spot", "suzanne")
    fm = np.asarray(scene.mesh.face_material)
    for k, obj in enumerate(scene.origin.objects[1:], start=len(BOX_NAMES)):
        assert set(fm[obj.faces[0]:obj.faces[1]].tolist()) == {k}
    params = fitting.resolve("materials.mirrored spot.diffuse,materials.floor.shininess", scene)
    assert [p.row for p in params] == [9, 0]
    changed = params[0].set(scene, np.asarray([0.1, 0.2, 0.3], np.float32))
    np.testing.assert_allclose(np.asarray(changed.material.diffuse)[9, :3], [0.1, 0.2, 0.3])
    assert [p.name for p in fitting.resolve("kd", scene)] == [f"materials.{n}.diffuse" for n in scene.material_names]


def test_one_name_from_two_objects_is_one_material_when_equal_else_renamed_with_a_warning():
    box = {"path": "meshes/cornell-box.obj"}
    moved = {"path": "meshes/cornell-box.obj", "transform": {"translate": [3, 0, 0]}}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        same = load(example(meshes=[box, moved]))
    assert same.material_names == BOX_NAMES
    assert [o.name for o in same.origin.objects] == ["cornell-box", "cornell-box-2"]
    assert np.asarray(same.mesh.face_material).tolist()[32:] == np.asarray(same.mesh.face_material).tolist()[:32]
    red = {**moved, "materials": {"floor": {"diffuse": [1, 0, 0, 1]}}}
    with pytest.warns(jp.SceneWarning, match=r"s.json: meshes\[1\]: material 'floor' differs from the one of "
                                             r"that name in meshes\[0\]; named 'cornell-box-2/floor' here"):
        renamed = load(example(meshes=[box, red]))
    assert renamed.material_names == BOX_NAMES + ("cornell-box-2/floor",)
    np.testing.assert_allclose(renamed.material.diffuse[-1], [1, 0, 0, 1])
    assert fitting.resolve("materials.cornell-box-2/floor.diffuse", renamed)[0].row == len(BOX_NAMES)


def _copy_meshes(tmp_path):
    for name in ("cornell-box.obj", "cornell-box.mtl", "spot.obj", "suzanne.obj"):
        shutil.copy(jp.example_path(f"meshes/{name}"), tmp_path)
    data = example()
    for obj in data["meshes"]:
        obj["path"] = os.path.basename(obj["path"])
    return data


@pytest.mark.parametrize("change,message", [
    (lambda d: d.update(mesh={"path": "spot.obj"}), r"meshes: give either mesh \(one OBJ file\) or meshes"),
    (lambda d: d.update(meshes=[]), "meshes: expected a non-empty list of objects"),
    (lambda d: d["meshes"][1].pop("path"), r"meshes\[1\].path: missing"),
    (lambda d: d["meshes"][1].update(path="nowhere.obj"), r"meshes\[1\].path: .*nowhere.obj: mesh file not found"),
    (lambda d: d["meshes"][1].update(colour=1), r"meshes\[1\].colour: unknown key"),
    (lambda d: d["meshes"][1]["transform"].update(shear=1), r"meshes\[1\].transform.shear: unknown key"),
    (lambda d: d["meshes"][1]["transform"].update(scale=[1, 0, 1]), r"meshes\[1\].transform.scale: \[1, 0, 1\] has a zero"),
    (lambda d: d["meshes"][1]["transform"].update(rotate_deg=[0, 1]), r"meshes\[1\].transform.rotate_deg: expected a list of 3"),
    (lambda d: d["meshes"][1]["transform"].update(translate=[0, float("nan"), 0]),
     r"meshes\[1\].transform.translate\[1\]: expected a finite number"),
    (lambda d: d["meshes"][3].update(transform=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]),
     r"meshes\[3\].transform: expected 4 rows of 4 numbers"),
    (lambda d: d["meshes"][3].update(transform=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]),
     r"meshes\[3\].transform\[3\]: the last row must be \[0, 0, 0, 1\]"),
    (lambda d: d["meshes"][3].update(transform=[[1, 0, 0, 0], [0, 1, 0, 0], [1, 1, 0, 0], [0, 0, 0, 1]]),
     r"meshes\[3\].transform: is singular"),
    (lambda d: d["meshes"][3].update(transform=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1e-9, 0], [0, 0, 0, 1]]),
     r"meshes\[3\].transform: is singular.*float32 needs at least 2\^-24"),
    (lambda d: d["meshes"][3].update(transform={"scale": 1e30}), r"meshes\[3\].transform: places suzanne.obj's vertex 1 at coordinate .*, out of range"),
    (lambda d: d["meshes"][2].update(name="suzanne"), r"meshes\[3\].name: 'suzanne' is already the name of meshes\[2\]"),
    (lambda d: d["meshes"][2].update(name=" x"), r"meshes\[2\].name: expected a name"),
    (lambda d: d["meshes"][1].update(materials={"a": {}}), r"meshes\[1\].materials: give either material"),
    (lambda d: d["meshes"][1].pop("material") and d["meshes"][1].update(materials={}),
     r"meshes\[1\].materials: the mesh has no usemtl groups"),
    (lambda d: d["meshes"][0].update(materials={"glass": {}}), r"meshes\[0\].materials.glass: no such material"),
    (lambda d: d["meshes"][1]["material"].update(shine=1), r"meshes\[1\].material.shine: unknown key"),
    (lambda d: d.update(material={}), "material: with meshes, each object has its own: give meshes"),
])
def test_bad_objects_are_one_line_errors_naming_the_key(tmp_path, change, message):
    data = _copy_meshes(tmp_path)
    change(data)
    with pytest.raises(jp.SceneError, match=message) as e:
        load(data, base_dir=str(tmp_path))
    assert "\n" not in str(e.value)


def test_saved_scene_of_objects_reads_back_and_renders_the_same(tmp_path):
    data = two_sided("gouraud")
    scene = load(data)
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    jp.save_scene(scene, folder / "again.json")
    written = json.loads((folder / "again.json").read_text())
    assert [o["path"] for o in written["meshes"]] == [os.path.relpath(o.path, folder) for o in scene.origin.objects]
    assert written["meshes"][2]["material"]["back"]["diffuse"] == pytest.approx([0.9, 0.9, 0.1, 1])
    again = jp.load_scene(folder / "again.json")
    assert again.material_names == scene.material_names
    assert [o._replace(path="") for o in again.origin.objects] == [o._replace(path="") for o in scene.origin.objects]
    for a, b in zip(jax_leaves(again), jax_leaves(scene)):
        np.testing.assert_array_equal(a, b)
    assert jp.scene_to_dict(again)["meshes"] == jp.scene_to_dict(scene)["meshes"]


def jax_leaves(scene):
    import jax
    return [np.asarray(x) for x in jax.tree.leaves(scene)]


def test_export_writes_the_placed_mesh_and_every_material_and_renders_the_same(tmp_path, capsys):
    data = example(shading="phong")
    data["meshes"][0]["materials"]["light"] = {"emission": [1, 1, 1, 1]}
    scene_path = tmp_path / "objects.json"
    for obj in data["meshes"]:
        obj["path"] = jp.example_path(obj["path"])
    scene_path.write_text(json.dumps(data))
    scene = jp.load_scene(scene_path)
    assert main(["export", str(scene_path), "--obj", str(tmp_path / "all.obj")]) == 0
    assert "wrote" in capsys.readouterr().out
    text = (tmp_path / "all.obj").read_text()
    assert "mtllib all.mtl" in text and text.count("usemtl ") == len(scene.material_names)
    flat = {k: v for k, v in data.items() if k != "meshes"}
    flat["mesh"] = {"path": "all.obj"}
    (tmp_path / "flat.json").write_text(json.dumps(flat))
    again = jp.load_scene(tmp_path / "flat.json")
    assert again.material_names == scene.material_names
    np.testing.assert_array_equal(np.asarray(again.mesh.faces), np.asarray(scene.mesh.faces))
    np.testing.assert_array_equal(np.asarray(again.mesh.vertices), np.asarray(scene.mesh.vertices))
    np.testing.assert_allclose(np.asarray(jp.render(again)), np.asarray(jp.render(scene)), atol=2e-6)


def _export(tmp_path, out):
    return main(["export", str(tmp_path / "s.json"), "--obj", str(tmp_path / out)])


@pytest.mark.parametrize("out,message", [
    ("all.png", "--obj: .*all.png: must end in .obj"),
    ("box.obj", "--obj: .*box.obj is an input of this command"),
    ("cornell-box.obj", "--obj: .*cornell-box.mtl is an input of this command"),  # the .mtl box.obj names
    ("nowhere/all.obj", "--obj: .*directory .* does not exist"),
])
def test_export_refuses_bad_names_and_never_replaces_an_input(tmp_path, capsys, out, message):
    data = _copy_meshes(tmp_path)
    os.rename(tmp_path / "cornell-box.obj", tmp_path / "box.obj")  # its mtllib: cornell-box.mtl
    data["meshes"][0]["path"] = "box.obj"
    (tmp_path / "s.json").write_text(json.dumps(data))
    before = sorted(os.listdir(tmp_path))
    assert _export(tmp_path, out) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("jaxphong export: error: "), err
    assert re.search(message, err), err
    assert sorted(os.listdir(tmp_path)) == before


def test_where_the_objects_came_from_keys_no_compiled_program():
    """`origin` (paths, transforms) is static: renders and fits drop it with `mesh_path`,
    so that objects placed elsewhere reuse the programs compiled for the first."""
    scene = load(example())
    assert scene.origin.objects and scene.replace(mesh_path=None).origin is None
    assert scene.replace(shading="flat").origin == scene.origin
