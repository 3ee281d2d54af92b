"""`fit` of texture maps and vertex colours (`fitting._maps`): the problem, the solve in the
one solver loop, coarse-to-fine refinement of a material without a map, and the report:
coverage, undetermined values, per-value standard errors."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxphong as jp

from ._checks import FitError
from ._kept import kept_call
from ._loop import _Parts, _run, step_limit
from ._maps import (Arrays, _scalar_jacobian, _sensitivity, _slopes, add_map, get_map, is_array, noise_level,
                    start_values, vertex_taps)
from ._params import exposures, resolve, terms_for
from ._problem import Problem, _initial, _natural
from ._report import FitResult
from ._solvers import map_solver
from ._target import _make_target

DEFAULT_MAP_SIZE = 128
# Coarse to fine: a finer map is tried while most of the texels it has that any pixel
# samples are sampled by at least MIN_SAMPLES pixels (fewer and the map would fit noise,
# and a texel between pixels is an interpolation, not a measurement), and kept while it
# lowers the sum of squares by more than 2 noise variances per value it adds (Akaike's
# criterion: what a model that only fits noise gains).
MIN_SAMPLES = 3
MIN_WELL_SEEN = 0.5


def has_arrays(free, scene) -> bool:
    """Whether the free names (resolved in `scene`) include a map or vertex colours."""
    return any(is_array(p) for p in resolve(free, scene))


def fit_arrays(scenes, targets, free, *, masks=None, weights=None, max_steps=None, rtol=1e-4, atol=1e-6,
               noise=None, map_size: int | None = None, simplify: bool = True,
               map_smoothness: float = 0.0, callback=None) -> FitResult:
    """`fit` with texture maps or vertex colours free (see `fitting.fit`).

    A material that has a map is fitted at its map's resolution; one without is given a
    1x1 map of its diffuse colour and refined coarse to fine (`_coarse_to_fine`), doubling
    up to `map_size` (default DEFAULT_MAP_SIZE) while the images support it.
    `map_smoothness` > 0 adds a smoothness prior on the maps (`fitting._maps.Arrays.smoothness`).
    `callback` is called after each step as in `fitting.fit`; coarse to fine, at every level."""
    map_size = DEFAULT_MAP_SIZE if map_size is None else int(map_size)
    map_smoothness = float(map_smoothness)
    if not np.isfinite(map_smoothness) or map_smoothness < 0:
        raise FitError(f"map_smoothness: expected a weight >= 0, got {map_smoothness}")
    if map_size < 1 or map_size > 16384:
        raise FitError(f"map_size: expected a side from 1 to 16384, got {map_size}")
    params = _params(free, scenes)
    if scenes[0].mesh is None or scenes[0].mesh.texcoords is None:
        if any(p.field == "diffuse_map" for p in params):
            raise FitError(f"{free}: the mesh has no texture coordinates (OBJ 'vt'), so no map can be fitted")
    shared: dict = {}
    missing = [p for p in params if p.field == "diffuse_map" and get_map(scenes[0], p.row) is None]
    if missing:
        return _coarse_to_fine(scenes, targets, params, missing, masks, weights, max_steps, rtol, atol, noise,
                               map_size, simplify, (shared, map_smoothness, callback))
    return _fit_once(scenes, targets, params, masks, weights, max_steps, rtol, atol, noise, simplify,
                     (shared, map_smoothness, callback))


def _params(free, scenes) -> tuple:
    params = tuple(resolve(free, scenes[0]))
    for s in scenes[1:]:
        resolve(free, s)
    if any(p.owner == "exposure" for p in params):
        params = tuple(p for p in params if p.owner != "exposure") + tuple(exposures(len(scenes)))
    return params


def build(scenes, targets, params, masks=None, weights=None, simplify=True, shared=None, smoothness=0.0):
    """(the `Problem`, with its `arrays` set, and the scenes to put the fitted values in)."""
    masks = masks or [None] * len(scenes)
    weights = weights or [None] * len(scenes)
    keep = terms_for(params)
    fitted = [jp.simplify(s, keep=keep) if simplify else s.replace(terms=jp.Terms()) for s in scenes]
    # The exact pixel count, not a slot per pixel of the image: every product with the
    # Jacobian costs a gather and a scatter per slot, and the map's shape makes each fit's
    # programs its own anyway. (Visibility and the surface are the image size's programs,
    # shared with rendering and every other fit.)
    vertex = any(p.field == "vertex_colors" for p in params)
    groups: dict = {}  # one vertex colouring per mesh
    made, taps = [], []
    for scene, s, t, m, w in zip(scenes, fitted, targets, masks, weights):
        made.append(_make_target(s, t, m, w, False, shared, exact_pixels=True))
        # Right after its target: the visibility it reads is the one just made (kept: the last one).
        taps.append(vertex_taps(scene, np.asarray(made[-1].pixels), made[-1].surface, groups) if vertex else None)
    start = [start_values(p, scenes[0]) for p in params]
    y_size = sum(int(np.prod(s.shape[:-1])) * 3 if is_array(p) else int(np.size(s)) for p, s in zip(params, start))
    problem = Problem(made, params, Arrays(taps, start, np.ones(y_size, np.asarray(start[0]).dtype), smoothness))
    return with_scale(problem), [s.replace(terms=s.terms.union(keep)) for s in scenes]


def _fit_once(scenes, targets, params, masks, weights, max_steps, rtol, atol, noise, simplify, setup) -> FitResult:
    """One solve; `setup` is (the targets' shared setup, the smoothness prior's weight, the
    callback or None)."""
    parts = _Parts()
    shared, smoothness, callback = setup
    problem, scenes = build(scenes, targets, params, masks, weights, simplify, shared, smoothness)
    opt = map_solver(rtol, atol)
    y0 = _initial(problem)
    n_free = sum(int(np.size(s)) for s, p in zip(problem.arrays.start, params) if not is_array(p))
    max_steps = step_limit(max_steps, n_free)
    setup_seconds = parts.lap()
    run = _run(opt, problem, y0, max_steps, parts, callback, noise)
    return report(problem, scenes, run, parts, setup_seconds, noise=noise, max_steps=max_steps)


def report(problem: Problem, scenes, run, parts, setup_seconds, *, noise, max_steps) -> FitResult:
    """The `FitResult` of a solved `Problem` with `arrays`: values at the best point, with entries no
    pixel reads set back to their start (the images say nothing of them), per-entry
    standard errors sigma / sqrt(diag(J^T J)), and the scalar parameters' from their own
    columns (the arrays held at their values)."""
    values = [np.asarray(v) for v in _natural(problem, run.best_u)]
    diag, counts = sensitivity(problem, run.best_u)
    n_res = problem.n_residuals
    if problem.arrays.smoothness:  # the images' part of the loss (the prior's is reported apart)
        image_loss = float(_image_loss(problem, run.best_u))
        prior_loss, run.best_loss = run.best_loss - image_loss, image_loss
        run.loss0 = float(_image_loss(problem, _initial(problem)))
    rmse = float(np.sqrt(run.best_loss / n_res))
    n_seen = sum(int(np.sum(np.asarray(c) > 0)) * 3 for c in counts if c is not None)
    n_scalar = sum(int(np.size(v)) for p, v in zip(problem.params, values) if not is_array(p))
    dof = n_res - n_seen - n_scalar
    sigma = max(float(np.sqrt(run.best_loss / dof)) if dof > 0 else 0.0, noise_level(noise))
    params, stderr, maps, unidentified = {}, {}, {}, []
    for p, v, d, c, s in zip(problem.params, values, diag, counts, problem.arrays.start):
        if not is_array(p):
            params[p.name] = np.asarray(v, np.float64).tolist()
            continue
        c = np.asarray(c)
        unseen = c == 0
        v = np.where(unseen[..., None], np.asarray(s), v)  # never invented
        d = np.asarray(d, np.float64)
        if problem.arrays.smoothness and p.field == "diffuse_map":  # the prior's diagonal: weight x neighbours
            h, w = d.shape[:2]
            neighbours = np.zeros((h, w))
            neighbours[1:] += 1; neighbours[:-1] += 1; neighbours[:, 1:] += 1; neighbours[:, :-1] += 1
            d = d + problem.arrays.smoothness * neighbours[..., None] * (c > 0)[..., None]
        se = np.where(d > 0, sigma / np.sqrt(np.where(d > 0, d, 1.0)), np.inf)
        seen = se[~unseen]
        kind = "texels" if p.field == "diffuse_map" else "vertices"
        maps[p.name] = {
            "values": v, "coverage": c, "stderr": se, "undetermined": int(unseen.sum()),
            "size": list(c.shape), "kind": kind,
            "stderr_median": float(np.median(seen)) if seen.size else float("inf"),
            "stderr_p95": _p95(seen),
            "well_seen": int(np.sum(c >= MIN_SAMPLES))}
        if problem.arrays.smoothness and p.field == "diffuse_map":
            maps[p.name]["smoothness"] = {"weight": problem.arrays.smoothness, "prior_loss": prior_loss}
        values[problem.params.index(p)] = v
        if unseen.any():
            unidentified.append(f"{p.name}: {int(unseen.sum())} of {unseen.size} {kind} no pixel samples "
                                "(kept at their starting values)")
        flat = ~unseen & np.any(d == 0, axis=-1)  # seen, but a channel the residual does not move with
        if flat.any():
            unidentified.append(f"{p.name}: {int(flat.sum())} of {unseen.size} {kind} are seen only where a channel "
                                "of their colour has no effect on the image (it clamps, or the light does not "
                                "reach it): standard error inf there")
    if n_scalar:
        jac = np.asarray(kept_call("fit-map-scalar-jacobian", lambda q, y: (_scalar_jacobian(q, y),), problem,
                                   run.best_u)[0], np.float64)
        jtj = jac.T @ jac
        cov = sigma ** 2 * np.linalg.pinv(jtj)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        se = np.where(np.diag(jtj) > 0, se, np.inf)
        at = 0
        for p, v in zip(problem.params, values):
            if not is_array(p):
                stderr[p.name] = se[at:at + int(np.size(v))].tolist()
                at += int(np.size(v))
    warnings = []
    if problem.arrays.smoothness:
        warnings.append(f"a smoothness prior of weight {problem.arrays.smoothness:g} on the maps: texels few pixels "
                        "see lean to their neighbours (their standard errors include the prior)")
    if rmse > 2 * noise_level(noise):
        warnings.append(f"residual RMSE {rmse:.3g} is {rmse / noise_level(noise):.1f}x the noise level "
                        f"{noise_level(noise):.3g}: the model does not explain the images")
    fitted = [problem.scene_with(s, values, i) for i, s in enumerate(scenes)]
    report_seconds = parts.lap()
    return FitResult(status=run.status, message=run.message, steps=run.steps, seconds=run.seconds,
                     compile_seconds=parts.compile, trace_seconds=parts.trace, rmse=rmse, n_residuals=n_res,
                     initial_rmse=float(np.sqrt(run.loss0 / n_res)), params=params, stderr=stderr,
                     singular_values=[], unidentified=unidentified, warnings=warnings, scenes=fitted,
                     setup_seconds=setup_seconds, report_seconds=report_seconds,
                     free=[p.name for p in problem.params], solver="lm", noise=noise, max_steps=max_steps,
                     losses=run.losses, maps=maps)


def _p95(x: np.ndarray) -> float:
    """The 95th percentile of standard errors, inf where there are none; where some are
    inf, the value above it (interpolating between two infs is inf - inf, NaN)."""
    if not x.size:
        return float("inf")
    return float(np.percentile(x, 95) if np.all(np.isfinite(x)) else np.percentile(x, 95, method="higher"))


def _image_loss(problem: Problem, y):
    """The images' sum of squares at the solver's `y` (without the smoothness prior's)."""
    return kept_call("fit-image-loss", lambda q, y: (jnp.sum(q.residuals_natural(q.natural(y)) ** 2),), problem, y)[0]


def sensitivity(problem: Problem, y, slopes: bool = False) -> tuple:
    """`fitting._maps._sensitivity(problem, y)` as a program kept between processes
    (`fitting._kept`): (per parameter the diagonal of J^T J, per parameter the counts of
    pixels reading each entry, None for a scalar parameter), and with `slopes` the (n,)
    slopes d value / d u of the unknowns there (`_slopes`; the same program computes them
    for the report, which does not use them: one program, not two, for a process to load)."""
    out = kept_call("fit-map-sensitivity", _sensitivity_parts, problem, y)
    n = len(problem.params)
    counts = iter(out[n:-1])  # (the scalars' None counts have no leaves)
    found = list(out[:n]), [next(counts) if is_array(p) else None for p in problem.params]
    return (*found, out[-1]) if slopes else found


def _sensitivity_parts(problem, y):
    return (*jax.tree.leaves(_sensitivity(problem, y)), _slopes(problem, y))


def with_scale(problem: Problem) -> Problem:
    """`problem` with its `arrays.scale` set so that J^T J has a unit diagonal at the start
    (1 where the images do not depend on an unknown): from the sensitivity program the
    report runs too."""
    y0 = _initial(problem)
    diag, _, slopes = sensitivity(problem, y0, slopes=True)
    d = np.concatenate([np.asarray(x).reshape(-1) for x in diag]) * np.asarray(slopes) ** 2
    scale = np.where(d > 0, np.sqrt(np.where(d > 0, d, 1.0)), 1.0).astype(np.asarray(y0).dtype)
    return eqx.tree_at(lambda q: q.arrays.scale, problem, jax.device_put(scale))


def upsample(texels: np.ndarray, wrap: str, size: tuple) -> np.ndarray:
    """`texels` (h, w, 4) resampled bilinearly at the texel centres of a map of `size`
    (h2, w2): the finer map draws (nearly) the image the coarser one drew."""
    h2, w2 = size
    s = (np.arange(w2) + 0.5) / w2
    t = (np.arange(h2) + 0.5) / h2
    uv = np.stack(np.meshgrid(s, t), axis=-1).reshape(-1, 2).astype(texels.dtype)
    index, weight = (np.asarray(x) for x in jp.texel_taps(texels.shape[:2], wrap, uv))
    flat = texels.reshape(-1, 4)
    return np.einsum("nk,nkc->nc", weight, flat[index]).reshape(h2, w2, 4).astype(texels.dtype)


def _coarse_to_fine(scenes, targets, params, missing, masks, weights, max_steps, rtol, atol, noise, map_size,
                    simplify, setup) -> FitResult:
    """Materials without a map start from a 1x1 map of their diffuse colour (clipped to
    [0, 1]; the diffuse colour becomes 1) and their maps double in size while the images
    support it (MIN_SAMPLES, MIN_WELL_SEEN, Akaike's criterion), up to `map_size`."""
    for p in missing:
        kd = np.asarray(scenes[0].material.diffuse)
        kd = kd[p.row] if p.row is not None else kd
        texel = np.clip(np.asarray(kd, np.float64), 0.0, 1.0).reshape(1, 1, 4).astype(kd.dtype)
        scenes = [add_map(s, p.row, texel) for s in scenes]
    result = _fit_once(scenes, targets, params, masks, weights, max_steps, rtol, atol, noise, simplify, setup)
    initial_rmse = result.initial_rmse  # the whole fit's start: the 1x1 level's
    levels = [{"size": [1, 1], "rmse": result.rmse, "steps": result.steps, "kept": True}]
    size = 1
    sigma2 = noise_level(noise) ** 2
    while size * 2 <= map_size and result.status != "interrupted":
        size *= 2
        finer = []
        for s in result.scenes:
            for p in missing:
                texture = get_map(s, p.row)
                s = add_map(s, p.row, upsample(np.asarray(texture.texels), texture.wrap, (size, size)), texture.wrap)
            finer.append(s)
        problem, _ = build(finer, targets, params, masks, weights, simplify, *setup[:2])
        _, counts = sensitivity(problem, _initial(problem))
        supported = True
        for p, c in zip(params, counts):
            if p in missing:
                c = np.asarray(c)
                if np.sum(c >= MIN_SAMPLES) < MIN_WELL_SEEN * max(np.sum(c > 0), 1):
                    supported = False
        if not supported:
            levels.append({"size": [size, size], "kept": False, "why": f"fewer than half the texels any pixel "
                                                                      f"samples are sampled by {MIN_SAMPLES}"})
            break
        trial = _fit_once(finer, targets, params, masks, weights, max_steps, rtol, atol, noise, simplify, setup)
        added = 3 * sum(int(np.sum(np.asarray(trial.maps[p.name]["coverage"]) > 0))
                        - int(np.sum(np.asarray(result.maps[p.name]["coverage"]) > 0)) for p in missing)
        gain = (result.rmse ** 2 - trial.rmse ** 2) * result.n_residuals
        kept = gain > 2 * sigma2 * max(added, 1)
        levels.append({"size": [size, size], "rmse": trial.rmse, "steps": trial.steps, "kept": bool(kept)})
        # The steps and times of every level so far, whichever level's values are kept.
        spent = ("steps", "seconds", "compile_seconds", "trace_seconds", "setup_seconds", "report_seconds")
        for k in spent:
            setattr(trial, k, getattr(trial, k) + getattr(result, k))
        if not kept and trial.status != "interrupted":
            for k in spent:
                setattr(result, k, getattr(trial, k))
            break
        result = trial  # (an interrupted level is the result: the loop ends with it)
    result.initial_rmse = initial_rmse
    for p in missing:
        result.maps[p.name]["levels"] = levels
    final = result.maps[missing[0].name]["size"]
    result.message += f" (coarse to fine: a {final[1]}x{final[0]} map, from 1x1)"
    return result
