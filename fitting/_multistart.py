"""One problem fitted from several spread starting points (`fit_multistart`, `fit(...,
starts=K)`): the starts as one batch (`fitting._batch`) or one after another, and the
best of them."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ._batch import _solve
from ._checks import check_max_steps, check_noise, check_starts
from ._fit import _problem
from ._solvers import describe_solver
from ._loop import _Parts, _run, step_limit
from ._many import _batch_mode, _cases, _report
from ._params import MAX_SHININESS, split_names, to_unconstrained
from ._problem import Problem, _natural
from ._report import FitResult, _result

AGREE = 0.01


def _start_range(p, guess: np.ndarray):
    """(low, high, log-spaced) per component of `p`, in scene units: where the spread
    starts of `fit_multistart` lie.

    Material and global ambient colours are reflectances, (0.02, 1); light colours may
    exceed 1, (0.02, 2); shininess spans OpenGL's range, log-spaced (2 to 8 matters as
    much as 30 to 120); attenuations and the spot exponent a decade either side of the
    guess, log-spaced; positions and directions half the guess's length (at least 0.5)
    either side of it.
    """
    k = guess.size
    if p.transform == "logit128":
        return np.full(k, 2.0), np.full(k, 0.94 * MAX_SHININESS), True
    if p.transform == "identity":
        reach = max(0.5 * float(np.linalg.norm(guess)), 0.5)
        return guess - reach, guess + reach, False
    if p.owner == "exposure":  # a camera's exposure: two stops either side of the guess
        return np.full(k, 0.25), np.full(k, 4.0), True
    if p.field.endswith("attenuation") or p.field == "spot_exponent":
        g = np.maximum(guess, 1e-2)
        return g / 10, g * 10, True
    high = 2.0 if p.owner == "lights" else 1.0
    return np.full(k, 0.02), np.full(k, high), False


def latin_hypercube(n: int, d: int, seed: int = 0) -> np.ndarray:
    """(n, d) points in [0, 1): in every dimension one point in each of the n equal
    strata (a Latin hypercube), seeded."""
    rng = np.random.default_rng(seed)
    strata = np.stack([rng.permutation(n) for _ in range(d)], axis=1)
    return (strata + rng.uniform(size=(n, d))) / n


def spread_starts(problem: Problem, starts: int, seed: int = 0) -> np.ndarray:
    """(starts, p) unconstrained starting points: row 0 the scenes' own guess, the rest a
    seeded Latin hypercube over each component's range (`_start_range`)."""
    scene = problem.targets[0].scene
    guesses = [np.asarray(p.get(scene), np.float64) for p in problem.params]
    unit = latin_hypercube(starts - 1, sum(g.size for g in guesses), seed)
    rows, col = [], 0
    for p, g in zip(problem.params, guesses):
        low, high, log = _start_range(p, g)
        x = unit[:, col:col + g.size]
        col += g.size
        natural = np.exp(np.log(low) + x * (np.log(high) - np.log(low))) if log else low + x * (high - low)
        rows.append(np.asarray(to_unconstrained(p, jnp.asarray(natural))))
    dtype = problem.targets[0].colour.dtype
    first = np.concatenate([np.asarray(to_unconstrained(p, jnp.asarray(g))) for p, g in zip(problem.params, guesses)])
    return np.concatenate([first[None], np.concatenate(rows, axis=1)]).astype(dtype)


def _agrees(a: list, b: list, rtol: float) -> bool:
    return all(np.all(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))
                      <= rtol * np.maximum(np.abs(np.asarray(y, np.float64)), 0.05)) for x, y in zip(a, b))


def fit_multistart(scenes, targets, free, starts: int = 8, seed: int = 0, *, masks=None, weights=None,
                   solver: str = "lm", max_steps: int | None = None, rtol: float = 1e-4, atol: float = 1e-6,
                   learning_rate: float = 0.02, noise: float | None = None, simplify: bool = True,
                   buckets: bool = True, devices=None, compact: bool = True, batch: str = "auto",
                   agree: float = AGREE) -> FitResult:
    """Fit one problem from `starts` spread initial guesses; the best (`fit(..., starts=K)`).

    Args:
        scenes, targets, free, masks, weights: one problem, as `fit` takes it.
        starts: how many starts (>= 1): the scenes' own guess and starts - 1 points of a
            Latin hypercube (seeded by `seed`) over each free value's plausible range
            (see `spread_starts`), in the solver's unconstrained parameterisation.
        agree: relative tolerance under which two starts count as one minimum: every
            component within agree * max(|best's|, 0.05) of the best start's.
        batch: the starts as one batch ("vmap") or one after another ("loop"); "auto"
            as `fit_many`.
        solver, max_steps, rtol, atol, learning_rate, noise, simplify, buckets: as `fit`.
        devices, compact: as `fit_many`.

    Returns:
        A `FitResult`: the start of lowest final loss among those that neither
        diverged nor failed (if all did, start 0), reported as `fit` reports a fit
        (identifiability and warnings at its values), with `starts`, `starts_agreeing`,
        `best_start`, `start_rmse` and `start_status` set. When starts > 1 and only the
        best start itself reached its values, a warning says so (and `ok` is False):
        the minimum's basin is small, and a lower one may lie where no start went.
        `steps` is the best start's; `seconds`, `compile_seconds`, `trace_seconds`
        are the whole call's. A KeyboardInterrupt ends it with the starts run so far
        (the rest "interrupted").

    Raises:
        FitError: on inputs `fit` refuses (the problem's setup), starts or max_steps < 1.
        ParameterError: on free-parameter names `fit` refuses.
    """
    noise = check_noise(noise)
    starts = check_starts(starts)
    max_steps = check_max_steps(max_steps)
    split_names(free)
    describe_solver(solver, rtol, atol, learning_rate)  # a wrong name fails before any setup
    (case,) = _cases([scenes], [targets], None if masks is None else [masks],
                     None if weights is None else [weights])
    devices = list(jax.local_devices() if devices is None else devices)
    batch = _batch_mode(batch, devices)
    parts = _Parts()
    problem, fitted_scenes = _problem(case.scenes, case.targets, free, case.masks, case.weights, simplify, buckets)
    opt = describe_solver(solver, rtol, atol, learning_rate, problem.params)
    u0 = spread_starts(problem, starts, seed)
    max_steps = step_limit(max_steps, np.shape(u0)[1])
    setup_seconds = parts.lap()
    options = {"solver": solver, "noise": noise, "max_steps": max_steps}
    n_res = problem.n_residuals
    # Each way of running the starts gives (status, best loss, values) per start, and
    # `report(best)`: the FitResult of the best start and the seconds all starts solved.
    if batch == "loop":
        runs = []
        for row in u0:
            runs.append(_run(opt, problem, jnp.asarray(row), max_steps, parts, noise=noise))
            if runs[-1].interrupted:
                break
        found = [(r.status, r.best_loss, _natural(problem, r.best_u)) for r in runs]
        found += [("interrupted", math.nan, None)] * (starts - len(runs))

        def report(best):
            return (_result(opt, problem, fitted_scenes, runs[best], parts, setup_seconds, **options),
                    sum(r.seconds for r in runs))
    else:
        outcomes = _solve(opt, [problem], u0, shared=True, max_steps=max_steps, devices=devices, compact=compact,
                          noise=noise)
        found = [(o.status, o.best_loss, o.values) for o in outcomes]

        def report(best):
            total = dataclasses.replace(outcomes[best], seconds=sum(o.seconds for o in outcomes),
                                        compile_seconds=sum(o.compile_seconds for o in outcomes),
                                        trace_seconds=sum(o.trace_seconds for o in outcomes))
            return _report(problem, fitted_scenes, total, noise, setup_seconds + parts.lap(), options), total.seconds
    usable = [i for i, (status, loss, values) in enumerate(found)
              if status not in ("diverged", "failed") and np.isfinite(loss) and values is not None]
    best = min(usable, key=lambda i: found[i][1]) if usable else 0
    agreeing = sum(_agrees(found[i][2], found[best][2], agree) for i in usable) if usable else 0
    result, solve_seconds = report(best)
    result = dataclasses.replace(
        result, seconds=solve_seconds, starts=starts, starts_agreeing=agreeing, best_start=best,
        start_rmse=[float(np.sqrt(found[i][1] / n_res)) if i in usable else math.nan for i in range(starts)],
        start_status=[status for status, _, _ in found])
    if starts > 1:
        result.message += f" (start {best} of {starts}, its values reached by {agreeing})"
        if agreeing <= 1 and usable:
            result.warnings.append(
                f"the best fit was reached by 1 of {starts} starts: its basin is small, and a lower minimum may "
                "lie where no start went (try more starts, or a better initial guess)")
    return result
