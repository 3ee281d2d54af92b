"""jaxphong against Mesa's OpenGL (llvmpipe): the same scenes, compared pixel by pixel.

The bar (issue 2): covered-pixel masks agree on >= 99.9% of pixels; on pixels both cover,
>= 99.9% are within 1e-4 of Mesa's float32 value and none is off by more than 1e-2 except
along silhouettes: pixels whose 8-neighbourhood holds an uncovered pixel (in either image)
or both front- and back-facing surfaces (a contour, where a surface folds away or an open
rim occludes what is behind it).

Triangle by triangle: Mesa's visible triangle per pixel is read back too. Where it is the
same as ours, every pixel must be within 1e-2 (nothing is exempt). Where it differs, the
pixel centre lies within rounding of an edge between the two: two float32 vertex pipelines
(ours in JAX, Mesa's in LLVM) snap a vertex to different 1/256-pixel positions when it
lies within a few ulps of a rounding boundary. Such pixels must be at most 0.1% and the
two triangles must touch (share a vertex position), or the pixel must be a silhouette.
"""

import contextlib

import numpy as np
import pytest

import compiled
import jaxphong as jp
import scenes

render = jp.render  # two compiled programs, visibility shared by the scenes of one mesh and size


def _any_near(mask: np.ndarray) -> np.ndarray:
    """True where the 8-neighbourhood (with the pixel itself) holds a True."""
    padded = np.pad(mask, 1, mode="constant", constant_values=False)
    out = np.zeros_like(mask)
    h, w = mask.shape
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            out |= padded[dy:dy + h, dx:dx + w]
    return out


def _silhouette(covered: np.ndarray, front: np.ndarray) -> np.ndarray:
    return _any_near(~covered) | (_any_near(covered & front) & _any_near(covered & ~front))


def assert_matches_mesa(mesa, scene, as_users: bool = False):
    """`as_users`: our image compiled as users' programs are (`compiled.as_users`), not
    with the suite's compile-speed options (images differ by float32 rounding)."""
    ref = mesa.render(scene)
    with compiled.as_users() if as_users else contextlib.nullcontext():
        ours = np.asarray(render(scene))
    fragments = jp.rasterize_scene(scene)
    front, covered = np.asarray(fragments.front_facing), np.asarray(fragments.coverage)
    assert np.all(np.isfinite(ours))
    ref_mask, our_mask = ref[..., 3] > 0, ours[..., 3] > 0
    assert our_mask.mean() > 0.02, "the test scene should show the mesh"
    mask_agree = (ref_mask == our_mask).mean()
    both = ref_mask & our_mask
    err = np.abs(ref - ours).max(axis=-1)
    close = (err[both] <= 1e-4).mean()
    silhouette = _silhouette(covered, front) | _any_near(~ref_mask)
    far = both & (err > 1e-2) & ~silhouette
    lit = ours[both][:, :3].max(axis=-1)
    assert lit.std() > 0.01, "the test scene should not be flat-coloured"
    ref_ids = mesa.triangle_ids(scene)
    our_ids = np.asarray(fragments.triangle)
    same = both & (ref_ids == our_ids)
    differ = both & (ref_ids != our_ids)
    assert differ.mean() <= 1e-3, f"visible triangle differs on {differ.mean():.5f} of pixels"
    verts = np.asarray(scene.mesh.vertices)
    faces = np.asarray(scene.mesh.faces)
    for r, c in zip(*np.nonzero(differ & ~silhouette)):
        a = {tuple(v) for v in verts[faces[our_ids[r, c]]]}
        b = {tuple(v) for v in verts[faces[ref_ids[r, c]]]}
        assert a & b, f"pixel {(r, c)}: triangles {our_ids[r, c]} (ours) and {ref_ids[r, c]} (Mesa) do not touch"
    bad = same & (err > 1e-2)
    assert not bad.any(), f"{bad.sum()} pixels on the same triangle as Mesa off by > 1e-2 (max {err[bad].max():.3g})"
    assert mask_agree >= 0.999, f"coverage agrees on only {mask_agree:.5f} of pixels"
    assert close >= 0.999, f"only {close:.5f} of covered pixels within 1e-4 (max {err[both].max():.3g})"
    far = far & ~differ
    assert not far.any(), f"{far.sum()} interior pixels off by > 1e-2 (max {err[far].max():.3g})"


SHADINGS = ["flat", "gouraud", "phong"]


@pytest.mark.parametrize("shading", SHADINGS)
@pytest.mark.parametrize("lights", ["directional", "point", "spot", "several"])
def test_spot_mesh_each_light_kind(mesa, shading, lights):
    assert_matches_mesa(mesa, scenes.make("spot", lights, shading))


@pytest.mark.parametrize("shading", SHADINGS)
def test_teapot_open_two_sided_local_viewer(mesa, shading):
    # The teapot is open: looking in, back faces show and get the back material.
    scene = scenes.make("teapot", "several", shading, size=(200, 150), scale_lights=2.0,
                        light_model={"two_side": True, "local_viewer": True, "ambient": [0.1, 0.1, 0.1, 1]},
                        material={"front": scenes.MATERIAL,
                                  "back": {"diffuse": [0.2, 0.5, 0.8, 1], "ambient": [0.1, 0.2, 0.3, 1],
                                           "specular": [0.3, 0.3, 0.3, 1], "shininess": 10}})
    fr = jp.rasterize_scene(scene)
    assert (~np.asarray(fr.front_facing) & np.asarray(fr.coverage)).mean() > 0.01, "no back faces visible"
    # Every lighting term and light-model flag: compared as users' programs compile.
    assert_matches_mesa(mesa, scene, as_users=True)


@pytest.mark.parametrize("shading", SHADINGS)
def test_teapot_one_sided_back_faces_use_front_material(mesa, shading):
    assert_matches_mesa(mesa, scenes.make("teapot", "point", shading, size=(200, 150), scale_lights=2.0))


@pytest.mark.parametrize("shading", SHADINGS)
def test_suzanne_quads_with_file_normals(mesa, shading):
    assert_matches_mesa(mesa, scenes.make("suzanne", "several", shading, size=(128, 160), scale_lights=1.5))


@pytest.mark.parametrize("shading", SHADINGS)
def test_bunny_attenuated_point_light(mesa, shading):
    assert_matches_mesa(mesa, scenes.make("bunny", "point", shading, size=(192, 192), scale_lights=0.08))


@pytest.mark.parametrize("shading", SHADINGS)
def test_emission_global_ambient_and_phong_exponent_zero(mesa, shading):
    material = {"ambient": [0.2, 0.3, 0.4, 1], "diffuse": [0.5, 0.4, 0.3, 0.7],
                "specular": [0.2, 0.2, 0.2, 1], "emission": [0.1, 0.05, 0.0, 1], "shininess": 0}
    scene = scenes.make("spot", "directional", shading, size=(97, 131), material=material,
                        light_model={"ambient": [0.3, 0.2, 0.1, 1]}, background=[0.1, 0.2, 0.3, 0.0])
    assert_matches_mesa(mesa, scene)


@pytest.mark.parametrize("shading", ["gouraud", "phong"])
def test_high_shininess_local_viewer(mesa, shading):
    scene = scenes.make("spot", "point", shading, material={**scenes.MATERIAL, "shininess": 128},
                        light_model={"local_viewer": True})
    assert_matches_mesa(mesa, scene)


def test_phong_specular_model_per_fragment(mesa):
    # Fixed-function OpenGL only has the half-vector model; the GLSL reference has both.
    assert_matches_mesa(mesa, scenes.make("spot", "several", "phong", specular_model="phong"))


def test_camera_inside_mesh_near_plane_clipping(mesa):
    # The near plane cuts through the teapot: clipped triangles must be neither dropped
    # nor mirrored.
    scene = scenes.make("teapot", "directional", "gouraud", size=(160, 120),
                        light_model={"two_side": True})
    scene = scene.replace(camera=jp.Camera(eye=[0.5, 1.5, 2.5], target=[0, 1.2, -1], fovy_deg=70,
                                           near=2.0, far=30))
    fr = jp.rasterize_scene(scene)
    assert 0.05 < float(np.asarray(fr.coverage).mean()) < 0.98
    assert_matches_mesa(mesa, scene)
