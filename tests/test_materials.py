"""Meshes of several materials: OBJ usemtl groups with their .mtl, drawn as OpenGL draws
them (glMaterial set before each group), checked against Mesa, and fitted per material."""

import json
import shutil
import warnings

import jax
import numpy as np
import pytest

import fitting
import jaxphong as jp
from fitting._io import write_mtl
from jaxphong._mtl import read_mtl
from test_mesa import assert_matches_mesa

BOX = jp.example_path("cornell-box.json")
NAMES = ("floor", "ceiling", "backWall", "rightWall", "leftWall", "shortBox", "tallBox", "light")


def box(size=96, **changes):
    return jp.load_scene(BOX).replace(width=size, height=size, **changes)


def test_the_cornell_box_loads_with_its_materials():
    scene = box()
    assert scene.material_names == NAMES
    m = scene.material
    np.testing.assert_allclose(m.diffuse[NAMES.index("leftWall")], [0.63, 0.065, 0.05, 1], rtol=1e-6)
    np.testing.assert_allclose(m.emission[NAMES.index("light")], [17, 12, 4, 1])
    # the scene's "materials" overrides fields of one, the rest as the .mtl has them
    short = NAMES.index("shortBox")
    np.testing.assert_allclose(m.specular[short], [0.4, 0.4, 0.4, 1])
    assert float(m.shininess[short]) == 20 and float(m.shininess[0]) == 10
    np.testing.assert_allclose(m.diffuse[short], [0.725, 0.71, 0.68, 1], rtol=1e-6)
    assert np.asarray(scene.mesh.face_material).tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4] + [5] * 10 + [6] * 10 + [7, 7]


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_the_cornell_box_matches_mesa_drawing_each_group_with_its_material(mesa, shading):
    # Every material kind: compared as users' programs compile (tests/conftest.py).
    assert_matches_mesa(mesa, box(shading=shading), as_users=True)


def test_a_fit_of_four_per_material_parameters_from_a_mesa_image(mesa, tmp_path):
    truth = box(shading="phong")
    target = mesa.render(truth)
    free = "materials.leftWall.diffuse,materials.rightWall.diffuse,materials.tallBox.diffuse,materials.shortBox.shininess"
    params = fitting.resolve(free, truth)
    guess = truth
    for p, v in zip(params, ([0.4, 0.4, 0.4], [0.4, 0.4, 0.4], [0.3, 0.5, 0.2], [45.0])):
        guess = p.set(guess, np.asarray(v, np.float32))
    r = fitting.fit(guess, target, free)
    assert r.converged and not r.unidentified, (r.message, r.unidentified)
    for p in params[:3]:
        np.testing.assert_allclose(r.params[p.name], np.asarray(p.get(truth)), atol=1e-3)
    assert r.params["materials.shortBox.shininess"][0] == pytest.approx(20, rel=0.01)
    # The written .mtl keeps every material, the fitted values in place of the guesses.
    write_mtl(tmp_path / "box.mtl", r.scenes[0])
    written, notes = read_mtl(tmp_path / "box.mtl")
    assert [m.name for m in written] == list(NAMES) and notes == []
    left = written[NAMES.index("leftWall")].values["diffuse"][:3]
    np.testing.assert_allclose(left, r.params["materials.leftWall.diffuse"], rtol=1e-6)
    np.testing.assert_allclose(written[NAMES.index("light")].values["emission"][:3], [17, 12, 4])


def test_shorthands_fit_every_materials_own_value_and_unseen_ones_are_named():
    truth = box(size=64, shading="flat")
    target = np.asarray(jp.render(truth))
    names = [p.name for p in fitting.resolve("kd", truth)]
    assert names == [f"materials.{n}.diffuse" for n in NAMES]
    # The light's colour saturates (emission 17): its diffuse colour changes no pixel.
    r = fitting.fit(truth, target, "kd")
    assert "materials.light: diffuse (no fitted pixel depends on them)" in r.unidentified and not r.ok
    assert not any(u.startswith("materials.leftWall") for u in r.unidentified)
    with pytest.raises(fitting.ParameterError, match="no material 'glass' in the scene .its materials: floor"):
        fitting.resolve("materials.glass.diffuse", truth)
    with pytest.raises(fitting.ParameterError, match="several materials"):
        fitting.resolve("material.front.diffuse", truth)


def test_saved_scene_of_several_materials_reads_back_and_renders_the_same(tmp_path):
    scene = box(size=48, shading="gouraud")
    path = tmp_path / "again.json"
    jp.save_scene(scene, path, mesh_path=jp.example_path("meshes/cornell-box.obj"))
    again = jp.load_scene(path)
    assert again.material_names == NAMES
    np.testing.assert_array_equal(np.asarray(jp.render(again)), np.asarray(jp.render(scene)))


def _scene_file(tmp_path, **extra):
    with open(BOX) as fh:
        data = json.load(fh)
    data["mesh"]["path"] = str(tmp_path / "cornell-box.obj")
    data.pop("materials")
    data.update(extra)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    return path


def test_materials_the_files_lack_are_warned_about_and_drawn_with_the_default(tmp_path):
    shutil.copy(jp.example_path("meshes/cornell-box.obj"), tmp_path)
    with pytest.warns(jp.SceneWarning) as caught:  # no .mtl beside it
        scene = jp.load_scene(_scene_file(tmp_path))
    messages = [str(w.message) for w in caught]
    assert any("cornell-box.obj:13: usemtl floor: its .mtl file is missing" in m for m in messages), messages
    assert any("cornell-box.mtl: material library not found" in m for m in messages), messages
    np.testing.assert_allclose(scene.material.diffuse[0], [0.8, 0.8, 0.8, 1])
    (tmp_path / "cornell-box.mtl").write_text("newmtl floor\nKd 0.5 0.5 0.5\n")
    with pytest.warns(jp.SceneWarning, match="usemtl ceiling: not defined in"):
        scene = jp.load_scene(_scene_file(tmp_path))
    np.testing.assert_allclose(scene.material.diffuse[0], [0.5, 0.5, 0.5, 1])
    # One material for all faces, as before: no groups, no warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        one = jp.load_scene(_scene_file(tmp_path, material={"diffuse": [0.2, 0.3, 0.4, 1]}))
    assert one.material_names is None and one.mesh.face_material is None


@pytest.mark.parametrize("extra,message", [
    ({"materials": {"glass": {}}}, "materials.glass: no such material in the mesh (its materials: floor, ceiling"),
    ({"materials": {"floor": {"diffuse": [1, "red", 0, 1]}}}, "materials.floor.diffuse"),
    ({"materials": {"floor": {"shine": 3}}}, "materials.floor.shine: unknown key"),
    ({"materials": {}, "material": {}}, "materials: give either material"),
])
def test_bad_materials_are_one_line_scene_errors(tmp_path, extra, message):
    shutil.copy(jp.example_path("meshes/cornell-box.obj"), tmp_path)
    shutil.copy(jp.example_path("meshes/cornell-box.mtl"), tmp_path)
    with pytest.raises(jp.SceneError, match=message.replace("(", r"\(").replace(")", r"\)")):
        jp.load_scene(_scene_file(tmp_path, **extra))


def test_a_malformed_mtl_line_is_an_error_naming_file_line_and_key(tmp_path):
    shutil.copy(jp.example_path("meshes/cornell-box.obj"), tmp_path)
    (tmp_path / "cornell-box.mtl").write_text("newmtl floor\nKd 0.5 zero 0.5\n")
    with pytest.raises(jp.SceneError, match=r"cornell-box.mtl:2: Kd: not a number"):
        jp.load_scene(_scene_file(tmp_path))


def test_the_command_line_prints_warnings_as_one_line_and_renders(tmp_path):
    import subprocess
    import sys
    shutil.copy(jp.example_path("meshes/cornell-box.obj"), tmp_path)
    r = subprocess.run([sys.executable, "-m", "fitting.cli", "render", str(_scene_file(tmp_path)), "--out",
                        str(tmp_path / "box.png"), "--size", "32x32"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert lines and all(line.startswith("jaxphong render: warning: ") for line in lines), r.stderr


def back_materials(shading="phong"):
    """The box seen from behind and above, lit on both sides: the outsides of the ceiling,
    back wall and a side wall are back faces, with back materials of their own."""
    with open(BOX) as fh:
        data = json.load(fh)
    data["image"] = {"width": 96, "height": 96}
    data["shading"] = shading
    data["camera"] = {"eye": [2.2, 3.6, -3.4], "target": [0, 0.9, 0], "fovy_deg": 45, "near": 0.5, "far": 20}
    data["light_model"]["two_side"] = True
    data["lights"].append({"position": [1, 2, -1, 0], "diffuse": [0.6, 0.6, 0.6, 1]})
    data["materials"] = {
        "ceiling": {"back": {"diffuse": [0.2, 0.3, 0.9, 1], "ambient": [0.1, 0.1, 0.3, 1]}},
        "backWall": {"front": {"diffuse": [0.5, 0.5, 0.5, 1]},
                     "back": {"diffuse": [0.9, 0.6, 0.1, 1], "specular": [0.5, 0.5, 0.5, 1], "shininess": 30}},
        "shortBox": {"specular": [0.4, 0.4, 0.4, 1], "shininess": 20},
    }
    return jp.scene_from_dict(data, base_dir=jp.example_path("."), source="box.json")


@pytest.mark.parametrize("shading", ["flat", "phong"])
def test_back_materials_per_material_match_mesa(mesa, shading):
    scene = back_materials(shading)
    back, front = scene.back_material, scene.material
    i, j = NAMES.index("ceiling"), NAMES.index("backWall")
    # A side given alone starts from the .mtl's values; materials without a back use their front.
    np.testing.assert_allclose(back.diffuse[i], [0.2, 0.3, 0.9, 1])
    np.testing.assert_allclose(back.shininess[i], front.shininess[i])
    np.testing.assert_allclose(front.diffuse[j], [0.5, 0.5, 0.5, 1])
    np.testing.assert_allclose(back.ambient[j], front.ambient[j])
    k = NAMES.index("floor")
    for field in ("ambient", "diffuse", "specular", "emission", "shininess"):
        np.testing.assert_array_equal(getattr(back, field)[k], getattr(front, field)[k])
    fragments = jp.rasterize_scene(scene)
    seen = np.asarray(fragments.coverage) & ~np.asarray(fragments.front_facing)
    assert seen.mean() > 0.1, "the test should show back faces"
    assert_matches_mesa(mesa, scene)


def test_back_materials_per_material_save_and_read_back(tmp_path):
    scene = back_materials()
    written = jp.scene_to_dict(scene)
    assert set(written["materials"]["floor"]) == {"front", "back"}
    path = tmp_path / "again.json"
    jp.save_scene(scene, path, mesh_path=jp.example_path("meshes/cornell-box.obj"))
    again = jp.load_scene(path)
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(scene)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_fit_of_per_material_back_colours_from_a_mesa_image(mesa):
    truth = back_materials("phong")
    target = mesa.render(truth)
    free = "materials.backWall.back.diffuse,materials.ceiling.back.diffuse,materials.backWall.diffuse"
    params = fitting.resolve(free, truth)
    assert [p.owner for p in params] == ["back_material", "back_material", "material"]
    guess = truth
    for p in params:
        guess = p.set(guess, np.asarray([0.5, 0.5, 0.5], np.float32))
    r = fitting.fit(guess, target, free)
    # Seen from behind, the back wall shows only its back: its front colour is named as
    # undetermined, the two back colours are recovered.
    assert r.converged and r.unidentified == ["materials.backWall: diffuse (no fitted pixel depends on them)"], \
        r.unidentified
    assert not r.ok
    for p in params[:2]:
        np.testing.assert_allclose(r.params[p.name], np.asarray(p.get(truth)), atol=1e-3)
    # The fitted back colours are the scene's, the front ones untouched by them.
    fitted = r.scenes[0]
    np.testing.assert_allclose(fitted.back_material.diffuse[NAMES.index("backWall"), :3],
                               r.params["materials.backWall.back.diffuse"], rtol=1e-6)
    with pytest.raises(fitting.ParameterError, match="no back materials"):
        fitting.resolve("materials.backWall.back.diffuse", box(size=48, shading="flat"))
    with pytest.raises(fitting.ParameterError, match="no material 'glass.back'"):
        fitting.resolve("materials.glass.back.diffuse", truth)
