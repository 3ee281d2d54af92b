"""Many fits at once (`fitting.fit_many`): each result what `fit` gives alone, bad problems
reported without stopping the rest, sharded over forced CPU devices, and multi-start."""

import json
import os
import subprocess
import sys

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import fitting
import jaxphong as jp
import scenes

from benchmarks import suite

FREE = "kd,ks,shininess"
SIZE = (64, 64)
# (mesh, kd, ks, shininess): spot, suzanne and bunny fall in one shape bucket at 64x64
# phong (one batch of three meshes), the teapot in another.
CASES = [("spot", (0.7, 0.35, 0.2), (0.5, 0.45, 0.4), 30), ("spot", (0.2, 0.5, 0.7), (0.3, 0.3, 0.3), 60),
         ("suzanne", (0.6, 0.6, 0.3), (0.4, 0.4, 0.4), 20), ("bunny", (0.5, 0.3, 0.6), (0.6, 0.5, 0.4), 45),
         ("teapot", (0.4, 0.7, 0.3), (0.5, 0.5, 0.5), 35), ("teapot", (0.8, 0.2, 0.2), (0.2, 0.3, 0.4), 15)]


def truth(mesh, kd, ks, shininess):
    material = {"ambient": [0.2, 0.1, 0.05, 1], "diffuse": [*kd, 1], "specular": [*ks, 1], "shininess": shininess}
    return scenes.make(mesh, "directional", "phong", size=SIZE, material=material,
                       light_model={"local_viewer": True, "ambient": [0.1, 0.1, 0.1, 1]})


def guessed(scene, kd=(0.3, 0.6, 0.5), ks=(0.2, 0.2, 0.2), shininess=12.0):
    m = eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), scene.material,
                    (jnp.array([*kd, 1.0]), jnp.array([*ks, 1.0]), jnp.asarray(shininess)))
    return scene.replace(material=m)


def problems():
    """(guess scenes, targets) of CASES."""
    truths = [truth(*c) for c in CASES]
    return [guessed(t) for t in truths], [np.asarray(jp.render(t)) for t in truths]


@pytest.fixture(scope="module")
def six():
    guesses, targets = problems()
    return guesses, targets, fitting.fit_many(guesses, targets, FREE, batch="vmap")


def assert_same(a, b, tol=1e-5, batched=False):
    """`a` reports what `b` does: values to `tol`, the rest exactly.

    `batched`: one of them comes from a vmapped batch. Its programs may round otherwise
    than one problem's (the suite compiles with fast-compile XLA options, see
    conftest.py), and these noise-free targets are fitted to float rounding, where that
    decides whether a last step is accepted (a step more or less, and which of the ways
    to converge ends the fit) and sets the sum of squares that the standard errors scale
    with. Those are then compared per unit of the
    RMSE, a ratio that the Jacobian alone sets; the values to a few float32 roundings of
    themselves too (1e-5: a shininess of 60 differed by 8e-7 of it, and a fit stopped at
    its step limit, before converging, by 2.5e-6).
    """
    assert (a.status, a.unidentified, a.ok) == (b.status, b.unidentified, b.ok), (a, b)
    assert abs(a.steps - b.steps) <= (1 if batched else 0), (a.steps, b.steps)
    if batched and a.status == "converged":
        assert a.message.startswith("converged") and b.message.startswith("converged")
    else:
        assert a.message == b.message
    assert a.params.keys() == b.params.keys()
    for name in a.params:
        np.testing.assert_allclose(a.params[name], b.params[name], atol=tol, rtol=1e-5 if batched else 0)
        if batched:
            np.testing.assert_allclose(np.divide(a.stderr[name], a.rmse), np.divide(b.stderr[name], b.rmse), rtol=1e-3)
        else:
            np.testing.assert_allclose(a.stderr[name], b.stderr[name], rtol=1e-3, atol=1e-9)
    assert a.warnings == b.warnings
    assert abs(a.rmse - b.rmse) <= 1e-6 + 1e-3 * b.rmse


def test_fit_many_equals_a_loop_of_fit(six):
    guesses, targets, many = six
    assert len(many) == len(CASES)
    for guess, target, result in zip(guesses, targets, many):
        assert_same(result, fitting.fit(guess, target, FREE), batched=True)
    assert all(r.ok for r in many), [(r.status, r.message, r.unidentified, r.warnings) for r in many]
    # Each result's fitted scene is its own (the material set, the mesh kept).
    assert many[4].scenes[0].mesh.faces.shape == guesses[4].mesh.faces.shape


def test_loop_is_fit_itself(six):
    guesses, targets, many = six
    # One problem after another through fit's own programs: what fit gives, exactly.
    looped = fitting.fit_many(guesses[:2], targets[:2], FREE, batch="loop")
    for a, b in zip(looped, many):
        assert_same(a, b, batched=True)
    alone = fitting.fit(guesses[0], targets[0], FREE)
    assert looped[0].params == alone.params and looped[0].stderr == alone.stderr
    with pytest.raises(fitting.FitError, match="batch"):
        fitting.fit_many(guesses[:1], targets[:1], FREE, batch="pmap")


def test_one_loop_stops_fit_fit_many_and_multistart(six, monkeypatch):
    guesses, targets, many = six
    assert all(r.steps > 1 for r in many[:2])
    # A stall rule that always fires, changed in the one loop: every entry point stops
    # after its first step, stalled.
    monkeypatch.setattr(fitting._loop, "stalled", lambda best_losses, noise: True)
    results = [fitting.fit(guesses[0], targets[0], FREE),
               *fitting.fit_many(guesses[:2], targets[:2], FREE, batch="vmap"),
               *fitting.fit_many(guesses[:2], targets[:2], FREE, batch="loop"),
               fitting.fit_multistart(guesses[0], targets[0], FREE, starts=2)]
    for r in results:
        assert (r.status, r.steps, r.message.split(" (start")[0]) == ("converged", 1, fitting._loop.STALLED), r


def test_problems_of_one_mesh_and_camera_rasterise_once(six, monkeypatch):
    guesses, targets, _ = six
    calls = []
    visibility = fitting._target._visibility
    monkeypatch.setattr(fitting._target, "_visibility", lambda *a: calls.append(1) or visibility(*a))
    # Cases 0 and 1: spot, the same camera (scenes built apart, equal values), other
    # materials and targets; case 2 another mesh.
    results = fitting.fit_many(guesses[:3], targets[:3], FREE, max_steps=2, batch="loop")
    assert len(calls) == 2
    for guess, target, r in zip(guesses[:3], targets[:3], results):
        alone = fitting.fit(guess, target, FREE, max_steps=2)
        assert r.params == alone.params and r.stderr == alone.stderr and r.steps == alone.steps


@pytest.mark.parametrize("batch", ["vmap", "loop"])
def test_bad_problems_are_reported_and_the_rest_finish(six, monkeypatch, batch):
    guesses, targets, _ = six
    # Compact even this small batch: the far guess ends alone in a batch of one row.
    monkeypatch.setattr(fitting._batch, "COMPACT_MIN_ROWS", 2)
    empty = np.zeros(SIZE[::-1], bool)
    far = guessed(guesses[1], kd=(0.05, 0.05, 0.05), ks=(0.9, 0.9, 0.9), shininess=120.0)
    scenes_, targets_ = guesses[:4] + [far], targets[:4] + [targets[1]]
    masks = [None, empty, None, None, None]
    results = fitting.fit_many(scenes_, targets_, FREE, masks=masks, max_steps=8, batch=batch)
    failed = results[1]
    assert failed.status == "failed" and not failed.ok and failed.steps == 0
    assert "no pixel to fit" in failed.message and failed.message.startswith("setup failed")
    assert "no pixel to fit" in failed.setup_error and all(results[i].setup_error is None for i in (0, 2, 3, 4))
    assert failed.params == {} and failed.free == ["material.diffuse", "material.specular", "material.shininess"]
    for i in (0, 2, 3, 4):
        assert_same(results[i], fitting.fit(scenes_[i], targets_[i], FREE, max_steps=8), batched=batch == "vmap")
    assert results[4].status == "max_steps" and results[4].steps == 8 and not results[4].ok
    assert any(r.ok for r in results)


def test_shared_arguments_that_are_wrong_raise():
    guesses, targets = [truth(*CASES[0])], [np.zeros((64, 64, 3))]
    with pytest.raises(fitting.FitError, match="solver"):
        fitting.fit_many(guesses, targets, FREE, solver="newton")
    with pytest.raises(fitting.FitError, match="2 problems' targets"):
        fitting.fit_many(guesses, targets * 2, FREE)
    with pytest.raises(fitting.FitError, match="auto"):
        fitting.fit_many(guesses, targets, "auto")


def test_progress_line(six, capsys):
    guesses, targets, many = six
    import io
    stream = io.StringIO()
    bar = fitting._many._Progress(3, True, stream)
    bar.update(1, force=True)
    bar.close()
    assert "\rfit_many: 1/3 done" in stream.getvalue() and "ETA" in stream.getvalue()
    assert stream.getvalue().endswith("\n")


def _sharded_main():
    """Run in a process with 4 forced CPU devices: four fits split over them, and on one
    device; their results as JSON. At 64x64 the solves take the blocked QR (`TallQR`)."""
    import jax
    assert len(jax.devices()) == 4, jax.devices()
    base = jp.load_scene(jp.example_path("spot.json")).replace(shading="gouraud", width=64, height=64)
    truths = [guessed(base, kd, ks, float(sh)) for _, kd, ks, sh in CASES[:4]]
    targets = [np.asarray(jp.render(t)) for t in truths]
    guesses = [guessed(base)] * 4
    out = {}
    for name, devices in (("sharded", None), ("one", jax.devices()[:1])):
        out[name] = [{"status": r.status, "steps": r.steps, "params": r.params, "ok": r.ok}
                     for r in fitting.fit_many(guesses, targets, "kd", devices=devices, batch="vmap")]
    # The batch is cut into one run of rows a device, each placed on its own device.
    parts = fitting._batch._split(np.zeros((8, 3), np.float32), jax.devices())
    out["placement"] = [[d.id for d in p.devices()] for p in parts] + [[p.shape[0] for p in parts]]
    print(json.dumps(out))


def test_sharded_over_four_devices_equals_one():
    # XLA's default options, not the suite's (tests/conftest.py): under the older CPU
    # emitters, a device's one-row program and the one device's four-row program round
    # differently, enough to change a fit's step count (13 against 14 seen).
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    here = os.path.dirname(os.path.abspath(__file__))
    # The repository root too: the test module imports `benchmarks` (not an installed package).
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(here)] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    out = subprocess.run([sys.executable, "-c", "import test_fit_many as t; t._sharded_main()"], cwd=here,
                         env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = json.loads(out.stdout.strip().splitlines()[-1])
    assert runs["placement"] == [[0], [1], [2], [3], [2, 2, 2, 2]]
    for s, r in zip(runs["sharded"], runs["one"]):
        assert (s["status"], s["steps"], s["ok"]) == (r["status"], r["steps"], r["ok"])
        for name in r["params"]:
            np.testing.assert_allclose(s["params"][name], r["params"][name], atol=1e-5, rtol=0)


@pytest.fixture(scope="module")
def far_guess():
    return suite.stress("guess-x10", 64)[0]


def test_multistart_recovers_what_one_far_start_misses(far_guess):
    problem = far_guess
    # Gauss-Newton from every value 10x too large fails (the stability matrix's row).
    single = fitting.fit(problem.guess, problem.targets, problem.free, solver="gauss-newton", max_steps=30)
    assert not single.ok and problem.error(single) > 0.5
    multi = fitting.fit(problem.guess, problem.targets, problem.free, starts=4, solver="gauss-newton",
                        max_steps=30)
    assert isinstance(multi, fitting.FitResult) and multi.ok, (multi.message, multi.warnings)
    assert problem.error(multi) < suite.ACCURATE
    assert multi.starts == 4 and multi.best_start != 0
    assert multi.start_status[0] == single.status
    assert 2 <= multi.starts_agreeing <= 3 and "of 4" in multi.message
    # RESULT.json and fit-many's result lines record the starts.
    from fitting._io import result_to_dict
    record = result_to_dict(multi)
    assert (record["starts"], record["starts_agreeing"], record["best_start"]) == (4, multi.starts_agreeing,
                                                                                 multi.best_start)
    assert record["start_status"] == multi.start_status and len(record["start_status"]) == 4
    # With a tolerance no other start meets, the best is reached by one start: a warning.
    alone = fitting.fit_multistart(problem.guess, problem.targets, problem.free, starts=4, solver="gauss-newton",
                                   max_steps=30, compact=False, agree=0.0, batch="vmap")
    assert alone.starts_agreeing == 1 and not alone.ok
    assert any("1 of 4 starts" in w for w in alone.warnings)
    # The starts as one batch find what they find one after another.
    assert (alone.best_start, alone.start_status) == (multi.best_start, multi.start_status)
    np.testing.assert_allclose(alone.start_rmse, multi.start_rmse, rtol=1e-3)
    assert fitting.fit(problem.guess, problem.targets, problem.free).starts_agreeing is None
    with pytest.raises(fitting.FitError, match="starts"):
        fitting.fit(problem.guess, problem.targets, problem.free, starts=0)


def test_spread_starts_cover_each_range(far_guess):
    from fitting._batch import _natural_values
    from fitting._fit import _problem
    from fitting._multistart import spread_starts
    problem, _ = _problem(far_guess.guess, far_guess.targets, far_guess.free)
    u = spread_starts(problem, 9, seed=3)
    assert u.shape == (9, 7) and np.isfinite(u).all()
    np.testing.assert_array_equal(u, spread_starts(problem, 9, seed=3))
    values = _natural_values(problem.params, u[1:])
    kd, shininess = values[0], values[2][:, 0]
    # A Latin hypercube: one of the 8 spread starts in each eighth of every range.
    assert sorted(np.floor((kd[:, 0] - 0.02) / (0.98 / 8)).astype(int).tolist()) == list(range(8))
    assert 2 <= shininess.min() and shininess.max() <= 121
