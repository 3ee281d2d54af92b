"""Fitting benchmarks: every solver of `fitting.fit`, a hand-written Adam loop, and the
diffuse-colour fit beside DEODR and Mitsuba 3.

Problems (targets are jaxphong's own renders of the true scene, so a perfect fit exists):
  spot:  kd, ks, shininess of spot.json at 256x256, gouraud shading, one target
         (the guess: kd (0.3, 0.6, 0.5), ks 0.2-0.3, shininess 15).
  spot+attenuation: kd, ks, shininess and the light's linear and quadratic attenuation
         from two targets, the lamp at two distances (`fitting.cli.demo_problem`, the
         `jaxphong demo` problem: spot.json, phong shading, 256x256). One image alone
         cannot separate attenuation from brightness.
  diffuse sphere: kd (RGB) of `scenes.diffuse_scene(256, subdivisions)` from
         DIFFUSE_INIT, LM; the peers fit the same scene exported with `scenes.export_npz`.

Timed (`FitResult.seconds`: the solve loop, less any compilation in it; the first call's
`compile_seconds` and `trace_seconds` recorded apart as compile_s, trace_s): median over repeats of the solve;
per-step time = seconds / steps. Outside `seconds`, and recorded apart for the solver
rows (`setup_s`, `report_s`: medians over the warm repeats): building the problem, which
rasterises each target's visibility once, and the identifiability report after the loop.
The Adam baseline and the peers are timed the same way: their loops only. Error: max over parameter
components of |estimate - truth| / |truth| (the diffuse fit: max |kd - truth|, the
peers' measure).

Adam baseline ("what a user would write by hand"): optax.adam on the log of every free
value (all are positive; log space makes one learning rate a relative step for every
parameter, kinder to Adam than raw values, where shininess ~40 and kd ~0.5 share one
step size), loss = sum of squared RGB differences over the whole image, through
`jp.shade_scene` on a visibility computed once per target (`jp.scene_surface`, like the
fits); the step is `jax.jit`-ed (value_and_grad + optax update), compiled by one warm-up
step that is not timed. The loop runs until the max relative parameter error reaches LM's
(the oracle stop favours Adam: a user does not know the truth), or a step cap, for a few
learning rates; the best is the one that gets there fastest.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

import fitting
import jaxphong as jp

from . import peer_runner, scenes
from .common import fmt, median_time, ratio, table

SOLVERS = ("lm", "gauss-newton", "dogleg", "bfgs", "adam")
FREE_SPOT = "kd,ks,shininess"
FREE_ATT = "kd,ks,shininess,attenuation"
ADAM_LRS = (0.003, 0.01, 0.03, 0.1)
ADAM_LRS_QUICK = (0.01, 0.03, 0.1)  # 0.003 never gets near in 1500 steps (log-space steps)


def spot_problem():
    """(true scenes, guess scenes) for kd, ks, shininess on spot at 256x256 gouraud."""
    truth = jp.load_scene(jp.example_path("spot.json")).replace(shading="gouraud")
    m = truth.material
    guess = truth.replace(material=eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), m,
                                               (jnp.array([0.3, 0.6, 0.5, 1.0]), jnp.array([0.2, 0.25, 0.3, 1.0]),
                                                jnp.asarray(15.0))))
    return [truth], [guess]


def attenuation_problem():
    from fitting.cli import demo_problem
    return demo_problem()


def truth_vector(free: str, scene) -> np.ndarray:
    return np.concatenate([np.asarray(p.get(scene), np.float64) for p in fitting.resolve(free, scene)])


def estimate_vector(free: str, scene, result) -> np.ndarray:
    return np.concatenate([np.atleast_1d(np.asarray(result.params[p.name], np.float64))
                           for p in fitting.resolve(free, scene)])


def max_rel_err(est, true) -> float:
    return float(np.max(np.abs(est - true) / np.abs(true)))


def solver_rows(name: str, free: str, truths, guesses, targets, repeats: int, adam_repeats: int,
                solvers=SOLVERS, log=print) -> list[dict]:
    true = truth_vector(free, truths[0])
    shading, size = truths[0].shading, f"{truths[0].width}x{truths[0].height}"
    rows = []
    for solver in solvers:
        n = adam_repeats if solver == "adam" else repeats  # Adam's 500 steps are slow: fewer in --quick
        results = [fitting.fit(guesses, targets, free, solver=solver, max_steps=500) for _ in range(n)]
        r = results[len(results) // 2]
        rows.append({"problem": name, "free": free, "targets": len(targets), "size": size, "shading": shading,
                     "tool": "jaxphong fitting.fit", "solver": solver, "status": r.status, "steps": r.steps,
                     "seconds": statistics.median(x.seconds for x in results),
                     "seconds_all": " ".join(f"{x.seconds:.4f}" for x in results),
                     "per_step_ms": 1e3 * statistics.median(x.seconds / max(x.steps, 1) for x in results),
                     "compile_s": results[0].compile_seconds, "trace_s": results[0].trace_seconds,
                     "repeats": n,
                     # The rest of each warm call: the problem (visibility, tracing) before
                     # the loop, the identifiability report after it.
                     "setup_s": statistics.median(x.setup_seconds for x in results[1:] or results),
                     "report_s": statistics.median(x.report_seconds for x in results[1:] or results),
                     "max_rel_err": max_rel_err(estimate_vector(free, truths[0], r), true),
                     "rmse": r.rmse})
        log(f"  {name} {solver}: {r.status}, {r.steps} steps, {rows[-1]['seconds']:.3f} s, "
            f"err {rows[-1]['max_rel_err']:.1e}")
    return rows


def adam_baseline(name: str, free: str, truths, guesses, targets, goal_err: float, lm_seconds: float,
                  max_steps: int, learning_rates=ADAM_LRS, log=print) -> list[dict]:
    """The hand-written optax loop (module docstring); one row per learning rate."""
    # The same lighting terms `fitting.fit` compiles (jp.simplify; the guesses' nonzero
    # specular and attenuation keep those terms), so both render at the same cost.
    guesses = [jp.simplify(s) for s in guesses]
    params = fitting.resolve(free, guesses[0])
    true = jnp.asarray(truth_vector(free, truths[0]))
    surfaces = [jp.jit(jp.scene_surface)(s) for s in guesses]  # visibility once, as the fits do
    targets = [jnp.asarray(t) for t in targets]
    sizes = [len(np.atleast_1d(p.get(guesses[0]))) for p in params]

    def values(log_x):
        x, out, start = jnp.exp(log_x), [], 0
        for n in sizes:
            out.append(x[start:start + n])
            start += n
        return x, out

    def loss_fn(log_x):
        _, vals = values(log_x)
        total = 0.0
        for scene, surf, target in zip(guesses, surfaces, targets):
            for p, v in zip(params, vals):
                scene = p.set(scene, v)
            total = total + jnp.sum((jp.shade_scene(scene, surf)[..., :3] - target[..., :3]) ** 2)
        return total

    x0 = jnp.log(jnp.asarray(truth_vector(free, guesses[0])))
    rows = []
    for lr in learning_rates:
        opt = optax.adam(lr)

        @jp.jit  # the same XLA options as the fits it is compared with
        def step(log_x, state):
            loss, g = jax.value_and_grad(loss_fn)(log_x)
            updates, state = opt.update(g, state, log_x)
            log_x = optax.apply_updates(log_x, updates)
            err = jnp.max(jnp.abs(jnp.exp(log_x) - true) / jnp.abs(true))
            return log_x, state, loss, err

        t = time.perf_counter()
        jax.block_until_ready(step(x0, opt.init(x0)))  # compile + one warm-up step, not timed
        compile_s = time.perf_counter() - t
        marks = {1e-2: None, 1e-3: None, "goal": None}
        x, state = x0, opt.init(x0)
        t0 = time.perf_counter()
        k, err = 0, float("inf")
        while k < max_steps:
            x, state, loss, e = step(x, state)
            k += 1
            err = float(e)  # reading the error each step, as a user's loop prints progress
            now = time.perf_counter() - t0
            for key, th in ((1e-2, 1e-2), (1e-3, 1e-3), ("goal", goal_err)):
                if marks[key] is None and err <= th:
                    marks[key] = (k, now)
            if marks["goal"] is not None:
                break
        seconds = time.perf_counter() - t0
        reached = marks["goal"] is not None
        rows.append({"problem": name, "free": free, "targets": len(targets),
                     "size": f"{truths[0].width}x{truths[0].height}", "shading": truths[0].shading,
                     "tool": "hand-written optax loop", "solver": f"adam lr {lr}",
                     "status": "reached LM's error" if reached else f"step cap {max_steps}", "steps": k,
                     "seconds": seconds, "per_step_ms": 1e3 * seconds / max(k, 1), "compile_s": compile_s,
                     "repeats": 1, "max_rel_err": err, "goal_err": goal_err,
                     "steps_to_1e-2": marks[1e-2] and marks[1e-2][0], "seconds_to_1e-2": marks[1e-2] and marks[1e-2][1],
                     "steps_to_1e-3": marks[1e-3] and marks[1e-3][0], "seconds_to_1e-3": marks[1e-3] and marks[1e-3][1],
                     "over_lm": ratio(seconds, lm_seconds), "over_lm_is_lower_bound": not reached})
        log(f"  {name} adam lr {lr}: {rows[-1]['status']}, {k} steps, {seconds:.2f} s, err {err:.1e}")
    return rows


def best_adam(rows: list[dict]) -> dict:
    """The learning rate that reached LM's error fastest, else the one with the lowest error."""
    reached = [r for r in rows if not r["over_lm_is_lower_bound"]]
    return min(reached, key=lambda r: r["seconds"]) if reached else min(rows, key=lambda r: r["max_rel_err"])


def scaling_rows(log=print) -> list[dict]:
    """Per-step cost of an LM kd, ks, shininess fit against triangles, phong at 256x256."""
    rows = []
    for name in ("bunny", "sphere20k", "sphere328k"):
        truth = scenes.render_scene(name, 256, "phong")
        target = np.asarray(jp.jit(jp.render)(truth))
        m = truth.material
        guess = truth.replace(material=eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), m,
                                                   (jnp.array([0.3, 0.6, 0.5, 1.0]), jnp.array([0.2, 0.2, 0.2, 1.0]),
                                                    jnp.asarray(12.0))))
        results = [fitting.fit(guess, target, FREE_SPOT) for _ in range(3)]
        r = results[1]
        rows.append({"mesh": name, "triangles": int(truth.mesh.faces.shape[0]), "size": 256, "shading": "phong",
                     "covered_pixels": int((target[..., 3] > 0).sum()), "status": r.status, "steps": r.steps,
                     "seconds": statistics.median(x.seconds for x in results),
                     "per_step_ms": 1e3 * statistics.median(x.seconds / max(x.steps, 1) for x in results),
                     "compile_s": results[0].compile_seconds, "trace_s": results[0].trace_seconds})
        log(f"  per-step scaling {name}: {rows[-1]['per_step_ms']:.1f} ms/step")
    return rows


def diffuse_rows(subdivisions: int, repeats: int, out_dir: str, quick: bool, log=print) -> list[dict]:
    """jaxphong LM, DEODR and Mitsuba on the diffuse-colour fit of one sphere scene."""
    truth = scenes.diffuse_scene(256, subdivisions)
    guess = scenes.diffuse_scene(256, subdivisions, diffuse=scenes.DIFFUSE_INIT)
    render = jp.jit(jp.render)
    shown = jp.simplify(truth)  # as the forward grid: only the terms the scene uses
    target = np.asarray(render(shown))
    _, forward_s, _ = median_time(lambda: jax.block_until_ready(render(shown)), 2 * repeats)
    true = np.asarray(scenes.DIFFUSE_TRUE)
    faces = int(truth.mesh.faces.shape[0])
    base = {"scene": f"diffuse sphere, {faces} faces, 256x256", "faces": faces, "subdivisions": subdivisions}
    results = [fitting.fit(guess, target, "kd") for _ in range(repeats)]
    r = results[len(results) // 2]
    # Steps to each error, from one more fit watched step by step (its time is not used).
    seen = {}

    def watch(step, loss, step_size, values):
        e = float(np.max(np.abs(np.asarray(values["material.diffuse"]) - true)))
        for th in (1e-2, 1e-3):
            if th not in seen and e < th:
                seen[th] = step

    fitting.fit(guess, target, "kd", callback=watch)
    per_step = statistics.median(x.seconds / max(x.steps, 1) for x in results)
    seconds = statistics.median(x.seconds for x in results)
    err = float(np.max(np.abs(np.asarray(r.params["material.diffuse"]) - true)))
    rows = [{**base, "tool": "jaxphong", "version": jp.__version__, "optimiser": "fitting.fit lm",
             "learning_rate": None, "status": r.status, "iterations": r.steps, "seconds": seconds,
             "iteration_ms": 1e3 * per_step, "compile_s": results[0].compile_seconds,
             "trace_s": results[0].trace_seconds,
             "iters_to_1e-2": seen.get(1e-2), "seconds_to_1e-2": seen.get(1e-2) and seen[1e-2] * per_step,
             "iters_to_1e-3": seen.get(1e-3), "seconds_to_1e-3": seen.get(1e-3) and seen[1e-3] * per_step,
             "final_error": err, "forward_ms": 1e3 * forward_s, "skipped": None,
             "notes": "seconds = whole fit to convergence (median); seconds_to_* = steps x median per-step time"}]
    log(f"  diffuse {faces} faces jaxphong LM: {r.steps} steps, {seconds:.3f} s, error {err:.1e}")
    with tempfile.TemporaryDirectory(prefix="jaxphong-bench-") as tmp:
        npz = os.path.join(tmp, f"diffuse_{subdivisions}.npz")
        scenes.export_npz(truth, npz)
        for peer, extra in (("deodr", []), ("mitsuba", ["--spp", "4"])):
            label = f"{peer}_diffuse_sub{subdivisions}"
            res = peer_runner.run_peer(peer, ["fit", npz, "--repeats", str(1 if quick else 3),
                                              "--max-iters", "500", *extra],
                                       os.path.join(tmp, label + ".json"), timeout_s=420 if quick else 900,
                                       copy_dir=os.path.join(out_dir, "peers"), label=label)
            f = res.get("fit") or {}
            notes = res.get("notes")
            rows.append({**base, "tool": peer, "version": res.get("version"), "optimiser": f.get("optimiser"),
                         "learning_rate": f.get("learning_rate"), "status": None, "iterations": f.get("iterations"),
                         "seconds": f.get("seconds_to_1e-3"), "iteration_ms": res.get("iteration_ms"),
                         "forward_ms": res.get("forward_ms"), "compile_s": res.get("compile_s"),
                         "iters_to_1e-2": f.get("iters_to_1e-2"), "seconds_to_1e-2": f.get("seconds_to_1e-2"),
                         "iters_to_1e-3": f.get("iters_to_1e-3"), "seconds_to_1e-3": f.get("seconds_to_1e-3"),
                         "final_error": f.get("final_error"), "skipped": res.get("skipped"),
                         "notes": "; ".join(notes) if isinstance(notes, list) else notes})
            log(f"  diffuse {faces} faces {peer}: " + (res.get("skipped") or
                f"1e-2 in {fmt(f.get('seconds_to_1e-2'), '.3f')} s, 1e-3 in {fmt(f.get('seconds_to_1e-3'), '.3f')} s"))
    return rows


def run(quick: bool, out_dir: str, log=print) -> dict:
    repeats = 3 if quick else 5
    render = jp.jit(jp.render)
    out = {"fit": [], "adam": [], "scaling": [], "diffuse": []}
    for name, free, problem in (("spot kd,ks,shininess", FREE_SPOT, spot_problem),
                                ("spot kd,ks,shininess,attenuation (2 lamp distances)", FREE_ATT,
                                 attenuation_problem)):
        truths, guesses = problem()
        targets = [np.asarray(render(s)) for s in truths]
        # --quick: the attenuation problem with LM only (the demo's solver); its other
        # solvers cost a minute more.
        solvers = ("lm",) if quick and free == FREE_ATT else SOLVERS
        rows = solver_rows(name, free, truths, guesses, targets, repeats, 1 if quick else repeats, solvers, log)
        out["fit"] += rows
        lm = rows[0]
        if free == FREE_SPOT or not quick:
            out["adam"] += adam_baseline(name, free, truths, guesses, targets, lm["max_rel_err"], lm["seconds"],
                                         1500 if quick else 3000, ADAM_LRS_QUICK if quick else ADAM_LRS, log)
    if not quick:
        out["scaling"] = scaling_rows(log)
    for sub in ((4,) if quick else (4, 5)):
        out["diffuse"] += diffuse_rows(sub, repeats, out_dir, quick, log)
    return out


def report(res: dict) -> str:
    rows = [[r["problem"], r["solver"], r["status"], r["steps"], fmt(r["seconds"], ".3f"), fmt(r["per_step_ms"]),
             fmt(r["compile_s"]), fmt(r["max_rel_err"], ".1e")] for r in res["fit"] + res["adam"]]
    text = ["Fits (whole-fit seconds: median, after compilation; error = max relative parameter error)",
            table(rows, ["problem", "solver", "status", "steps", "seconds", "ms/step", "compile s", "max rel err"])]
    for problem in dict.fromkeys(r["problem"] for r in res["adam"]):
        ad = [r for r in res["adam"] if r["problem"] == problem]
        b = best_adam(ad)
        lm = next(r for r in res["fit"] if r["problem"] == problem and r["solver"] == "lm")
        bound = ">= " if b["over_lm_is_lower_bound"] else ""
        t3 = [r["seconds_to_1e-3"] for r in ad if r["seconds_to_1e-3"] is not None]
        text.append(f"Adam baseline, {problem}: best {b['solver']}: {b['status']} in {b['steps']} steps, "
                    f"{b['seconds']:.2f} s -> Adam/LM wall time {bound}{fmt(b['over_lm'], '.0f')}x "
                    f"(LM {lm['seconds']:.3f} s to error {lm['max_rel_err']:.1e}); fastest Adam to error 1e-3: "
                    + (f"{min(t3):.2f} s ({fmt(ratio(min(t3), lm['seconds']), '.0f')}x LM's whole fit)" if t3
                       else "not reached"))
    if res["scaling"]:
        text += ["", "LM per-step time against triangles (kd, ks, shininess; phong 256x256)",
                 table([[r["mesh"], r["triangles"], r["covered_pixels"], r["steps"], fmt(r["per_step_ms"])]
                        for r in res["scaling"]], ["mesh", "triangles", "covered px", "steps", "ms/step"])]
    d = [[r["scene"], r["tool"], r.get("optimiser") or "-", r.get("skipped") or fmt(r["seconds_to_1e-2"], ".3f"),
          fmt(r["seconds_to_1e-3"], ".3f"), fmt(r["seconds"], ".3f") if r["tool"] == "jaxphong" else "-",
          fmt(r["iterations"], "g"), fmt(r["iteration_ms"], ".2f"), fmt(r.get("forward_ms"), ".2f"),
          fmt(r["final_error"], ".1e")] for r in res["diffuse"]]
    text += ["", "Diffuse-colour fit (error = max |kd - truth|; jaxphong: whole LM fit, seconds_to_* = steps x "
             "per-step; peers: Adam, median of their timed fits)",
             table(d, ["scene", "tool", "optimiser", "s to 1e-2", "s to 1e-3", "whole fit s", "iters", "ms/iter",
                       "forward ms", "final err"])]
    return "\n".join(text)
