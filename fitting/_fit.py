"""Recovering materials and lights from images: nonlinear least squares with optimistix.

`fit` prepares the problem (`fitting._target`, `fitting._problem`), runs the solver loop
(`fitting._loop`) and reports (`fitting._report`); `make_solver` names the solvers.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence

import numpy as np

import jaxphong as jp

from ._checks import FitError, check_max_steps, check_noise, check_starts
from ._loop import _Parts, _run, step_limit
from ._names import SOLVERS as SOLVERS  # (the spelling, checked before JAX loads)
from ._params import ARRAY_FIELDS, exposures, resolve, split_names, terms_for
from ._problem import Problem, _initial, _loss
from ._report import FitResult, _result
from ._solvers import describe_solver
from ._target import _make_target, _visibility


def make_solver(name: str, rtol: float = 1e-4, atol: float = 1e-6, learning_rate: float = 0.02,
                params: Sequence | None = None):
    """The optimistix solver for a name in `SOLVERS` (the least-squares ones with
    `TallQR` for their linear solves: what `lineax.QR` computes, faster).

    "lm" for free `params` (`Param`s) that hold values of several materials is
    Levenberg-Marquardt with Marquardt's scaling (`fitting._marquardt`): the columns of
    per-material values differ by orders of magnitude (a wall the size of the image, a
    box's edge, a highlight barely seen), where optimistix's damping of every unknown
    alike crawls (the Cornell box with every material free: not converged in 100
    steps). Otherwise optimistix's own, which takes fewer steps on a few comparable
    unknowns (the stress cases of `benchmarks.suite`: 8 steps against 11 on the baseline).

    (`fit` itself holds the solver's description, `fitting._solvers.Solver`, and builds
    this only inside its compiled programs.)
    """
    return describe_solver(name, rtol, atol, learning_rate, params).build()


def fit(scenes, targets, free, *, solver: str = "lm", max_steps: int | None = None, masks=None,
        weights=None, rtol: float = 1e-4, atol: float = 1e-6, learning_rate: float = 0.02,
        noise: float | None = None, coarse_to_fine: bool = False, simplify: bool = True,
        buckets: bool = True, callback: Callable | None = None, starts: int = 1, seed: int = 0,
        encoding="auto", map_size: int | None = None, map_smoothness: float = 0.0) -> FitResult:
    """Fit free material/light parameters to one or more target images.

    Args:
        scenes: a `Scene` or a list of them, one per target; their values of the free
            parameters are the initial guess (taken from the first scene, and shared).
        targets: one per scene: (H, W, 3|4) arrays in [0, 1] (linear framebuffer values
            unless `encoding` says otherwise), image file paths, or `TargetImage`s
            (`fitting.read_target`); a file's target brings its noise (see `noise`).
        free: names ("kd,ks,shininess,attenuation", "lights[0].position", ...), or "auto"
            for the smallest model the images support (`fitting.select_model`).
        solver: "lm" (Levenberg-Marquardt, default), "gauss-newton", "dogleg", "bfgs", "adam".
        max_steps: solver step limit; default (None) 100, or twice the number of free
            values when that is more (`step_limit`).
        masks: optional (default None): per target an (H, W) boolean image of the pixels
            to fit (a list, one per target; one array for a single scene).
        weights: optional (default None): per target an (H, W) image of each pixel's
            weight in the sum of squares, as `masks`.
        rtol: optimistix's relative tolerance (on the parameters and the loss, in the
            unconstrained form).
        atol: optimistix's absolute tolerance, likewise.
        learning_rate: Adam's learning rate (only "adam").
        noise: the images' noise standard deviation, if known (linear units); default
            NOISE_FLOOR, half an 8-bit step; for targets read from files, the RMS over the
            fitted pixels of the noise their quantisation leaves (`TargetImage.noise_map`).
            A residual RMSE above MAX_RMSE_OVER_NOISE times it (at least NOISE_FLOOR) is
            reported in `warnings`.
        simplify: compile only the lighting terms the scenes use or the free parameters
            can reach (`jaxphong.simplify`); False compiles the whole equation.
        buckets: pad mesh, pixel and vertex counts to `jaxphong.bucket_size` (default),
            so that a fit of another mesh or camera of similar size reuses the compiled
            solver; the padding changes no value. False compiles for the exact sizes:
            up to ~1.5x less work a step, but every new size compiles anew.
        coarse_to_fine: first fit at a quarter (or half) of the resolution, on block
            averages of the targets, then refine at full resolution from there. Applies
            when width and height divide by the factor and the coarse image keeps at
            least COARSE_MIN_SIZE pixels a side; otherwise one full-resolution fit.
        callback: called after each step as callback(step, loss, step_size, values) where
            loss is the sum of squared residuals, step_size the step's length in the
            unconstrained values, and values maps names to current values (lists; maps
            and vertex colours as arrays); may raise KeyboardInterrupt to stop.
        starts: how many starting points (>= 1). Above 1, the scenes' own guess and
            starts - 1 points spread over each free value's plausible range (a Latin
            hypercube seeded by `seed`) are each fitted, and the best is returned with
            `starts` and `starts_agreeing` set (`fitting.fit_multistart`). With
            free="auto", every model the selection tries is fitted from `starts`
            points. Not with coarse_to_fine or a callback.
        seed: the spread starts' seed (only with starts > 1).
        encoding: how the targets' values map to linear light: "auto" (files: as
            `fitting.read_target` decides; arrays: linear), "linear", "srgb" or a gamma
            (2.2). Applies to paths and arrays; a `TargetImage` was decoded when read.
        map_size: with a free texture map of a material that has none: the largest side
            its map is refined to, coarse to fine from 1x1 (default 128; `fitting._mapfit`).
        map_smoothness: the weight of a smoothness prior on free maps (squared differences
            of neighbouring texels, beside the images' squared residuals); default 0, off.
            When on it is named in `warnings` and `FitResult.maps[NAME]["smoothness"]`.

    Texture maps ("kd_map", "materials.NAME.diffuse_map") and "vertex_colors" are fitted
    matrix-free (`fitting._maps`: Gauss-Newton with conjugate-gradient steps), by
    themselves or with scalar parameters; their per-value results are in
    `FitResult.maps`. Not with starts > 1 or coarse_to_fine; `solver` must be left at its
    default "lm" (which then means that Gauss-Newton). The callback's values hold each
    map or the vertex colours as a float64 array ((H, W, 4) or (V, 4)); where a map is
    refined coarse to fine it is called at every level, its step count starting at 1 again.

    Returns:
        `FitResult`. A KeyboardInterrupt during the solve ends it early with status
        "interrupted" and the best parameters seen so far.

    Raises:
        FitError: on inputs that cannot work (see `make_target`), starts or max_steps < 1.
        ParameterError: on free-parameter names that are unknown, empty or name what
            the scenes lack.
    """
    noise = check_noise(noise)
    from . import _photo
    prepared = _photo.prepare(scenes, targets, encoding, masks, noise)
    if prepared is not None:  # targets read from files or decoded: fitted as linear arrays
        if isinstance(scenes, jp.Scene) and weights is not None:
            weights = [weights]
        # One solve and one report (not several starts, levels or models): its power-law
        # check waits for the encoding check, which replaces it where it can be made.
        one = starts == 1 and not coarse_to_fine and not (isinstance(free, str) and free.strip() == "auto")
        from . import _tone
        with _tone.power_law_deferred() if one else contextlib.nullcontext() as pending:
            result = fit(prepared.scenes, prepared.targets, free, solver=solver, max_steps=max_steps,
                         masks=prepared.masks, weights=weights, rtol=rtol, atol=atol, learning_rate=learning_rate,
                         noise=prepared.noise, coarse_to_fine=coarse_to_fine, simplify=simplify, buckets=buckets,
                         callback=callback, starts=starts, seed=seed, map_size=map_size,
                         map_smoothness=map_smoothness)
        return _photo.finish(result, prepared, weights, pending)
    starts = check_starts(starts)
    max_steps = check_max_steps(max_steps)
    if starts > 1 and (coarse_to_fine or callback):
        raise FitError("starts > 1 fits several starting points: not with coarse_to_fine or a callback")
    if isinstance(free, str) and free.strip() == "auto":
        from ._select import select_model
        if isinstance(scenes, jp.Scene):  # one scene: its mask and weight as select_model's lists
            scenes, targets = [scenes], [targets]
            masks = None if masks is None else [masks]
            weights = None if weights is None else [weights]
        more = {"starts": starts, "seed": seed} if starts > 1 else {}
        return select_model(scenes, targets, noise=noise, solver=solver, max_steps=max_steps, masks=masks,
                            weights=weights, rtol=rtol, atol=atol, learning_rate=learning_rate,
                            callback=callback, **more)
    split_names(free)  # a stray comma is refused before anything compiles
    if isinstance(scenes, jp.Scene):
        scenes, targets = [scenes], [targets]
        masks = None if masks is None else [masks]
        weights = None if weights is None else [weights]
    from . import _mapfit
    if _mapfit.has_arrays(free, scenes[0]):
        if starts > 1 or coarse_to_fine or solver != "lm":
            raise FitError("texture maps and vertex colours are fitted by solver 'lm' (matrix-free) from one "
                           "start: not with starts > 1, coarse_to_fine or another solver")
        if len(scenes) != len(targets):
            raise FitError(f"{len(scenes)} scenes but {len(targets)} targets")
        return _mapfit.fit_arrays(scenes, targets, free, masks=masks, weights=weights, max_steps=max_steps,
                                  rtol=rtol, atol=atol, noise=noise, map_size=map_size, simplify=simplify,
                                  map_smoothness=map_smoothness, callback=callback)
    if coarse_to_fine:
        return _coarse_to_fine(scenes, targets, free, masks=masks, weights=weights, solver=solver,
                               max_steps=max_steps, rtol=rtol, atol=atol, learning_rate=learning_rate,
                               noise=noise, simplify=simplify, buckets=buckets, callback=callback)
    if len(scenes) != len(targets):
        raise FitError(f"{len(scenes)} scenes but {len(targets)} targets")
    if starts > 1:
        from ._multistart import fit_multistart
        return fit_multistart(scenes, targets, free, starts=starts, seed=seed, masks=masks, weights=weights,
                              solver=solver, max_steps=max_steps, rtol=rtol, atol=atol,
                              learning_rate=learning_rate, noise=noise, simplify=simplify, buckets=buckets)
    parts = _Parts()
    problem, scenes = _problem(scenes, targets, free, masks, weights, simplify, buckets)
    opt = describe_solver(solver, rtol, atol, learning_rate, problem.params)
    u0 = _initial(problem)
    max_steps = step_limit(max_steps, np.size(u0))
    setup_seconds = parts.lap()
    run = _run(opt, problem, u0, max_steps, parts, callback, noise)
    return _result(opt, problem, scenes, run, parts, setup_seconds, solver=solver, noise=noise,
                   max_steps=max_steps)


COARSE_MIN_SIZE = 48


def _coarse_factor(height: int, width: int) -> int:
    for f in (4, 2):
        if height % f == 0 and width % f == 0 and min(height, width) // f >= COARSE_MIN_SIZE:
            return f
    return 1


def _block_mean(x: np.ndarray, f: int) -> np.ndarray:
    h, w = x.shape[:2]
    return x.reshape(h // f, f, w // f, f, *x.shape[2:]).mean(axis=(1, 3))


def _coarse_to_fine(scenes, targets, free, *, masks, weights, **kwargs) -> FitResult:
    """`fit` at a lower resolution, then at full resolution from its result."""
    f = _coarse_factor(scenes[0].height, scenes[0].width)
    if f == 1 or any((s.height, s.width) != (scenes[0].height, scenes[0].width) for s in scenes):
        return fit(scenes, targets, free, masks=masks, weights=weights, **kwargs)
    small_scenes, small_targets, small_masks = [], [], []
    for i, (s, t) in enumerate(zip(scenes, targets)):
        t = np.asarray(t, np.float64)
        # Only blocks the mesh covers entirely (in the full-resolution render, in the
        # target's alpha, and in the mask) count: an edge block mixes in the background.
        full = _visibility(s)[2].astype(np.float64)
        if t.shape[2] == 4:
            full = full * (t[..., 3] > 0)
        if masks and masks[i] is not None:
            full = full * (np.asarray(masks[i]) > 0)
        small_masks.append(_block_mean(full, f) >= 1.0)
        small_targets.append(_block_mean(t[..., :3], f))
        small_scenes.append(s.replace(width=s.width // f, height=s.height // f))
    quiet = {k: v for k, v in kwargs.items() if k != "callback"}
    coarse = fit(small_scenes, small_targets, free, masks=small_masks, **quiet)
    refined_start = [r.replace(width=s.width, height=s.height) for r, s in zip(coarse.scenes, scenes)]
    fine = fit(refined_start, targets, free, masks=masks, weights=weights, **kwargs)
    fine.steps += coarse.steps
    fine.seconds += coarse.seconds
    fine.compile_seconds += coarse.compile_seconds
    fine.trace_seconds += coarse.trace_seconds
    fine.setup_seconds += coarse.setup_seconds
    fine.report_seconds += coarse.report_seconds
    fine.initial_rmse = fit_rmse_at(scenes, targets, free, masks, weights)
    fine.message += f" (after {coarse.steps} steps at {small_scenes[0].width}x{small_scenes[0].height}, {coarse.status})"
    return fine


def _problem(scenes, targets, free, masks=None, weights=None, simplify=True,
             buckets=True, shared: dict | None = None) -> tuple[Problem, list]:
    """The `Problem` `fit` solves (free parameters resolved in every scene, targets made),
    and the scenes to put the fitted values in: the given ones, their `terms` with those
    of the free parameters added (the problem lights `simplify`'d copies).
    `shared`: see `_make_target` (problems prepared together share their setup)."""
    masks = masks or [None] * len(scenes)
    weights = weights or [None] * len(scenes)
    params = tuple(resolve(free, scenes[0]))
    for s in scenes[1:]:
        resolve(free, s)  # every scene must have every free parameter
    if any(p.field in ARRAY_FIELDS for p in params):  # `fit` sends these to `fitting._mapfit`
        raise FitError(f"{', '.join(p.name for p in params if p.field in ARRAY_FIELDS)}: texture maps and vertex "
                       "colours are fitted by `fit` alone (not fit_many, several starts or free='auto')")
    if any(p.owner == "exposure" for p in params):  # a gain per target after the first, applied last
        params = tuple(p for p in params if p.owner != "exposure") + tuple(exposures(len(scenes)))
    # Compile only the lighting terms the scenes use or the free parameters can reach.
    keep = terms_for(params)
    fitted = [jp.simplify(s, keep=keep) if simplify else s.replace(terms=jp.Terms()) for s in scenes]
    problem = Problem([_make_target(s, t, m, w, buckets, shared)
                       for s, t, m, w in zip(fitted, targets, masks, weights)], params)
    n_free, n_res = sum(len(p.components) for p in params), problem.n_residuals
    if n_res <= n_free:
        # With no more residuals than unknowns the least-squares problem has a family of
        # exact solutions (and no noise estimate): whatever a solver returned would look
        # converged and perfectly determined.
        raise FitError(f"{problem.n_pixels} fitted pixel(s) give {n_res} residuals for {n_free} free "
                       f"scalars ({', '.join(p.name for p in params)}); a fit needs more residuals than "
                       "unknowns: a larger mask or image, or fewer free parameters")
    # The result's scenes are the caller's, with the terms the free parameters need added:
    # simplified terms would be another static field, so rendering a fitted scene would
    # compile programs that its guess already compiled.
    return problem, [s.replace(terms=s.terms.union(keep)) for s in scenes]


def fit_rmse_at(scenes, targets, free, masks=None, weights=None) -> float:
    """The RMSE of the residual `fit` would minimise, at the scenes' current values."""
    problem, _ = _problem(scenes, targets, free, masks, weights)
    return float(np.sqrt(float(_loss(problem, _initial(problem))) / problem.n_residuals))
