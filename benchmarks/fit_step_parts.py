"""What one warm `fitting.fit` costs, part by part, against warm forward renders of its scene.

    python -m benchmarks.fit_step_parts [--repeats 15] [--size 256] [--exact]

The problem is `fits.spot_problem`: k_d, k_s and shininess of the spot example in
gouraud shading, Levenberg-Marquardt, its target jaxphong's render of the true scene.
By default the fit shades every pixel of its images (`fit`'s default, `buckets=True`: a new
object or camera of the same image size compiles nothing); `--exact` times the same fit at
the exact sizes (`buckets=False`: only the covered pixels, a compilation for each new count).
Everything is compiled before anything is timed; each figure is a median over repeats,
and the whole fits and the renders are timed in alternation (one fit, then as many
renders), so that both see the same load on a shared machine.

Per step (each part a compiled program run on its own, at the fit's second point):
  residual   the residual vector (`Problem.residuals`)
  jacobian   the residual and its p columns together (forward mode), as a step forms them
  solve      the damped least-squares solve on the N x p Jacobian with the solver's
             linear solver (`fitting._tall_qr.TallQR`), and with `lineax.QR` beside it
  step       the whole solver step program, called as `fit` calls it (dispatch included),
             per step over the fit's first 8 steps (median of repeats)
  sync       fetching the step's scalars to the host (one `jax.device_get`)
  overhead   a fit's solve time per step less the step program and the sync: the Python
             of the loop (best-so-far, the stopping rules)
Per fit: setup (visibility, the target's pixels), solve (the step loop), report (the
identifiability Jacobian and its SVD), whole (the call's wall time), and the whole fit
in warm forward renders (`jp.jit(jp.render)` of the true scene, blocked on).
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

import fitting
import jaxphong as jp
from fitting import _fit, _loop, _problem, _solvers, _tall_qr

from .fits import FREE_SPOT, spot_problem


def _median_ms(f, repeats: int) -> float:
    f()
    f()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def step_parts(truths, guesses, targets, repeats: int, buckets: bool = True) -> dict:
    """Milliseconds of each part of one LM step (module docstring)."""
    problem, _ = _fit._problem(guesses, targets, FREE_SPOT, buckets=buckets)
    solver = _solvers.describe_solver("lm")
    u0 = _problem._initial(problem)
    state, _ = _loop._init(solver, problem, u0)
    u, state, *_ = _loop._step(solver, problem, u0, state)  # the first step only accepts u0
    residual = jp.filter_jit(lambda pr, u: pr.residuals(u))
    jacobian = jp.filter_jit(lambda pr, u: _loop._value_and_jacobian(pr.residuals, u))
    value, jac = jacobian(problem, u)
    n, p = jac.shape
    damped = jnp.concatenate([jac, jnp.eye(p, dtype=jac.dtype)])
    rhs = jnp.concatenate([value, jnp.zeros(p, value.dtype)])

    def solve_with(linear_solver):
        return jp.jit(lambda a, b: lx.linear_solve(lx.MatrixLinearOperator(a), b, linear_solver).value)

    tall_qr, qr = solve_with(_tall_qr.TallQR()), solve_with(lx.QR())
    out = _loop._step(solver, problem, u, state)
    scalars = out[2:]
    jax.block_until_ready(out)

    first = _loop._init(solver, problem, u0)[0]

    def steps(n: int = 8):  # the solver's first steps from the guess, each waited for
        v, st = u0, first
        for _ in range(n):
            v, st, *_ = jax.block_until_ready(_loop._step(solver, problem, v, st))

    return {
        "residuals": n, "free": p,
        "residual_ms": _median_ms(lambda: jax.block_until_ready(residual(problem, u)), repeats),
        "jacobian_ms": _median_ms(lambda: jax.block_until_ready(jacobian(problem, u)), repeats),
        "solve_ms": _median_ms(lambda: jax.block_until_ready(tall_qr(damped, rhs)), repeats),
        "solve_lineax_qr_ms": _median_ms(lambda: jax.block_until_ready(qr(damped, rhs)), repeats),
        "step_ms": _median_ms(steps, max(repeats // 3, 3)) / 8,
        "sync_ms": _median_ms(lambda: jax.device_get(scalars), repeats),
    }


def whole_fits(truths, guesses, targets, repeats: int, renders_per_fit: int = 10, buckets: bool = True) -> dict:
    """Medians of warm whole fits, their parts, and warm forward renders, alternated."""
    render = jp.jit(jp.render)
    for _ in range(3):
        jax.block_until_ready(render(truths[0]))
        result = fitting.fit(guesses, targets, FREE_SPOT, buckets=buckets)
    fits, render_s, parts = [], [], []
    for _ in range(repeats):
        t = time.perf_counter()
        result = fitting.fit(guesses, targets, FREE_SPOT, buckets=buckets)
        fits.append(time.perf_counter() - t)
        parts.append((result.setup_seconds, result.seconds, result.report_seconds,
                      result.seconds / max(result.steps, 1)))
        for _ in range(renders_per_fit):
            t = time.perf_counter()
            jax.block_until_ready(render(truths[0]))
            render_s.append(time.perf_counter() - t)
    setup, solve, report, per_step = (1e3 * x for x in np.median(np.array(parts), axis=0))
    whole, one_render = statistics.median(fits), statistics.median(render_s)
    return {"status": result.status, "steps": result.steps, "setup_ms": setup, "solve_ms": solve,
            "report_ms": report, "per_step_ms": per_step, "whole_ms": 1e3 * whole,
            "render_ms": 1e3 * one_render, "renders_per_fit": whole / one_render}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fit_step_parts", description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--size", type=int, default=256, help="image width and height")
    p.add_argument("--exact", action="store_true", help="the fit at the exact sizes (buckets=False)")
    args = p.parse_args(argv)
    truths, guesses = spot_problem()
    truths = [s.replace(width=args.size, height=args.size) for s in truths]
    guesses = [s.replace(width=args.size, height=args.size) for s in guesses]
    targets = [np.asarray(jp.jit(jp.render)(s)) for s in truths]
    step = step_parts(truths, guesses, targets, 3 * args.repeats, buckets=not args.exact)
    fit = whole_fits(truths, guesses, targets, args.repeats, buckets=not args.exact)
    overhead = fit["per_step_ms"] - step["step_ms"] - step["sync_ms"]
    exact = " (exact sizes)" if args.exact else ""
    print(f"spot {args.size}x{args.size} gouraud, {FREE_SPOT}, LM{exact}: {step['residuals']} residuals, "
          f"{step['free']} free scalars; {fit['status']} in {fit['steps']} steps")
    print(f"per step (ms): residual {step['residual_ms']:.2f}  jacobian {step['jacobian_ms']:.2f}  "
          f"solve {step['solve_ms']:.2f} (lineax.QR {step['solve_lineax_qr_ms']:.2f})  "
          f"step program {step['step_ms']:.2f}  sync {step['sync_ms']:.3f}  overhead {overhead:.2f}  "
          f"(in the fit: {fit['per_step_ms']:.2f})")
    print(f"per fit (ms): setup {fit['setup_ms']:.1f}  solve {fit['solve_ms']:.1f}  report {fit['report_ms']:.1f}  "
          f"whole {fit['whole_ms']:.1f}")
    print(f"warm forward render {fit['render_ms']:.2f} ms: the whole fit is {fit['renders_per_fit']:.1f} renders")


if __name__ == "__main__":
    main()
