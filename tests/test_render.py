"""render = rasterize + shade: the same image under jit, without it, under vmap; reuse."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import compiled
import jaxphong as jp
import scenes


@pytest.fixture(scope="module", params=["flat", "gouraud", "phong"])
def scene(request):
    return scenes.make("spot", "several", request.param, size=(64, 48),
                       light_model={"two_side": True})


_rasterize = jax.jit(jp.rasterize, static_argnums=(2, 3))


def test_jit_and_eager_agree(scene):
    assert jp.pad_scene(scene).mesh.faces.shape[0] > scene.mesh.faces.shape[0]  # eager pads it
    # Eagerly, `render` runs as two programs compiled with `jp.jit`'s options: the same
    # image as the one program of `jp.jit(render)`, exactly, as users' programs compile
    # (`compiled`). (Plain `jax.jit` compiles with other XLA options: see
    # test_jp_jit_compiles_with_its_options_and_agrees_with_jax_jit.)
    with compiled.as_users():
        eager = np.asarray(jp.render(scene))
        jitted = np.asarray(jp.jit(jp.render)(scene))
        compiled.assert_same_pixels(eager, jitted)
    # (`rasterize_scene` is `rasterize` of the scene's mesh, camera and size; jitted with
    # those as arguments, one program serves the three shadings, which it does not read.)
    np.testing.assert_array_equal(np.asarray(jp.rasterize_scene(scene).triangle),
                                  np.asarray(_rasterize(scene.mesh, scene.camera, scene.width, scene.height).triangle))
    assert np.isfinite(eager).all() and eager.shape == (48, 64, 4)


def test_jp_jit_compiles_with_its_options_and_agrees_with_jax_jit(scene):
    options = jp.compiler_options()
    assert options in ({}, {"xla_cpu_experimental_ynn_fusion_type": ""})
    ours = jp.jit(jp.render)
    # Different fusions, so float32 rounding differs (up to 2e-5 seen, in a highlight).
    np.testing.assert_allclose(np.asarray(ours(scene)), np.asarray(jax.jit(jp.render)(scene)), atol=1e-4)
    # The option reached XLA: no library fusion left in a gradient, whose sums over pixels
    # are what it is for. (Checked in one shading: what XLA is told does not depend on it.)
    if options and jax.default_backend() == "cpu" and scene.shading == "phong":
        loss = lambda mat: jnp.sum(jp.render(scene.replace(material=mat)) ** 2)
        assert "ynn" not in jp.jit(jax.grad(loss)).lower(scene.material).compile().as_text()


def test_compiled_with_adds_options_for_its_block_only():
    traces = []

    def double(x):
        traces.append(1)
        return 2 * x

    f = jp.filter_jit(double)
    base = jp.compiler_options()
    f(jnp.ones(3))
    with jp.compiled_with(xla_backend_optimization_level=1):
        assert jp.compiler_options() == {**base, "xla_backend_optimization_level": 1}
        f(jnp.ones(3))  # other options: compiled again
        with jp.compiled_with(xla_backend_optimization_level=1):
            f(jnp.ones(3))  # the same options, added twice: the same program
        assert jp.jit(double).lower(jnp.ones(3)).compile() is not None
    assert jp.compiler_options() == base
    f(jnp.ones(3))  # the first program, reused
    assert len(traces) == 3  # two compilations of f, one lowering of jp.jit(double)


def test_vmap_over_a_batch_of_materials(scene):
    rng = np.random.default_rng(0)
    diffuse = jnp.asarray(rng.uniform(0.1, 0.9, (5, 4)))
    shininess = jnp.asarray(rng.uniform(1, 60, 5))
    surf = jp.scene_surface(scene)

    def one(d, s):
        m = eqx.tree_at(lambda m: (m.diffuse, m.shininess), scene.material, (d, s))
        return jp.shade_scene(scene.replace(material=m), surf)

    # jp.jit, as eager `render` compiles with its options (plain jax.jit's differ by up to
    # ~2e-5 at a flat-shaded sliver, where the face normal's cross product cancels).
    batch = np.asarray(jp.jit(jax.vmap(one))(diffuse, shininess))
    for i in range(5):
        m = eqx.tree_at(lambda m: (m.diffuse, m.shininess), scene.material, (diffuse[i], shininess[i]))
        np.testing.assert_allclose(batch[i], np.asarray(jp.render(scene.replace(material=m))), atol=1e-5)


def test_shading_cached_fragments_equals_render(scene):
    fragments = jp.rasterize_scene(scene)

    @jp.jit  # compiled as eager `render` is (see test_vmap_over_a_batch_of_materials)
    def via_cache(fragments, scene):
        return jp.shade(fragments, scene.mesh, scene.camera, scene.lights, scene.material,
                        scene.light_model, shading=scene.shading, specular_model=scene.specular_model,
                        background=scene.background)
    via_cache = via_cache(fragments, scene)
    np.testing.assert_allclose(np.asarray(via_cache), np.asarray(jp.render(scene)), atol=1e-5)


def test_background_and_alpha(scene):
    image = np.asarray(jp.render(scene.replace(background=jnp.array([0.1, 0.2, 0.3, 0.4]))))
    cov = np.asarray(jp.rasterize_scene(scene).coverage)
    np.testing.assert_allclose(image[~cov], np.broadcast_to([0.1, 0.2, 0.3, 0.4], image[~cov].shape))
    np.testing.assert_allclose(image[cov][:, 3], 1.0, atol=1e-6)


def test_light_at_a_vertex_and_zero_attenuation_denominator():
    scene = scenes.make("spot", "point", "gouraud", size=(32, 32))
    v = scene.mesh.vertices[17]
    lights = jp.Light(position=jnp.concatenate([v, jnp.ones(1)]), constant_attenuation=0.0,
                      linear_attenuation=1.0)
    image = np.asarray(jax.jit(jp.render)(scene.replace(lights=lights)))
    assert np.isfinite(image).all()


def _framed(shading, fovy):
    # At least 128x128 pixels: smaller images are shaded whole, never packed to a quarter.
    scene = scenes.make("spot", "point", shading, size=(160, 128))
    assert scene.width * scene.height >= jp._render._PACK_MIN_PIXELS
    return scene.replace(camera=eqx.tree_at(lambda c: c.fovy_deg, scene.camera, jnp.asarray(fovy)))


def _whole(scene):  # every pixel lit: what `render` shortcuts
    return jp.shade_scene(scene, jp.scene_surface(scene))


@pytest.mark.parametrize("shading, fovy", [("phong", 45.0), ("phong", 30.0), ("flat", 60.0), ("gouraud", 45.0)])
def test_render_shades_packed_covered_pixels_exactly_as_the_whole_image(shading, fovy):
    # `render` shades only the covered pixels, packed into a quarter of the image where
    # they fit, else into all of it: coverage 15%, 34% and 8% at these fields of view.
    scene = _framed(shading, fovy)
    fraction = float(np.mean(np.asarray(jp.rasterize_scene(scene).coverage)))
    assert (fraction <= 0.25) == (fovy != 30.0), fraction
    # The same arithmetic, fused differently: float32 rounding (1.4e-6 seen).
    jitted = np.asarray(jp.jit(jp.render)(scene))
    np.testing.assert_allclose(jitted, np.asarray(jp.jit(_whole)(scene)), atol=1e-5)
    # Eagerly, the buffer is the bucket of the covered count (not a quarter or the whole).
    np.testing.assert_allclose(np.asarray(jp.render(scene)), jitted, atol=1e-5)


def test_render_gradient_through_the_packed_pixels_equals_the_whole_image():
    scene = _framed("phong", 45.0)
    # (jp.jit: the program test_render_shades_packed_covered_pixels_exactly_as_the_whole_image
    # compiled for this shading and size, reused.)
    target = jp.jit(_whole)(scene.replace(material=eqx.tree_at(lambda m: m.shininess, scene.material,
                                                               jnp.asarray(7.0))))

    def loss(render):  # of the material, the lights and the vertices
        def f(p):
            mat, lights, verts = p
            mesh = eqx.tree_at(lambda m: m.vertices, scene.mesh, verts)
            return jnp.sum((render(scene.replace(material=mat, lights=lights, mesh=mesh)) - target) ** 2)
        return f
    p = (scene.material, scene.lights, scene.mesh.vertices)
    g_packed = jax.jit(jax.grad(loss(jp.render)))(p)
    g_whole = jax.jit(jax.grad(loss(_whole)))(p)
    assert any(np.abs(np.asarray(g)).max() > 1e-3 for g in jax.tree.leaves(g_whole))
    # Sums over pixels in a different order: float32 rounding (3e-5 seen on 0.17).
    for a, b in zip(jax.tree.leaves(g_packed), jax.tree.leaves(g_whole)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-4)
