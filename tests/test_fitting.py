"""Recovering materials and attenuation from images (issue 4)."""

import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import fitting
import jaxphong as jp
import scenes

TRUE = {"ambient": [0.2, 0.1, 0.05, 1], "diffuse": [0.7, 0.35, 0.2, 1], "specular": [0.5, 0.45, 0.4, 1],
        "shininess": 30}


def truth_scene(shading="phong", size=(96, 96), lights=None, material=None, **kw):
    s = scenes.make("spot", "point", shading, size=size, material=material or TRUE,
                    light_model={"local_viewer": True, "ambient": [0.1, 0.1, 0.1, 1]}, **kw)
    if lights is not None:
        s = s.replace(lights=lights)
    return s


def perturbed(scene, kd=(0.3, 0.6, 0.5), ks=(0.2, 0.2, 0.2), shininess=12.0):
    """An initial guess at least 50% off in every fitted value."""
    m = eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), scene.material,
                    (jnp.array([*kd, 1.0]), jnp.array([*ks, 1.0]), jnp.asarray(shininess)))
    return scene.replace(material=m)


def rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b)))


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_noise_free_float_targets_recover_to_1e_minus_4(shading):
    truth = truth_scene(shading)
    target = np.asarray(jp.render(truth))
    moves, guess = [], perturbed(truth)
    fit = fitting.fit  # imported (on first use, ~0.5 s) before the clock starts: the parts time the call
    wall = time.perf_counter()
    result = fit(guess, target, "kd,ks,shininess",
                         callback=lambda step, loss, move, params: moves.append(move))
    wall = time.perf_counter() - wall
    assert result.status == "converged", result.message
    # At the float rounding floor LM rejects every step; the fit stops after two of them
    # (the final one ends the loop before the callback) instead of waiting for the trust
    # radius to shrink below rtol (11 extra steps seen on spot at 256x256).
    trailing = len(moves) - len(np.trim_zeros(np.asarray(moves) > 0, "b"))
    assert trailing <= 1, moves
    assert rel(result.params["material.diffuse"], TRUE["diffuse"][:3]) < 1e-4
    assert rel(result.params["material.specular"], TRUE["specular"][:3]) < 1e-4
    assert rel(result.params["material.shininess"], [30.0]) < 1e-4
    assert result.unidentified == []
    assert result.rmse < 1e-4 < result.initial_rmse
    assert result.compile_seconds > 0 and result.trace_seconds > 0 and result.seconds > 0 and result.steps > 0
    # The parts account for the fit's wall time (argument checks aside).
    parts = (result.setup_seconds + result.compile_seconds + result.trace_seconds + result.seconds
             + result.report_seconds)
    assert result.setup_seconds > 0 and result.report_seconds > 0
    assert 0.9 * wall <= parts <= wall, (parts, wall)


def test_eight_bit_png_targets(tmp_path):
    import imageio.v3 as iio

    from jaxphong._io import write_image

    truth = truth_scene("phong", size=(128, 128))
    path = tmp_path / "t.png"
    write_image(path, jp.render(truth))
    target = iio.imread(path) / 255.0
    result = fitting.fit(perturbed(truth), target, "kd,ks,shininess")
    assert result.status == "converged", result.message
    assert np.max(np.abs(np.asarray(result.params["material.diffuse"]) - TRUE["diffuse"][:3])) < 2e-3
    assert np.max(np.abs(np.asarray(result.params["material.specular"]) - TRUE["specular"][:3])) < 2e-3
    assert rel(result.params["material.shininess"], [30.0]) < 0.02
    assert result.rmse > 1e-4  # quantisation is visible in the residual


@pytest.mark.parametrize("shading", ["gouraud", "phong"])
def test_targets_rendered_by_mesa(mesa, shading):
    truth = truth_scene(shading, size=(128, 128))
    target = mesa.render(truth)
    result = fitting.fit(perturbed(truth), target, "kd,ks,shininess")
    assert result.status == "converged", result.message
    assert np.max(np.abs(np.asarray(result.params["material.diffuse"]) - TRUE["diffuse"][:3])) < 1e-3
    assert np.max(np.abs(np.asarray(result.params["material.specular"]) - TRUE["specular"][:3])) < 1e-3
    assert rel(result.params["material.shininess"], [30.0]) < 0.01


def _lamp_at(scene, factor):
    target = np.array(scenes.CAMERAS["spot"]["target"], float)
    pos = np.asarray(scene.lights.position[0, :3])
    moved = target + factor * (pos - target)
    return scene.replace(lights=eqx.tree_at(lambda l: l.position, scene.lights,
                                            scene.lights.position.at[0, :3].set(jnp.asarray(moved))))


def _guess_attenuation(scene):
    return scene.replace(lights=eqx.tree_at(lambda l: (l.linear_attenuation, l.quadratic_attenuation),
                                            scene.lights, (jnp.array([0.3]), jnp.array([0.01]))))


def test_attenuation_from_two_distances():
    truth = truth_scene("phong", size=(96, 96))
    truths = [_lamp_at(truth, 1.0), _lamp_at(truth, 2.5)]
    targets = [np.asarray(jp.render(s)) for s in truths]
    guesses = [_guess_attenuation(perturbed(s)) for s in truths]
    result = fitting.fit(guesses, targets, "kd,ks,shininess,attenuation")
    assert result.status == "converged", result.message
    k1, k2 = float(truth.lights.linear_attenuation[0]), float(truth.lights.quadratic_attenuation[0])
    assert rel(result.params["lights[0].linear_attenuation"], [k1]) < 0.02
    assert rel(result.params["lights[0].quadratic_attenuation"], [k2]) < 0.02
    assert not any("attenuation" in u for u in result.unidentified), result.unidentified
    assert len(result.scenes) == 2


def test_attenuation_from_one_image_is_reported_poorly_determined():
    truth = truth_scene("phong", size=(96, 96))
    target = np.asarray(jp.render(truth))
    result = fitting.fit(_guess_attenuation(perturbed(truth)), target, "kd,ks,shininess,attenuation")
    assert any("attenuation" in u for u in result.unidentified), result.unidentified


def test_shininess_without_a_visible_highlight_is_undetermined():
    # A matte target: no highlight anywhere, so nothing in the images fixes shininess.
    material = {**TRUE, "specular": [0.0, 0.0, 0.0, 1], "shininess": 30}
    truth = truth_scene("phong", material=material)
    target = np.asarray(jp.render(truth))
    result = fitting.fit(perturbed(truth, ks=(0.05, 0.05, 0.05), shininess=40.0), target, "kd,ks,shininess")
    assert "material.shininess" in result.unidentified, result.unidentified
    assert 0 < result.params["material.shininess"][0] < 128
    assert rel(result.params["material.diffuse"], TRUE["diffuse"][:3]) < 1e-3


@pytest.mark.parametrize("solver", ["gauss-newton", "dogleg", "bfgs", "adam"])
def test_every_solver_has_the_same_signature_and_reports_honestly(solver):
    truth = truth_scene("gouraud", size=(64, 64))
    target = np.asarray(jp.render(truth))
    guess = perturbed(truth, ks=TRUE["specular"][:3], shininess=TRUE["shininess"])  # only kd is off
    result = fitting.fit(guess, target, "kd", solver=solver, max_steps=200)
    assert result.status in ("converged", "max_steps")
    if result.status == "converged":
        assert rel(result.params["material.diffuse"], TRUE["diffuse"][:3]) < 1e-3
    else:
        assert result.steps == 200


def test_max_steps_is_reported_not_claimed_as_success():
    truth = truth_scene("gouraud", size=(64, 64))
    target = np.asarray(jp.render(truth))
    result = fitting.fit(perturbed(truth), target, "kd,ks,shininess", max_steps=2)
    assert result.status == "max_steps" and result.steps == 2 and not result.converged


def test_saturated_target_pixels_are_censored():
    bright = {**TRUE, "diffuse": [0.95, 0.4, 0.2, 1], "specular": [0.9, 0.9, 0.9, 1]}
    lights = jp.Light(position=[1.5, 2.0, 2.5, 1], diffuse=[2.0, 2.0, 2.0, 1])
    truth = truth_scene("phong", material=bright, lights=lights)
    target = np.asarray(jp.render(truth))
    assert (target[..., 0] >= 1).mean() > 0.05
    result = fitting.fit(perturbed(truth), target, "kd,ks,shininess")
    assert result.status == "converged"
    assert rel(result.params["material.diffuse"], bright["diffuse"][:3]) < 1e-3


@pytest.mark.parametrize("free,message", [
    ("kd,colour", "colour: unknown parameter"),
    ("material.back.diffuse", "no back material"),
    ("lights[3].diffuse", "has 1 light"),
    ("lights[0].spot_exponent", "not a spot light"),
    ("", "no free parameters"),
])
def test_bad_parameter_names(free, message):
    truth = truth_scene("gouraud", size=(32, 32))
    with pytest.raises(fitting.ParameterError, match=message):
        fitting.fit(truth, np.zeros((32, 32, 3)), free)


def test_bad_targets():
    truth = truth_scene("gouraud", size=(32, 32))
    with pytest.raises(fitting.FitError, match="target is 16x32 but the scene renders 32x32"):
        fitting.fit(truth, np.zeros((32, 16, 3)), "kd")
    with pytest.raises(fitting.FitError, match="no pixel to fit"):
        fitting.fit(truth, np.zeros((32, 32, 3)), "kd", masks=np.zeros((32, 32), bool))


def test_interrupt_returns_best_so_far():
    truth = truth_scene("gouraud", size=(64, 64))
    target = np.asarray(jp.render(truth))
    losses = []

    def stop_at_three(step, loss, step_size, values):
        losses.append(loss)
        if step == 3:
            raise KeyboardInterrupt

    result = fitting.fit(perturbed(truth), target, "kd,ks,shininess", callback=stop_at_three)
    assert result.status == "interrupted" and result.steps == 3
    assert result.rmse ** 2 * 3 * np.asarray(jp.rasterize_scene(truth).coverage).sum() == pytest.approx(min(losses), rel=1e-4)
    assert result.rmse < result.initial_rmse


def test_auto_frees_specular_for_a_shiny_target_and_not_for_a_matte_one():
    # Terms "auto" does not free keep the scene's values: a scene that says "no highlight"
    # (k_s 0) asks whether the images need one.
    truth = scenes.make("spot", "directional", "gouraud", size=(64, 48))
    shiny = np.asarray(jp.render(truth))
    m = truth.material
    matte_scene = truth.replace(material=eqx.tree_at(lambda m: m.specular, m, m.specular.at[:3].set(0.0)))
    r = fitting.fit(matte_scene, shiny, "auto")
    kept = r.selection[-1]["kept"]
    assert "specular" in kept and r.converged
    np.testing.assert_allclose(r.params["material.specular"], np.asarray(truth.material.specular[:3]), rtol=1e-3)
    matte = np.asarray(jp.render(matte_scene))
    r = fitting.fit(matte_scene, matte, "auto")
    assert "specular" in r.selection[-1]["dropped"]
    assert "material.specular" not in r.params
    np.testing.assert_allclose(r.params["material.diffuse"], np.asarray(truth.material.diffuse[:3]), rtol=1e-3)


def test_auto_fits_every_model_it_tries_from_several_starts():
    truth = scenes.make("spot", "directional", "gouraud", size=(64, 48))
    m = truth.material
    guess = truth.replace(material=eqx.tree_at(lambda m: (m.diffuse, m.specular), m,
                                               (m.diffuse.at[:3].set(0.3), m.specular.at[:3].set(0.0))))
    r = fitting.fit(guess, np.asarray(jp.render(truth)), "auto", starts=3, seed=1)
    assert "specular" in r.selection[-1]["kept"] and r.starts == 3 and r.ok, (r.message, r.warnings)
    assert 1 <= r.starts_agreeing <= 3 and len(r.start_status) == 3
    tried = [e for e in r.selection if "free" in e]
    assert len(tried) >= 3 and all(1 <= e["starts_agreeing"] <= 3 for e in tried)
    np.testing.assert_allclose(r.params["material.specular"], np.asarray(truth.material.specular[:3]), rtol=1e-3)
    with pytest.raises(fitting.FitError, match="coarse_to_fine"):
        fitting.fit(guess, np.asarray(jp.render(truth)), "auto", starts=3, coarse_to_fine=True)


def test_coarse_to_fine_reaches_the_same_answer():
    truth = scenes.make("spot", "point", "phong", size=(128, 96))
    target = np.asarray(jp.render(truth))
    m = truth.material
    guess = truth.replace(material=eqx.tree_at(lambda m: (m.diffuse, m.specular), m,
                                               (m.diffuse.at[:3].set(0.4), m.specular.at[:3].set(0.2))))
    r = fitting.fit(guess, target, "kd,ks", coarse_to_fine=True)
    assert r.converged and "after" in r.message and "at 64x48" in r.message
    np.testing.assert_allclose(r.params["material.diffuse"], np.asarray(truth.material.diffuse[:3]), rtol=1e-4)


def test_a_wrong_model_is_warned_about_not_returned_as_success():
    truth = scenes.make("spot", "point", "phong", size=(64, 48))
    target = np.asarray(jp.render(truth))
    r = fitting.fit(truth.replace(shading="flat"), target, "kd,ks,shininess")
    assert r.warnings and "noise level" in r.warnings[0] and not r.ok
    # The same residual is no warning when the stated noise explains it.
    quiet = fitting.fit(truth.replace(shading="flat"), target, "kd,ks,shininess", noise=r.rmse)
    assert not any("noise level" in w for w in quiet.warnings)
