"""Textures and vertex colours against Mesa's OpenGL (llvmpipe), at the bar of
test_mesa.py (`assert_matches_mesa`): a float texture (GL_RGBA32F), GL_LINEAR, GL_MODULATE
and GL_SEPARATE_SPECULAR_COLOR, GL_REPEAT and GL_CLAMP_TO_EDGE, several materials with and
without maps, and glColorMaterial(GL_FRONT_AND_BACK, GL_AMBIENT_AND_DIFFUSE) vertex colours,
in flat, gouraud and phong shading."""

import json

import numpy as np
import pytest

import jaxphong as jp
import scenes
from jaxphong._obj import _split_by_group
from test_mesa import SHADINGS, assert_matches_mesa


def _texels(size=(16, 12), seed=0):
    """A texture whose texels vary at every texel (stripes, a checker and noise), in [0, 1],
    alpha below 1 in places: what a wrong row order or texel centre would show."""
    h, w = size
    rng = np.random.default_rng(seed)
    j, i = np.mgrid[0:h, 0:w]
    rgb = np.stack([0.5 + 0.45 * np.sin(i * 1.3), ((i + j) % 2) * 0.6 + 0.3, (j / max(h - 1, 1)) * 0.8 + 0.1], -1)
    rgb = np.clip(rgb + 0.05 * rng.standard_normal(rgb.shape), 0, 1)
    alpha = 1 - 0.3 * ((i // 4 + j // 4) % 2)
    return np.concatenate([rgb, alpha[..., None]], -1)


def _textured(shading, wrap="repeat", scale=1.0, lights="point", size=(96, 80), texels=None, **kw):
    scene = scenes.make("spot", lights, shading, size=size, **kw)
    spot = jp.load_obj(jp.example_path("meshes/spot.obj"))
    mesh = jp.Mesh(scene.mesh.vertices, scene.mesh.faces, scene.mesh.normals, None,
                   np.asarray(spot.texcoords) * scale - 0.13 * (scale != 1), spot.face_texcoords)
    m = scene.material
    tex = jp.Texture(_texels() if texels is None else texels, wrap)
    return scene.replace(mesh=mesh, material=jp.Material(m.ambient, m.diffuse, m.specular, m.emission,
                                                         m.shininess, diffuse_map=tex))


@pytest.mark.parametrize("shading", SHADINGS)
def test_textured_spot(mesa, shading):
    assert_matches_mesa(mesa, _textured(shading))


@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
def test_wrap_modes(mesa, wrap):
    # Texture coordinates scaled to [-0.13, 2.87]: repeated three times, or clamped to the edges.
    assert_matches_mesa(mesa, _textured("gouraud", wrap, scale=3.0))


def test_bright_light_saturates_before_modulation(mesa):
    # Primary colours above 1 are clamped before the texel multiplies them (per vertex in
    # gouraud), and the highlight is added after: not the texel times the clamped sum.
    scene = _textured("gouraud", lights="several", scale_lights=None,
                      material={**scenes.MATERIAL, "diffuse": [1.6, 1.2, 0.9, 1], "specular": [0.9, 0.9, 0.9, 1]})
    assert_matches_mesa(mesa, scene)


def _two_materials(scene):
    """The scene's mesh split in two materials (faces left and right of x = 0), the
    vertices on the cut copied (as an OBJ's groups are); material 0 textured, 1 not."""
    faces = np.asarray(scene.mesh.faces)
    centre = np.asarray(scene.mesh.vertices)[faces].mean(axis=1)
    groups = (centre[:, 0] > 0).astype(np.int64)
    v, n, f, _, copies = _split_by_group(np.asarray(scene.mesh.vertices, np.float64),
                                         np.asarray(scene.mesh.normals, np.float64), faces, groups)
    mesh = jp.Mesh(v, f, n, groups, scene.mesh.texcoords, scene.mesh.face_texcoords)
    m = scene.material
    stack = lambda a, b: np.stack([np.asarray(a), np.asarray(b)])
    other = {"ambient": [0.1, 0.2, 0.3, 1], "diffuse": [0.2, 0.5, 0.8, 1], "specular": [0.5, 0.5, 0.5, 1],
             "emission": [0, 0, 0, 1], "shininess": 40.0}
    material = jp.Material(*(stack(getattr(m, k), other[k]) for k in ("ambient", "diffuse", "specular",
                                                                        "emission", "shininess")),
                           diffuse_map=(m.diffuse_map, None))
    return scene.replace(mesh=mesh, material=material, material_names=("textured", "plain"))


@pytest.mark.parametrize("shading", SHADINGS)
def test_several_materials_with_and_without_maps(mesa, shading):
    scene = _two_materials(_textured(shading, lights="several"))
    fr = jp.rasterize_scene(scene)
    seen = np.asarray(scene.mesh.face_material)[np.asarray(fr.triangle)[np.asarray(fr.coverage)]]
    assert np.bincount(seen, minlength=2).min() > 200, "both materials should be in view"
    assert_matches_mesa(mesa, scene)


def _coloured(shading, alpha=False, texture=False):
    scene = _textured(shading) if texture else scenes.make("spot", "several", shading, size=(96, 80))
    v = np.asarray(scene.mesh.vertices, np.float64)
    colours = np.stack([0.5 + 0.5 * np.sin(7 * v[:, 0]), 0.5 + 0.5 * np.cos(5 * v[:, 1]),
                        0.5 + 0.4 * np.sin(3 * v[:, 2] + 1)], -1)
    if alpha:
        colours = np.concatenate([colours, 0.4 + 0.5 * colours[:, :1]], -1)
    m = scene.mesh
    return scene.replace(mesh=jp.Mesh(m.vertices, m.faces, m.normals, None, m.texcoords, m.face_texcoords, colours))


@pytest.mark.parametrize("shading", SHADINGS)
def test_vertex_colours(mesa, shading):
    assert_matches_mesa(mesa, _coloured(shading, alpha=shading == "phong"))


def test_vertex_colours_with_texture(mesa):
    assert_matches_mesa(mesa, _coloured("phong", texture=True))


def test_textured_objects_one_mirrored(mesa, tmp_path):
    # Each spot of objects.json textured from the scene file (one of them mirrored: its
    # corners turned round, its texture coordinates with them), the Cornell box untextured.
    from test_objects import _PerObject, load

    with open(jp.example_path("objects.json")) as fh:
        data = json.load(fh)
    data["image"] = {"width": 96, "height": 96}
    data["shading"] = "gouraud"
    for entry in data["meshes"][1:3]:
        entry["material"]["diffuse_map"] = {"path": "meshes/spot-texture.png", "wrap": "repeat"}
    scene = load(data)
    assert sum(t is not None for t in scene.material.diffuse_map) == 2
    assert_matches_mesa(_PerObject(mesa, data), scene)
