"""Texture maps and vertex colours (jaxphong._texture, and their reading and shading):
bilinear sampling against a float64 reference, the files they come from, the errors, and
gradients with respect to texels and vertex colours (central differences, NaN-free,
sparse). The images themselves are compared with Mesa in test_mesa_textures.py."""

import json
import os

import equinox as eqx
import imageio.v3 as iio
import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

import jaxphong as jp
import jaxphong._texture
import scenes
from jaxphong import pad_mesh
from jaxphong._mtl import read_mtl
from jaxphong._texture import TextureError, sample
from jaxphong._texture_file import read_texels


def reference_bilinear(texels, uv, wrap):
    """GL_LINEAR as the OpenGL 2.1 specification writes it (section 3.8.8), in float64."""
    h, w = texels.shape[:2]
    out = []
    for s, t in np.asarray(uv, np.float64):
        x, y = s * w - 0.5, t * h - 0.5
        i0, j0 = int(np.floor(x)), int(np.floor(y))
        a, b = x - i0, y - j0
        fix = (lambda i, n: i % n) if wrap == "repeat" else (lambda i, n: min(max(i, 0), n - 1))
        i1, j1 = fix(i0 + 1, w), fix(j0 + 1, h)
        i0, j0 = fix(i0, w), fix(j0, h)
        out.append((1 - a) * (1 - b) * texels[j0, i0] + a * (1 - b) * texels[j0, i1]
                   + (1 - a) * b * texels[j1, i0] + a * b * texels[j1, i1])
    return np.asarray(out)


@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
def test_bilinear_sampling_matches_the_gl_definition(wrap):
    rng = np.random.default_rng(1)
    texels = rng.uniform(size=(5, 7, 4))
    uv = np.concatenate([rng.uniform(-2.3, 3.1, (200, 2)),
                         [[0.5 / 7, 0.5 / 5], [0, 0], [1, 1], [3 / 7, 2 / 5], [-1e6, 1e7]]])  # centres, edges, far
    with jax.enable_x64(True):
        got = np.asarray(sample(jp.Texture(jnp.asarray(texels), wrap), jnp.asarray(uv)))
    np.testing.assert_allclose(got, reference_bilinear(texels, uv, wrap), atol=1e-9)
    # At a texel's centre exactly that texel; row 0 is t = 0.
    np.testing.assert_allclose(got[200], texels[0, 0], atol=1e-12)


def test_texture_checks_its_shape_and_wrap():
    with pytest.raises(ValueError, match="wrap must be one of"):
        jp.Texture(np.ones((2, 2, 4)), "mirror")
    with pytest.raises(ValueError, match=r"shape \(h, w, 4\)"):
        jp.Texture(np.ones((2, 2)))
    with pytest.raises(ValueError, match="must be finite"):
        jp.Texture(np.full((1, 1, 4), np.nan))
    assert jp.Texture(np.ones((2, 3, 3))).texels.shape == (2, 3, 4)


def test_image_files_are_read_as_their_values_bottom_row_first(tmp_path):
    img8 = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3) * 10
    iio.imwrite(tmp_path / "a.png", img8)
    t = read_texels(str(tmp_path / "a.png"))
    np.testing.assert_allclose(t[..., :3], img8[::-1] / 255.0)
    assert np.all(t[..., 3] == 1)
    img16 = np.arange(2 * 2 * 4, dtype=np.uint16).reshape(2, 2, 4) * 4000 + 7
    (tmp_path / "b.png").write_bytes(jp._texture_file.png_bytes(img16[::-1] / 65535.0))
    np.testing.assert_array_equal(read_texels(str(tmp_path / "b.png")), img16[::-1] / 65535.0)
    grey = np.array([[0, 255]], np.uint8)
    iio.imwrite(tmp_path / "g.png", grey)
    np.testing.assert_allclose(read_texels(str(tmp_path / "g.png"))[0, 1], [1, 1, 1, 1])
    iio.imwrite(tmp_path / "c.jpg", np.full((8, 8, 3), 128, np.uint8))
    assert np.allclose(read_texels(str(tmp_path / "c.jpg"))[..., :3], 128 / 255, atol=2 / 255)
    jp.write_texels(str(tmp_path / "w.png"), t)
    np.testing.assert_allclose(read_texels(str(tmp_path / "w.png")), t, atol=7.7e-6)


def test_bad_image_files_get_one_line_naming_the_file(tmp_path):
    with pytest.raises(TextureError, match=r"x.mtl:3: map .*nope.png: texture file not found"):
        read_texels(str(tmp_path / "nope.png"), "x.mtl:3: ")
    (tmp_path / "bad.png").write_bytes(b"\x89PNG not really a secret")
    with pytest.raises(TextureError, match=r"bad.png: cannot read the texture image") as e:
        read_texels(str(tmp_path / "bad.png"))
    assert "secret" not in str(e.value) and "\n" not in str(e.value)
    iio.imwrite(tmp_path / "wide.png", np.zeros((1, 16385), np.uint8))
    iio.imwrite(tmp_path / "wide.jpg", np.zeros((16385, 8, 3), np.uint8))
    with pytest.raises(TextureError, match=r"wide.jpg: 8x16385 texels, larger than 16384 a side"):
        read_texels(str(tmp_path / "wide.jpg"))
    with pytest.raises(TextureError, match=r"wide.png: 16385x1 texels, larger than 16384 a side"):
        read_texels(str(tmp_path / "wide.png"))


OBJ = """v 0 0 0 1 0 0
v 1 0 0 0 1 0
v 1 1 0 0 0 1
v 0 1 0 1 1 1
vt 0 0
vt 1 0
vt 1 1
vt 0.25
f 1/1 2/2 3/-2 4/-1
"""


def test_obj_texture_coordinates_and_vertex_colours(tmp_path):
    (tmp_path / "q.obj").write_text(OBJ)
    m = jp.load_obj(tmp_path / "q.obj")
    np.testing.assert_array_equal(np.asarray(m.texcoords), [[0, 0], [1, 0], [1, 1], [0.25, 0]])
    np.testing.assert_array_equal(np.asarray(m.face_texcoords), [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(np.asarray(m.vertex_colors)[:, 3], 1)
    np.testing.assert_array_equal(np.asarray(m.vertex_colors)[1, :3], [0, 1, 0])
    (tmp_path / "bad.obj").write_text(OBJ.replace("4/-1", "4/9"))
    with pytest.raises(jp.MeshError, match=r"bad.obj:9: texture coordinate index out of range: 9"):
        jp.load_obj(tmp_path / "bad.obj")
    with pytest.raises(ValueError, match="face_texcoords: face 0 has texture coordinate index 7"):
        jp.Mesh(m.vertices, m.faces, None, None, m.texcoords, [[7, 0, 0], [0, 0, 0]])


def _scene_files(tmp_path, mtl_line="map_Kd tex.png", obj=OBJ, scene_extra=None):
    (tmp_path / "q.obj").write_text("mtllib q.mtl\nusemtl a\n" + obj)
    (tmp_path / "q.mtl").write_text(f"newmtl a\nKd 1 1 1\n{mtl_line}\n")
    iio.imwrite(tmp_path / "tex.png", (np.random.default_rng(0).uniform(size=(4, 4, 3)) * 255).astype(np.uint8))
    data = {"image": {"width": 24, "height": 20}, "mesh": {"path": "q.obj"},
            "camera": {"eye": [0.5, 0.5, 2], "target": [0.5, 0.5, 0]}, **(scene_extra or {})}
    (tmp_path / "s.json").write_text(json.dumps(data))
    return tmp_path / "s.json"


def test_scene_reads_map_kd_and_vertex_colours_and_writes_them_back(tmp_path):
    scene = jp.load_scene(_scene_files(tmp_path, "map_Kd -clamp on tex.png"))
    (texture,) = scene.material.diffuse_map
    assert texture.texels.shape == (4, 4, 4) and texture.wrap == "clamp"
    assert scene.mesh.vertex_colors is not None
    jp.save_scene(scene, tmp_path / "again.json")
    written = json.loads((tmp_path / "again.json").read_text())
    assert written["materials"]["a"]["diffuse_map"] == {"path": "again-a-diffuse-map.png", "wrap": "clamp"}
    again = jp.load_scene(tmp_path / "again.json")
    np.testing.assert_allclose(np.asarray(again.material.diffuse_map[0].texels), np.asarray(texture.texels), atol=8e-6)
    np.testing.assert_allclose(np.asarray(jp.render(again)), np.asarray(jp.render(scene)), atol=1e-5)
    off = jp.load_scene(_scene_files(tmp_path, scene_extra={"mesh": {"path": "q.obj", "vertex_colors": False},
                                                             "materials": {"a": {"diffuse_map": None}}}))
    assert off.mesh.vertex_colors is None and off.material.diffuse_map is None
    jp.save_scene(off, tmp_path / "off.json")
    assert json.loads((tmp_path / "off.json").read_text())["mesh"]["vertex_colors"] is False


def test_scene_sets_a_texture_inside_its_folder_only(tmp_path):
    sub = tmp_path / "sub"
    sub.mkdir()
    path = _scene_files(sub, "Kd 1 1 1", scene_extra={"materials": {"a": {"diffuse_map": {"path": "tex.png",
                                                                                             "wrap": "repeat"}}}})
    assert jp.load_scene(path).material.diffuse_map[0].wrap == "repeat"
    iio.imwrite(tmp_path / "outside.png", np.zeros((2, 2, 3), np.uint8))
    data = json.loads(path.read_text())
    data["materials"]["a"]["diffuse_map"] = "../outside.png"
    path.write_text(json.dumps(data))
    with pytest.raises(jp.SceneError, match=r"materials.a.diffuse_map: ../outside.png: names a file outside"):
        jp.load_scene(path)
    assert jp.load_scene(path, allow_outside=True).material.diffuse_map is not None


@pytest.mark.parametrize("mtl_line,message", [
    ("map_Kd missing.png", r"q.mtl:3: map .*missing.png: texture file not found"),
    ("map_Kd ../../x.png", r"q.mtl:3: map_Kd names a file outside the mesh's folder"),
])
def test_scene_map_errors_name_the_mtl_file_and_line(tmp_path, mtl_line, message):
    with pytest.raises(jp.SceneError, match=message):
        jp.load_scene(_scene_files(tmp_path, mtl_line))


def test_a_map_on_a_mesh_without_texture_coordinates_is_not_used_with_a_warning(tmp_path):
    obj = OBJ.replace("f 1/1 2/2 3/-2 4/-1", "f 1 2 3 4")
    with pytest.warns(jp.SceneWarning, match=r"q.mtl:3: map .*tex.png: the mesh has no texture coordinates"):
        scene = jp.load_scene(_scene_files(tmp_path, obj=obj))
    assert scene.material.diffuse_map is None


def _spot(shading, size=(40, 32), dtype=None, colours=False, tex=(6, 5), wrap="repeat"):
    scene = scenes.make("spot", "point", shading, size=size)
    spot = jp.load_obj(jp.example_path("meshes/spot.obj"))
    m = scene.mesh
    v = np.asarray(m.vertices, np.float64)
    # (alpha below 1: at exactly 1 the clamp's one-sided derivative is not the central difference's)
    c = np.stack([0.5 + 0.4 * np.sin(7 * v[:, 0]), 0.5 + 0.4 * np.cos(5 * v[:, 1]), 0.6 + 0.3 * v[:, 2],
                  0.8 + 0.1 * np.sin(3 * v[:, 0])], -1)
    mesh = jp.Mesh(m.vertices, m.faces, m.normals, None, spot.texcoords, spot.face_texcoords,
                   c if colours else None)
    texels = None if tex is None else np.random.default_rng(2).uniform(0.2, 0.9, tex + (4,))
    mat = scene.material
    material = jp.Material(mat.ambient, mat.diffuse, mat.specular, mat.emission, mat.shininess,
                           diffuse_map=None if tex is None else jp.Texture(texels, wrap))
    scene = scene.replace(mesh=mesh, material=material)
    if dtype is not None:
        scene = jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, scene)
    return scene


def test_no_map_renders_todays_image_bit_for_bit():
    with_uv = _spot("gouraud", tex=None)
    m = with_uv.mesh
    plain = with_uv.replace(mesh=jp.Mesh(m.vertices, m.faces, m.normals))
    np.testing.assert_array_equal(np.asarray(jp.render(plain)), np.asarray(jp.render(with_uv)))


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_jit_vmap_and_padding_agree(shading):
    # One program for the three (compiling the whole renderer is what this costs): jitted,
    # vmapped over two texture maps, on the padded mesh; each image against an eager render.
    scene = _spot(shading, colours=True)
    padded = scene.replace(mesh=pad_mesh(scene.mesh))
    assert padded.mesh.texcoords.shape[0] > scene.mesh.texcoords.shape[0]
    texels = scene.material.diffuse_map.texels
    with_texels = lambda s, t: eqx.tree_at(lambda s: s.material.diffuse_map.texels, s, t)
    batch = jax.jit(jax.vmap(lambda t: jp.render(with_texels(padded, t))))(jnp.stack([texels, texels * 0.5]))
    for image, t in zip(batch, (texels, texels * 0.5)):
        eager = np.asarray(jp.render(with_texels(scene, t)))  # (texels are data: one eager program)
        np.testing.assert_allclose(np.asarray(image), eager, atol=2e-6)
    assert not np.allclose(np.asarray(batch[0]), np.asarray(batch[1]))


def _central(f, x, where, eps=1e-6):
    out = []
    for idx in where:
        d = np.zeros(x.shape)
        d[idx] = eps
        out.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.asarray(out)


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_gradients_wrt_texels_and_vertex_colours_match_central_differences(shading):
    with jax.enable_x64(True):
        scene = _spot(shading, colours=True, dtype=jnp.float64)
        w = jnp.asarray(np.random.default_rng(3).uniform(size=(32, 40, 4)))
        loss = lambda s: jnp.sum(w * jp.render(s))
        grad = eqx.filter_jit(eqx.filter_grad(loss))(scene)
        texels = np.asarray(scene.material.diffuse_map.texels)
        with_t = lambda t: float(loss(eqx.tree_at(lambda s: s.material.diffuse_map.texels, scene, jnp.asarray(t))))
        g = np.asarray(grad.material.diffuse_map.texels)
        assert np.all(np.isfinite(g)) and np.count_nonzero(g) > 10
        where = [tuple(i) for i in np.argwhere(g != 0)[::7][:6]] + [(0, 0, 0)]
        np.testing.assert_allclose(g[tuple(np.array(where).T)], _central(with_t, texels, where), rtol=1e-5, atol=1e-7)
        colours = np.asarray(scene.mesh.vertex_colors)
        with_c = lambda c: float(loss(eqx.tree_at(lambda s: s.mesh.vertex_colors, scene, jnp.asarray(c))))
        gc = np.asarray(grad.mesh.vertex_colors)
        assert np.all(np.isfinite(gc)) and np.count_nonzero(gc) > 10
        where = [tuple(i) for i in np.argwhere(gc != 0)[::11][:6]]
        np.testing.assert_allclose(gc[tuple(np.array(where).T)], _central(with_c, colours, where), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("case", ["one texel", "degenerate uv", "texel edges"])
def test_gradients_are_finite_at_degenerate_texture_coordinates(case):
    scene = _spot("phong", tex=(1, 1) if case == "one texel" else (4, 4), wrap="clamp" if case != "texel edges" else "repeat")
    m = scene.mesh
    uv = np.asarray(m.texcoords)
    if case == "degenerate uv":
        uv = np.zeros_like(uv) + 0.5  # every corner at one point: zero-area triangles in texture space
    if case == "texel edges":
        uv = np.round(uv * 4) / 4  # on texel boundaries (and centres at +-0.5/4)
    scene = scene.replace(mesh=jp.Mesh(m.vertices, m.faces, m.normals, None, uv, m.face_texcoords))
    grad = eqx.filter_jit(eqx.filter_grad(lambda s: jnp.sum(jp.render(s))))(scene)
    for leaf in (grad.material.diffuse_map.texels, grad.mesh.texcoords, grad.mesh.vertices, grad.material.diffuse):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_texel_gradient_forms_nothing_of_pixels_times_texels():
    # A 512x512 map on a 24x20 image: a dense pixels x texels Jacobian block would have
    # 480 * 262,144 entries. The gradient is a scatter-add of 4 texels per pixel.
    scene = _spot("phong", size=(24, 20), tex=(512, 512))
    loss = lambda t: jnp.sum(jp.render(eqx.tree_at(lambda s: s.material.diffuse_map.texels, scene, t)))
    jaxpr = jax.make_jaxpr(jax.grad(loss))(scene.material.diffuse_map.texels)
    sizes = []

    def walk(jx):
        for eqn in jx.eqns:
            sizes.extend(int(np.prod(v.aval.shape)) for v in eqn.outvars if hasattr(v.aval, "shape"))
            for sub in jax.extend.core.jaxprs_in_params(eqn.params):
                walk(sub)
    walk(jaxpr.jaxpr)
    assert max(sizes) <= 512 * 512 * 4, f"largest intermediate has {max(sizes)} elements"
    g = jax.jit(jax.grad(loss))(scene.material.diffuse_map.texels)
    assert np.all(np.isfinite(np.asarray(g))) and 0 < np.count_nonzero(np.asarray(g)) <= 4 * 4 * 24 * 20


def test_the_shipped_textured_spot_and_a_texture_set_by_the_scene():
    shipped = jp.load_scene(jp.example_path("spot-textured.json"))
    (texture,) = shipped.material.diffuse_map
    assert texture.texels.shape == (128, 128, 4) and shipped.mesh.texcoords is not None
    with open(jp.example_path("spot.json")) as fh:
        data = json.load(fh)
    data["material"]["diffuse_map"] = "meshes/spot-texture.png"
    scene = jp.scene_from_dict(data, base_dir=jp.example_path("."))
    np.testing.assert_array_equal(np.asarray(scene.material.diffuse_map.texels), np.asarray(texture.texels))
    data["material"]["diffuse_map"] = {"path": "meshes/spot-texture.png", "wrap": "mirror"}
    with pytest.raises(jp.SceneError, match=r"material.diffuse_map.wrap: expected one of \['repeat', 'clamp'\]"):
        jp.scene_from_dict(data, base_dir=jp.example_path("."))


def test_a_mirrored_object_shows_its_texture_mirrored():
    # A mirroring transform turns each triangle's corners round ((0, 1, 2) -> (1, 0, 2));
    # its texture coordinates must turn with them.
    def image(scale):
        data = {"image": {"width": 48, "height": 48}, "camera": {"eye": [0, 0.2, 3], "target": [0, 0.2, 0]},
                "shading": "flat", "lights": [{"position": [0, 0, 1, 0]}],
                "meshes": [{"path": "meshes/spot.obj", "transform": {"scale": scale},
                            "material": {"diffuse": [1, 1, 1, 1], "diffuse_map": "meshes/spot-texture.png"}}]}
        return np.asarray(jp.render(jp.scene_from_dict(data, base_dir=jp.example_path("."))))
    np.testing.assert_allclose(image([-1, 1, 1]), image([1, 1, 1])[:, ::-1], atol=1e-5)


def test_export_writes_texture_coordinates_vertex_colours_and_the_map(tmp_path):
    from jaxphong.cli import main

    scene_path = _scene_files(tmp_path, "map_Kd -clamp on tex.png")
    (tmp_path / "out").mkdir()
    assert main(["export", str(scene_path), "--obj", str(tmp_path / "out" / "x.obj")]) == 0
    scene = jp.load_scene(scene_path)
    again = jp.load_obj(tmp_path / "out" / "x.obj")
    np.testing.assert_allclose(np.asarray(again.vertex_colors), np.asarray(scene.mesh.vertex_colors))
    uv = lambda m: np.asarray(m.texcoords)[np.asarray(m.face_texcoords)]
    np.testing.assert_allclose(uv(again), uv(scene.mesh))
    (m,), _ = read_mtl(tmp_path / "out" / "x.mtl")
    assert m.diffuse_map_wrap == "clamp" and os.path.basename(m.diffuse_map) == "x-a.png"
    np.testing.assert_allclose(read_texels(m.diffuse_map), np.asarray(scene.material.diffuse_map[0].texels), atol=8e-6)
