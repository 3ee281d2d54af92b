"""Wavefront .mtl files as glMaterial values (jaxphong._mtl)."""

import numpy as np
import pytest

from jaxphong._mtl import GL_DEFAULTS, MaterialFileError, mtl_text, read_mtl


def read(tmp_path, text):
    path = tmp_path / "m.mtl"
    path.write_text(text)
    return read_mtl(path)


def test_keys_map_to_gl_material_and_omitted_keys_take_its_defaults(tmp_path):
    (red, bare), warnings = read(tmp_path, "newmtl red\nKa 0.1 0 0\nKd 0.7 0.1 0.1\nKs 0.5 0.5 0.5\n"
                                           "Ke 0 0 0.2\nNs 32\nd 0.75\nillum 2\n\nnewmtl bare\n")
    assert warnings == []
    assert red.name == "red" and red.illum == 2
    assert red.values == {"ambient": [0.1, 0, 0, 1], "diffuse": [0.7, 0.1, 0.1, 0.75], "specular": [0.5, 0.5, 0.5, 1],
                          "emission": [0, 0, 0.2, 1], "shininess": 32}
    assert bare.values == GL_DEFAULTS and bare.illum is None


def test_illumination_models(tmp_path):
    text = ("newmtl matte\nKd 0.5 0.5 0.5\nKs 1 1 1\nillum 1\n"
            "newmtl unlit\nKa 0.3 0.3 0.3\nKd 0.2 0.4 0.6\nKs 1 1 1\nTr 0.25\nillum 0\n"
            "newmtl glass\nKs 1 1 1\nillum 7\n")
    (matte, unlit, glass), warnings = read(tmp_path, text)
    assert matte.values["specular"][:3] == [0, 0, 0] and matte.values["diffuse"][:3] == [0.5] * 3
    assert unlit.values["emission"] == [0.2, 0.4, 0.6, 1] and unlit.values["diffuse"] == [0, 0, 0, 0.75]
    assert unlit.values["ambient"][:3] == [0, 0, 0] and unlit.values["specular"][:3] == [0, 0, 0]
    assert glass.values["specular"][:3] == [1, 1, 1]
    assert len(warnings) == 1 and "m.mtl:13: illum 7 of material glass" in warnings[0] and "drawn as illum 2" in warnings[0]


def test_clamped_shininess_maps_and_unknown_keys_are_warned_about(tmp_path):
    (m,), warnings = read(tmp_path, "newmtl shiny\nNs 900\nmap_Ks wood.png\nmap_Ks again.png\nNi 1.5\nPr 0.3\nfoo 1\n")
    assert m.values["shininess"] == 128
    assert [w.split(": ", 1)[0] for w in warnings] == [f"{tmp_path / 'm.mtl'}:{n}" for n in (2, 3, 6, 7)]
    assert "outside OpenGL's [0, 128]; drawn as 128" in warnings[0] and "texture maps are ignored" in warnings[1]


def test_map_kd_is_the_diffuse_map_with_its_wrap_and_other_options_warned_about(tmp_path):
    (a, b, c), warnings = read(tmp_path, "newmtl a\nmap_Kd -clamp on wood.png\nnewmtl b\n"
                                         "map_Kd -o 0.5 0.5 -bm 2 sub/my wood.png\nnewmtl c\nKd 1 1 1\n")
    assert a.diffuse_map == str(tmp_path / "wood.png") and a.diffuse_map_wrap == "clamp" and a.diffuse_map_line == 2
    assert b.diffuse_map == str(tmp_path / "sub" / "my wood.png") and b.diffuse_map_wrap == "repeat"
    assert c.diffuse_map is None
    assert len(warnings) == 1 and "m.mtl:4: map_Kd of material b: options -bm -o are ignored" in warnings[0]


@pytest.mark.parametrize("line,message", [
    ("map_Kd\n", ":2: map_Kd: no image file named"),
    ("map_Kd -clamp\n", ":2: map_Kd: option -clamp without its value"),
    ("map_Kd -clamp maybe a.png\n", ":2: map_Kd: -clamp takes on or off"),
    ("map_Kd -clamp on\n", ":2: map_Kd: no image file named"),
])
def test_bad_map_kd_lines(tmp_path, line, message):
    with pytest.raises(MaterialFileError, match=message):
        read(tmp_path, "newmtl a\n" + line)


@pytest.mark.parametrize("text,message", [
    ("Kd 1 1 1\n", ":1: Kd: comes before any newmtl"),
    ("newmtl\n", ":1: newmtl: a material needs a name"),
    ("newmtl a\nKd 1 1\n", ":2: Kd: expected 1 or 3 number(s), got 2"),
    ("newmtl a\nKd 1 x 1\n", ":2: Kd: not a number"),
    ("newmtl a\nKd nan 1 1\n", ":2: Kd: values that are not finite"),
    ("newmtl a\nKs 1e39 1 1\n", ":2: Ks: a value past float32's range"),
    ("newmtl a\nKa -0.1 0 0\n", ":2: Ka: a negative colour"),
    ("newmtl a\nKd spectral x.rfl\n", ":2: Kd: spectral colours are not supported"),
    ("newmtl a\nd 1.5\n", ":2: d: 1.5 is not in [0, 1]"),
    ("newmtl a\nillum 2.5\n", ":2: illum: 2.5 is not an illumination model"),
    ("newmtl a\nNs\n", ":2: Ns: expected 1 number(s), got 0"),
])
def test_malformed_lines_are_one_line_errors_naming_file_line_and_key(tmp_path, text, message):
    with pytest.raises(MaterialFileError) as e:
        read(tmp_path, text)
    assert str(e.value).startswith(str(tmp_path / "m.mtl")) and message in str(e.value) and "\n" not in str(e.value)


def test_written_text_reads_back_to_the_same_values(tmp_path):
    (a, b, c), _ = read(tmp_path, "newmtl a\nKd 0.123456789 0.5 0.25\nKs 0.3 0.2 0.1\nNs 17.5\nd 0.5\n"
                                  "newmtl b\nKd 0.5 0.5 0.5\nKs 1 1 1\nillum 1\nnewmtl c\nKd 0.2 0.4 0.6\nillum 0\n")
    path = tmp_path / "again.mtl"
    path.write_text(mtl_text({m.name: m.values for m in (a, b, c)}, {m.name: m.illum for m in (a, b, c)}))
    again, warnings = read_mtl(path)
    assert warnings == [] and [m.name for m in again] == ["a", "b", "c"]
    for before, after in zip((a, b, c), again):
        for key, value in before.values.items():
            np.testing.assert_allclose(after.values[key], value, rtol=1e-8)


def test_illumination_models_above_2_and_d_are_kept_through_a_scene(tmp_path):
    """What the renderer does not draw differently is still written as read: illum 3..10
    (drawn as 2), and d / Tr as the diffuse alpha."""
    import shutil
    import warnings

    import jaxphong as jp
    from jaxphong._mtl import scene_materials

    shutil.copy(jp.example_path("meshes/cornell-box.obj"), tmp_path)
    with open(jp.example_path("meshes/cornell-box.mtl")) as fh:
        box = fh.read()
    box = box.replace("newmtl tallBox\n  Ns 10.0000\n  Ni 1.0000\n  illum 2", "newmtl tallBox\n  Ns 10.0000\n  Tr 0.25\n  illum 7")
    assert "illum 7" in box
    (tmp_path / "cornell-box.mtl").write_text(box)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jp.SceneWarning)  # illum 7: drawn as 2
        scene = jp.scene_from_dict({"mesh": {"path": "cornell-box.obj"}}, base_dir=str(tmp_path))
    materials, illum = scene_materials(scene)
    assert illum["tallBox"] == 7 and illum["floor"] == 2
    (tmp_path / "again.mtl").write_text(mtl_text(materials, illum))
    again, notes = read_mtl(tmp_path / "again.mtl")
    tall = next(m for m in again if m.name == "tallBox")
    assert tall.illum == 7 and tall.values["diffuse"][3] == 0.75
    assert any("illum 7 of material tallBox" in n for n in notes)
    assert [m.illum for m in again if m.name != "tallBox"] == [2] * 7
