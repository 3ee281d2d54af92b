"""Gradients through the renderer: against central differences, finite at every kink.

Float64 checks run inside `jax.enable_x64(True)`, so the rest of the suite stays float32.
"""


import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import jaxphong as jp
import scenes

# Every parameter a user could fit, as (name, path into the Scene).
PARAMS = {
    "material.ambient": lambda s: s.material.ambient,
    "material.diffuse": lambda s: s.material.diffuse,
    "material.specular": lambda s: s.material.specular,
    "material.emission": lambda s: s.material.emission,
    "material.shininess": lambda s: s.material.shininess,
    "lights.ambient": lambda s: s.lights.ambient,
    "lights.diffuse": lambda s: s.lights.diffuse,
    "lights.specular": lambda s: s.lights.specular,
    "lights.position": lambda s: s.lights.position,  # point, spot and directional lights
    "lights.spot_direction": lambda s: s.lights.spot_direction,
    "lights.spot_exponent": lambda s: s.lights.spot_exponent,
    "lights.constant_attenuation": lambda s: s.lights.constant_attenuation,
    "lights.linear_attenuation": lambda s: s.lights.linear_attenuation,
    "lights.quadratic_attenuation": lambda s: s.lights.quadratic_attenuation,
    "light_model.ambient": lambda s: s.light_model.ambient,
}


def get_params(scene):
    return {k: f(scene) for k, f in PARAMS.items()}


def set_params(scene, params):
    return eqx.tree_at(lambda s: [PARAMS[k](s) for k in PARAMS], scene, [params[k] for k in PARAMS])


def random_scene(seed, shading, specular_model, dtype):
    rng = np.random.default_rng(seed)
    u = lambda lo, hi, n=None: np.asarray(rng.uniform(lo, hi, n)).tolist()
    material = {"ambient": u(0.05, 0.5, 4), "diffuse": u(0.1, 0.8, 4), "specular": u(0.1, 0.6, 4),
                "emission": u(0.0, 0.1, 4), "shininess": u(2, 40)}
    lights = [
        {"position": u(-2, 2, 3) + [1], "ambient": u(0, 0.1, 4), "diffuse": u(0.3, 0.9, 4), "specular": u(0.2, 0.8, 4),
         "constant_attenuation": u(0.5, 1.5), "linear_attenuation": u(0.01, 0.3), "quadratic_attenuation": u(0.01, 0.2)},
        {"position": [u(-0.5, 0.5), 3.0, 2.5, 1], "spot_direction": [0, -1.0, -0.9], "spot_cutoff": u(25, 45),
         "spot_exponent": u(0.5, 6), "diffuse": u(0.3, 0.9, 4), "specular": u(0.2, 0.6, 4),
         "linear_attenuation": u(0.01, 0.2)},
        {"position": u(-1, 1, 2) + [1.0, 0], "diffuse": u(0.1, 0.4, 4), "specular": u(0.1, 0.3, 4)},
    ]
    for l in lights:
        l["position"][2] = abs(l["position"][2]) + 0.5  # in front, to light what we see
    scene = scenes.make("spot", "point", shading, size=(24, 20), material=material,
                        light_model={"ambient": u(0.05, 0.3, 4), "local_viewer": bool(seed % 2)},
                        specular_model=specular_model)
    scene = scene.replace(lights=jp.Light(**{k: jnp.asarray([l.get(k, v) for l in lights], dtype)
                                             for k, v in jp._scene.LIGHT_DEFAULTS.items()}))
    return jax.tree.map(lambda x: x.astype(dtype) if eqx.is_inexact_array(x) else x, scene)


def _loss(params, scene, surf, weights, clamp=True):
    image = jp.shade_scene(set_params(scene, params), surf, clamp=clamp)
    return jnp.sum(weights * image)


# Jitted once at module level, with the scene as an argument, so that hypothesis's
# examples (same shapes, new values) reuse the compiled code.
_grads = {
    "grad": eqx.filter_jit(jax.grad(_loss)),
    "jacfwd": eqx.filter_jit(jax.jacfwd(_loss)),
    "jacrev": eqx.filter_jit(jax.jacrev(_loss)),
}


@eqx.filter_jit
def _central_differences(params, scene, surf, weights, h):
    from jax.flatten_util import ravel_pytree
    x, unravel = ravel_pytree(params)
    f = jax.vmap(lambda x: _loss(unravel(x), scene, surf, weights))

    def central(step):
        steps = step * jnp.eye(x.size, dtype=x.dtype)
        return (f(x + steps) - f(x - steps)) / (2 * step)

    # Richardson extrapolation: O(h^4) truncation error, so h can stay large enough that
    # rounding does not dominate.
    return unravel((4 * central(h / 2) - central(h)) / 3)


def loss_fn(scene, surf, weights, clamp=True):
    return lambda params: _loss(params, scene, surf, weights, clamp)


def rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-9)


CASES = [(sh, sp) for sh in ("flat", "gouraud", "phong") for sp in ("blinn", "phong")]


@pytest.mark.parametrize("shading,specular_model", CASES)
@settings(max_examples=2, deadline=None, derandomize=True, database=None, phases=(Phase.explicit, Phase.generate),
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
def test_grad_jacfwd_jacrev_match_central_differences_float64(shading, specular_model, seed):
    with jax.enable_x64(True):
        scene = random_scene(seed, shading, specular_model, jnp.float64)
        surf = jp.scene_surface(scene)
        weights = jnp.asarray(np.random.default_rng(seed).normal(size=(20, 24, 4)))
        params = get_params(scene)
        fd = {k: np.array(v) for k, v in _central_differences(params, scene, surf, weights, 2e-5).items()}
        # w is a switch between directional (0) and positional lights, not a parameter:
        # moving it off 0 changes the kind of light. Its derivative there is not compared.
        directional = np.asarray(scene.lights.position[:, 3]) == 0
        for name, grad_fn in _grads.items():
            grad = {k: np.array(v) for k, v in grad_fn(params, scene, surf, weights).items()}
            for k in PARAMS:
                assert np.isfinite(grad[k]).all(), (name, k)
                if k == "lights.position":
                    grad[k][directional, 3] = fd[k][directional, 3] = 0.0
                assert rel_err(grad[k], fd[k]) <= 1e-6, (name, k, grad[k], fd[k])
        # The scene exercises every parameter: none of the gradients is identically zero.
        for k in PARAMS:
            if k not in ("lights.spot_direction", "lights.spot_exponent") or shading != "flat":
                assert np.abs(fd[k]).max() > 0, k


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_image_jacobian_float64_forward_and_reverse(shading):
    with jax.enable_x64(True):
        scene = random_scene(7, shading, "blinn", jnp.float64)
        surf = jp.scene_surface(scene)
        f = jax.jit(lambda kd: jp.shade_scene(set_params(scene, {**get_params(scene), "material.diffuse": kd}), surf))
        kd = scene.material.diffuse
        jf = np.asarray(jax.jacfwd(f)(kd))
        jr = np.asarray(jax.jacrev(f)(kd))
        assert jf.shape == (20, 24, 4, 4)
        fd = np.stack([(np.asarray(f(kd + h)) - np.asarray(f(kd - h))) / 2e-6
                       for h in 1e-6 * np.eye(4)], axis=-1)
        assert rel_err(jf, fd) <= 1e-6 and rel_err(jr, fd) <= 1e-6


@pytest.mark.parametrize("shading", ["gouraud", "phong"])
def test_float32_gradients_within_stated_tolerance(shading):
    # Float32 (the default for fitting): central differences with h = 1e-2 on a smooth
    # loss, compared at 2e-2 relative: float32 rounding of the loss limits FD accuracy.
    scene = random_scene(3, shading, "blinn", jnp.float32)
    surf = jp.scene_surface(scene)
    weights = jnp.asarray(np.random.default_rng(3).uniform(size=(20, 24, 4)), jnp.float32)
    loss = loss_fn(scene, surf, weights, clamp=False)
    params = get_params(scene)
    grad = jax.jit(jax.grad(loss))(params)
    with jax.enable_x64(True):
        scene64 = random_scene(3, shading, "blinn", jnp.float64)
        loss64 = loss_fn(scene64, jp.scene_surface(scene64), weights.astype(jnp.float64), clamp=False)
        g64 = jax.jit(jax.grad(loss64))(get_params(scene64))
    for k in PARAMS:
        assert rel_err(grad[k], g64[k]) <= 1e-3, k


def test_cached_fragments_gradient_equals_full_render():
    scene = random_scene(11, "phong", "blinn", jnp.float32)
    weights = jnp.asarray(np.random.default_rng(1).normal(size=(20, 24, 4)), jnp.float32)
    full = jax.jit(jax.grad(lambda p: jnp.sum(weights * jp.render(set_params(scene, p)))))(get_params(scene))
    fragments = jp.rasterize_scene(scene)
    cached = jax.jit(jax.grad(lambda p: jnp.sum(weights * jp.shade(
        fragments, scene.mesh, scene.camera, set_params(scene, p).lights, set_params(scene, p).material,
        set_params(scene, p).light_model, shading=scene.shading, specular_model=scene.specular_model,
        background=scene.background))))(get_params(scene))
    # `render` sums over its packed covered pixels, in another order: float32 rounding,
    # which scales with the sum of the terms' magnitudes, not with a component that
    # cancels (3.7e-5 relative seen; 3.8e-5 on a component of 0.18 beside 3.05 with the
    # suite's fast-compile emitters): within 2e-5 of each parameter's largest component.
    for k in PARAMS:
        a, b = np.asarray(full[k]), np.asarray(cached[k])
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=2e-5 * float(np.abs(b).max()))


# ----------------------------------------------------------------------------- kinks

def lit(point, normal, material, light, global_ambient=(0, 0, 0, 1), **kw):
    return jp.lighting(jnp.asarray(point, float), jnp.asarray(normal, float), material, light,
                       jnp.asarray(global_ambient, float), local_viewer=kw.pop("local_viewer", False), **kw)


def finite(tree):
    return all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(tree))


def test_kink_diffuse_at_n_dot_l_zero_takes_the_lit_side():
    m = jp.Material(ambient=(0, 0, 0, 1), diffuse=(1, 1, 1, 1))
    @jax.jit
    def red(t):  # a directional light towards (1, 0, t): n.L = t / sqrt(1 + t^2), exactly 0 at t = 0
        light = jp.Light(position=jnp.stack([1.0, 0.0, t, 0.0]), specular=(0, 0, 0, 1))
        return lit([0, 0, 0], [0, 0, 1], m, light)[0]
    at = jnp.asarray(0.0)
    assert float(red(at)) == 0.0
    g = float(jax.grad(red)(at))
    assert np.isfinite(g) and g == pytest.approx(1.0, abs=1e-6)  # d(n.L)/dt from the lit side
    assert float(jax.grad(red)(at - 0.1)) == 0.0  # unlit side: flat


def test_kink_specular_switch_at_n_dot_l_zero_is_zero_and_finite():
    m = jp.Material(ambient=(0, 0, 0, 1), diffuse=(0, 0, 0, 1), specular=(1, 1, 1, 1), shininess=0.0)
    @jax.jit
    def spec(pos):
        return lit([0, 0, 0], [0, 0, 1], m, jp.Light(position=pos))[0]
    pos = jnp.array([1.0, 0.0, 0.0, 0.0])  # grazing: n.L = 0, so f_i = 0
    assert float(spec(pos)) == 0.0
    g = jax.grad(spec)(pos)
    assert finite(g) and np.all(np.asarray(g) == 0)


@pytest.mark.parametrize("shininess", [0.0, 0.5, 3.0])
def test_kink_pow_at_zero_base_and_zero_exponent(shininess):
    # n.h = 0: the light straight above, the viewer at grazing with a local viewer.
    m = jp.Material(ambient=(0, 0, 0, 1), diffuse=(0, 0, 0, 1), specular=(1, 1, 1, 1), shininess=shininess)
    light = jp.Light(position=(0.0, 0.0, 1.0, 0.0))
    f = jax.jit(lambda s, n: lit([0, 0, 0], n, eqx.tree_at(lambda m: m.shininess, m, s), light)[0])
    val = f(jnp.asarray(shininess), jnp.array([0.0, 0.0, 1.0]))
    assert np.isfinite(float(val))
    gs = jax.grad(f, argnums=(0, 1))(jnp.asarray(shininess), jnp.array([0.6, 0.0, 0.8]))
    assert finite(gs)
    # base exactly 0 with exponent 0 is 1 (OpenGL) where lit
    light2 = jp.Light(position=(1.0, 0.0, 1.0, 0.0))  # n.L > 0; half vector (sin, 0, cos)
    m0 = eqx.tree_at(lambda m: m.shininess, m, jnp.asarray(0.0))
    assert float(lit([0, 0, 0], [0, 0, 1], m0, light2)[0]) == pytest.approx(1.0)
    assert finite(jax.grad(jax.jit(lambda s: lit([0, 0, 0], [-1, 0, 0.0001], eqx.tree_at(
        lambda m: m.shininess, m, s), light2)[0]))(jnp.asarray(shininess)))


def test_kink_spot_cone_edge_inside_derivative_and_outside_zero():
    m = jp.Material(ambient=(0, 0, 0, 1), diffuse=(1, 1, 1, 1))
    cutoff = 30.0
    @jax.jit
    def red(angle_deg):  # the spot axis tilted so that the point sits at angle_deg off-axis
        a = jnp.deg2rad(angle_deg)
        light = jp.Light(position=(0, 0, 1, 1), spot_direction=jnp.stack([jnp.sin(a), 0.0, -jnp.cos(a)]),
                         spot_cutoff=cutoff, spot_exponent=2.0, specular=(0, 0, 0, 1))
        return lit([0, 0, 0], [0, 0, 1], m, light)[0]
    inside = float(jax.grad(red)(jnp.asarray(cutoff - 1e-3)))
    edge = float(jax.grad(red)(jnp.asarray(cutoff)))
    outside = float(jax.grad(red)(jnp.asarray(cutoff + 1e-3)))
    assert np.isfinite(edge) and outside == 0.0
    assert edge == pytest.approx(inside, rel=1e-2)


def test_spot_cutoff_gradient_zero_with_hard_cone_nonzero_with_smooth_edge():
    scene = scenes.make("spot", "spot", "phong", size=(32, 32))
    surf = jp.scene_surface(scene)
    @functools.partial(jax.jit, static_argnums=1)
    def total(cutoff, edge):
        lights = eqx.tree_at(lambda l: l.spot_cutoff, scene.lights, cutoff)
        return jnp.sum(jp.shade_scene(scene.replace(lights=lights), surf, spot_edge_deg=edge))
    c = jnp.array([10.0])  # a cone whose edge crosses the mesh
    assert float(jnp.abs(jax.grad(total)(c, 0.0)).max()) == 0.0
    g = jax.grad(total)(c, 3.0)
    fd = (total(c + 0.05, 3.0) - total(c - 0.05, 3.0)) / 0.1
    assert float(g[0]) > 0 and float(g[0]) == pytest.approx(float(fd), rel=5e-2)
    # the smooth edge only changes the image near the cone edge, and is off by default
    np.testing.assert_array_equal(np.asarray(jp.shade_scene(scene, surf)),
                                  np.asarray(jp.shade_scene(scene, surf, spot_edge_deg=0.0)))


def test_kink_final_clamp_saturated_is_zero_unclamped_is_not():
    scene = scenes.make("spot", "directional", "phong", size=(24, 20))
    surf = jp.scene_surface(scene)
    def total(kd, clamp):
        m = eqx.tree_at(lambda m: m.diffuse, scene.material, kd)
        return jnp.sum(jp.shade_scene(scene.replace(material=m), surf, clamp=clamp)[..., 0])
    bright = jnp.array([5.0, 0.5, 0.5, 1.0])  # red saturates where well lit
    @functools.partial(jax.jit, static_argnums=1)
    def red(kd0, clamp):
        m = eqx.tree_at(lambda m: m.diffuse, scene.material, bright.at[0].set(kd0))
        return jp.shade_scene(scene.replace(material=m), surf, clamp=clamp)[..., 0]
    raw = np.asarray(red(bright[0], False))
    d_clamped = np.asarray(jax.jacfwd(red)(bright[0], True))
    d_raw = np.asarray(jax.jacfwd(red)(bright[0], False))
    saturated = raw > 1
    assert saturated.sum() > 20 and (np.asarray(surf.coverage) & ~saturated).sum() > 5
    assert np.all(d_clamped[saturated] == 0)
    assert np.all(d_raw[saturated] > 0)
    np.testing.assert_allclose(d_clamped[~saturated], d_raw[~saturated])


def test_kink_light_on_a_surface_point_and_zero_normals():
    m = jp.Material(specular=(1, 1, 1, 1), shininess=10.0)
    @jax.jit
    def f(pos, n):
        light = jp.Light(position=pos, constant_attenuation=0.0, linear_attenuation=1.0)
        return jnp.sum(lit([0.3, 0.2, -1.0], n, m, light, local_viewer=True))
    pos = jnp.array([0.3, 0.2, -1.0, 1.0])  # exactly at the lit point
    for n in (jnp.array([0.0, 0.0, 1.0]), jnp.zeros(3)):
        assert np.isfinite(float(f(pos, n)))
        assert finite(jax.grad(f, argnums=(0, 1))(pos, n))


def test_background_pixels_have_zero_gradient():
    scene = scenes.make("spot", "point", "gouraud", size=(24, 20))
    surf = jp.scene_surface(scene)
    empty = ~np.asarray(surf.coverage)
    assert empty.any()
    jac = jax.jit(jax.jacrev(lambda kd: jp.shade_scene(scene.replace(material=eqx.tree_at(
        lambda m: m.diffuse, scene.material, kd)), surf)))(scene.material.diffuse)
    assert np.all(np.asarray(jac)[empty] == 0)
