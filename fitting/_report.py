"""What a fit reports: the `FitResult`, its standard errors and what the images do not
determine (`identifiability`), and its warnings."""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np


from ._kept import kept_call
from ._checks import NOISE_FLOOR
from ._interrupts import keep
from ._loop import DEFAULT_MAX_STEPS, _Parts, _Run, _state_jacobian
from ._params import MAX_SHININESS
from ._problem import Problem, _named, _natural
from ._qr import _r_factor
from ._unidentified import by_material

# A parameter (or combination) whose relative standard error at that noise level exceeds
# this is reported as not determined by the images.
MAX_RELATIVE_STDERR = 0.1
# A fit whose residual RMSE exceeds this many times the noise level is reported as not
# explained by the model (a wrong model, a wrong mesh, or noisier images than stated).
MAX_RMSE_OVER_NOISE = 3.0


@dataclasses.dataclass
class FitResult:
    """What a fit found, and how much to trust it.

    status: "converged", "max_steps" (hit the step limit), "diverged" (non-finite or a
        loss above the start) or "failed" (the solver stopped with an error; see message).
    message: a human-readable reason.
    steps: solver steps taken.
    seconds: wall time of the solve loop, less the compilation in it.
    compile_seconds: wall time of XLA compiling during the call (or loading compiled
        programs from the persistent cache, `jaxphong.enable_cache`): visibility, the
        solver's step, the identifiability Jacobian. 0 when everything was compiled before.
    trace_seconds: wall time of JAX tracing and lowering during the call (not kept on
        disk: a new process pays it even when the cache has the compiled programs).
    rmse: root mean square residual over fitted pixel channels, at the result.
    n_residuals: how many pixel channels the residual has.
    initial_rmse: the same at the initial guess.
    params: name -> value(s) in scene units (RGB for colours).
    stderr: name -> Gauss-Newton standard errors, sqrt(diag(sigma^2 (J^T J)^-1)), with
        sigma^2 = SSR / (n - p), or the stated noise^2 where that is larger; inf for a
        value the images do not constrain at all.
    singular_values: of the Jacobian with columns scaled to relative changes, descending.
    unidentified: parameters (or "a ~ b" combinations) the images do not determine, at a
        noise level of max(sigma, NOISE_FLOOR); see `identifiability`. Values of a scene
        of several materials are named once per material ("materials.floor: specular,
        shininess (its highlight is not seen)"; `fitting._unidentified`).
    warnings: what else makes the result doubtful even when the solver converged: a
        residual well above the noise level (the model does not explain the images), a
        parameter pinned at a bound of its range.
    scenes: the fitted scenes, one per target: the given scenes with the fitted values,
        their `terms` with those the free parameters need added.
    selection: with free="auto", one entry per model tried (see `fitting.select_model`).
    setup_seconds: wall time of building the problem before the solve: resolving the
        free parameters and each target's visibility (run once), less compilation.
    report_seconds: wall time after the solve: the identifiability report and warnings,
        less compilation (the Jacobian comes from the least-squares solvers' last state
        when that is at the best point, else it is computed afresh).
        A fit's whole wall time is setup + seconds + report + compile + trace.
    free, solver, noise, max_steps: what was asked for (the free parameters by name, as
        resolved: "kd" is "material.diffuse"), so that the fit can be repeated.
    starts: how many starting points were fitted (`fit(..., starts=K)`); the result is
        the best of them.
    starts_agreeing: how many of the starts reached the best one's values (each
        component within `fitting.fit_multistart`'s `agree`, relative), the best
        included; None for a fit from one start. 1 of several comes with a warning.
    start_rmse: each start's final RMSE (NaN where it diverged or failed), in start
        order (start 0 is the scenes' own guess); empty for one start.
    start_status: each start's status; empty for one start.
    best_start: which start the result is (0 for one start).
    setup_error: with `fitting.fit_many`, why a problem could not be set up (its inputs:
        an empty mask, a target of the wrong size...; status "failed", no step taken);
        None for every result of a solve.
    sources: per target read from a file (`fitting.read_target`, or a path given to
        `fit`), how it was read: path, format, bits, encoding, why that encoding, EXIF
        orientation; empty for a fit of linear arrays.
    tone_curve: the tone-curve check after the fit. For targets read from files, the
        candidate encodings compared by a linearised refit: "assumed", "fits" (the best),
        "chi2_assumed", "chi2_fits", "channels", "flagged" (then a warning names the
        encoding that fits). For arrays, the power law target ~ fit^p: "exponent", the
        sums of squares "ssr" (p = 1) and "ssr_curve", "chi2", "flagged". None where it
        could not be run.
    losses: the sum of squared residuals at the start and after each solver step (what
        `fitting.plot_fit` draws); empty where the steps were not kept (`fit_many`'s
        batches, several starts).
    maps: per free texture map or vertex colours (by name, `fitting._mapfit.report`):
        "values" the fitted (h, w, 4) texels or (V, 4) colours (alpha as given),
        "coverage" (h, w) or (V,) how many fitted pixels sample each, "undetermined" how
        many no pixel samples (kept at their start, and named in `unidentified`),
        "stderr" (h, w, 3) or (V, 3) standard errors sigma / sqrt(diag(J^T J)) (inf where
        unseen, or where a channel has no effect on the image), "stderr_median" and "stderr_p95" over the sampled ones, "well_seen" how
        many >= 3 pixels sample, "size", "kind"; with coarse to fine, "levels" the sizes
        tried. Empty for a fit of scalar values alone.

    `ok` is the one flag to trust: converged, every parameter determined, no warning.
    """

    status: str
    message: str
    steps: int
    seconds: float
    compile_seconds: float
    rmse: float
    n_residuals: int
    initial_rmse: float
    params: dict
    stderr: dict
    singular_values: list
    unidentified: list
    warnings: list
    scenes: list
    selection: list = dataclasses.field(default_factory=list)
    setup_seconds: float = 0.0
    report_seconds: float = 0.0
    trace_seconds: float = 0.0
    free: list = dataclasses.field(default_factory=list)
    solver: str = "lm"
    noise: float | None = None
    max_steps: int = DEFAULT_MAX_STEPS
    starts: int = 1
    starts_agreeing: int | None = None
    start_rmse: list = dataclasses.field(default_factory=list)
    start_status: list = dataclasses.field(default_factory=list)
    best_start: int = 0
    setup_error: str | None = None
    sources: list = dataclasses.field(default_factory=list)
    tone_curve: dict | None = None
    losses: list = dataclasses.field(default_factory=list)
    maps: dict = dataclasses.field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    @property
    def ok(self) -> bool:
        return self.converged and not self.unidentified and not self.warnings


def _result(opt, problem: Problem, scenes: list, run: _Run, parts: _Parts, setup_seconds: float, *,
            solver: str, noise: float | None, max_steps: int) -> FitResult:
    """The `FitResult` of a finished `_run`: the report at its best values (`parts`: the
    call's clock, its compile and trace totals read here)."""
    values = _natural(problem, run.best_u)
    n_res = problem.n_residuals
    fields = dict(status=run.status, message=run.message, steps=run.steps, seconds=run.seconds,
                  best_loss=run.best_loss, loss0=run.loss0, setup_seconds=setup_seconds, solver=solver,
                  noise=noise, max_steps=max_steps, losses=run.losses)
    try:
        # A least-squares solver's last state holds the Jacobian at the point it returned,
        # which is the best point unless the loop ended elsewhere (interrupted, diverged):
        # there the report needs no Jacobian of its own.
        jac = None
        if run.last_u is not None and np.array_equal(np.asarray(run.last_u), np.asarray(run.best_u)):
            jac = _state_jacobian(opt, problem, run.last_u, run.state)
        if jac is None:
            report = identifiability(problem, values, run.best_loss, n_res, noise)
        else:
            flat = np.concatenate([np.ravel(np.asarray(v)) for v in values])
            report = _identifiability_of(problem, flat, [int(np.size(v)) for v in values], jac, run.best_loss,
                                         n_res, noise)
        return _assemble(problem, scenes, values, report, parts, **fields)
    except KeyboardInterrupt as e:
        # Interrupted in the report (its Jacobian or checks may compile for seconds): the
        # solve's values still come back, without standard errors or checks.
        keep(e)
        unknown = {p.name: [math.inf] * int(np.size(v)) for p, v in zip(problem.params, values)}
        report = {"stderr": unknown, "singular_values": [], "unidentified": []}
        fields.update(status="interrupted", message=f"interrupted in the report after {run.steps} steps: the "
                                                    "values are the solve's, without standard errors")
        return _assemble(problem, scenes, values, report, parts, checks=False, **fields)


def _assemble(problem: Problem, scenes: list, values: list, report: dict, parts: _Parts, *, best_loss: float,
              loss0: float, compile_before: float = 0.0, trace_before: float = 0.0, checks: bool = True,
              **fields) -> FitResult:
    """The `FitResult` of a solved problem at its best `values` (scene units), with its
    identifiability `report`: RMSEs, warnings, the fitted scenes, the named values.
    `parts` is the call's clock (its compile and trace totals, plus `compile_before` and
    `trace_before`, are the result's); `checks`: a photograph's (`fitting._tone`);
    `fields`: status, message, steps, seconds, setup_seconds, solver, noise, max_steps."""
    n_res = problem.n_residuals
    rmse = float(np.sqrt(best_loss / n_res))
    warnings = _warnings(problem, values, rmse, max(fields["noise"] or 0.0, NOISE_FLOOR))
    fitted = [problem.scene_with(s, values, i) for i, s in enumerate(scenes)]
    tone = None
    if checks:
        from . import (
            _tone,  # checks a photograph needs: a tone curve, values no material has
        )
        level = max(fields["noise"] or 0.0, NOISE_FLOOR)
        pending = _tone.deferred_checks()
        if pending is None:
            tone, tone_warnings = _tone.tone_warning(problem, values, level)
        else:  # (made by `_tone.settle` where the encoding check, which replaces it, is not)
            tone, tone_warnings = None, []
            pending.append((len(warnings), lambda: _tone.tone_warning(problem, values, level)))
        warnings += tone_warnings + _tone.implausible(problem, values, fitted[0])
    report_seconds = parts.lap()
    return FitResult(
        compile_seconds=compile_before + parts.compile, trace_seconds=trace_before + parts.trace,
        rmse=rmse, n_residuals=n_res, initial_rmse=float(np.sqrt(loss0 / n_res)),
        params=_named(problem, values), stderr=report["stderr"],
        singular_values=report["singular_values"], unidentified=report["unidentified"],
        warnings=warnings, scenes=fitted, report_seconds=report_seconds, tone_curve=tone,
        free=[p.name for p in problem.params], **fields)


def _warnings(problem, values, rmse: float, noise: float) -> list[str]:
    out = []
    if rmse > MAX_RMSE_OVER_NOISE * noise:
        out.append(f"residual RMSE {rmse:.3g} is {rmse / noise:.1f}x the noise level {noise:.3g}: "
                   "the model does not explain the images (wrong shading or specular model, "
                   "wrong mesh or lights, a poor local minimum, or noisier images than stated: "
                   "pass noise=)")
    for p, v in zip(problem.params, values):
        if p.transform == "logit128" and float(np.max(np.asarray(v))) > 0.99 * MAX_SHININESS:
            out.append(f"{p.name} = {float(np.max(np.asarray(v))):.4g} is at OpenGL's limit {MAX_SHININESS:g}: "
                       "the highlight is sharper than the model can express")
    return out


def _jacobian_parts(problem, flat, sizes):
    def res(x):
        parts, start = [], 0
        for p, n in zip(problem.params, sizes):
            parts.append(x[start:start + n])
            start += n
        return problem.residuals_natural(parts)
    return (jax.jacfwd(res)(flat),)


def _jacobian(problem, flat, sizes):
    """d residuals / d parameters in scene units, (n_residuals, n_parameters)."""
    return kept_call("fit-jacobian", _jacobian_parts, problem, flat, tuple(int(n) for n in sizes))[0]


def identifiability(problem: Problem, values, ssr: float, n_res: int, noise: float | None = None) -> dict:
    """Standard errors and what the images do not determine, from the Jacobian at `values`.

    The Jacobian J of the residuals is taken with respect to the parameters in scene
    units, and its columns scaled to relative changes: Z = J diag(max(|p|, 0.05)). With
    Z = U S V^T (all p directions, a zero singular value for each the data do not see),
    the covariance is sigma^2 (J^T J)^-1 = sigma^2 D V S^-2 V^T D, D the scaling, and

      - standard errors: sqrt of its diagonal, sigma^2 = SSR / (n - p) (at least the
        stated noise^2); inf where a zero singular value's direction involves the value;
      - unidentified: a parameter whose relative standard error at the noise level
        max(sigma, NOISE_FLOOR) exceeds MAX_RELATIVE_STDERR, and each direction of Z whose
        singular value is that weak, as the combination ("a ~ b") of the parameters in it.

    A parameter no residual depends on (a zero column: a back material without two-sided
    lighting) is one such direction by itself, and is taken out first: the rounding-level
    components other parameters have in a null direction would otherwise make every
    parameter look undetermined.
    """
    flat = np.concatenate([np.ravel(np.asarray(v)) for v in values])
    sizes = [int(np.size(v)) for v in values]
    J = np.asarray(_jacobian(problem, jax.device_put(flat), tuple(sizes)))
    return _identifiability_of(problem, flat, sizes, J, ssr, n_res, noise)


def _identifiability_of(problem, flat, sizes, J, ssr, n_res, noise) -> dict:
    """`identifiability` from the Jacobian J (N x p, scene units) at the values `flat`."""
    names = [c for p in problem.params for c in p.components]
    n_par = J.shape[1]
    sigma2 = ssr / max(n_res - n_par, 1)
    if noise is not None:
        sigma2 = max(sigma2, noise ** 2)
    scale = np.maximum(np.abs(flat.astype(np.float64)), 0.05)
    # Z = J D = Q (R D): everything below reads Z through its p x p factor R D (the same
    # singular values, right singular vectors and column norms), never its N rows again.
    Z = _r_factor(J) * scale
    level = max(np.sqrt(sigma2), NOISE_FLOOR)
    column = np.linalg.norm(Z, axis=0)
    seen = column > 1e-12 * max(column.max(initial=0.0), 1e-300)
    # Directions in the parameters the data see: the SVD of the seen columns, with a zero
    # singular value for each direction of them that is not seen either (n >= p here).
    s_seen, vt_seen = np.linalg.svd(Z[:, seen], full_matrices=False)[1:]
    s = np.zeros(n_par)
    vt = np.zeros((n_par, n_par))
    s[:seen.sum()] = s_seen
    vt[:seen.sum(), np.flatnonzero(seen)] = vt_seen
    for row, k in enumerate(np.flatnonzero(~seen), start=seen.sum()):
        vt[row, k] = 1.0
    # Components at rounding level are zero: 1e-17 of a parameter in a null direction is
    # float noise, not a dependence (and 0 * inf must count as 0, not NaN).
    weight = np.where(np.abs(vt) > 1e-8, vt ** 2, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):  # x / 0 is inf; 0 / 0 is dropped
        terms = np.where(weight > 0, weight / (s ** 2)[:, None], 0.0)
    relative_var = terms.sum(axis=0)  # of each parameter, in units of (its scale)^2
    rel_err = level * np.sqrt(relative_var)
    # inf where no residual constrains a value, even at a sum of squares of exactly 0
    # (a noise-free target fitted to the last bit: 0 * inf would be NaN).
    with np.errstate(invalid="ignore"):
        stderr_flat = np.where(np.isinf(relative_var), np.inf, scale * np.sqrt(sigma2) * np.sqrt(relative_var))
    unidentified = [names[i] for i in range(n_par) if not rel_err[i] <= MAX_RELATIVE_STDERR]
    for k in range(n_par):  # s descends: the SVD's, then the zeros of the unseen columns
        if s[k] == 0 or level / s[k] > MAX_RELATIVE_STDERR:
            members = [names[i] for i in np.argsort(-np.abs(vt[k]), kind="stable") if abs(vt[k, i]) > 0.3]
            if len(members) > 1:
                combo = " ~ ".join(members)
                if combo not in unidentified:
                    unidentified.append(combo)
    stderr, start = {}, 0
    for p, n in zip(problem.params, sizes):
        stderr[p.name] = stderr_flat[start:start + n].tolist()
        start += n
    unidentified = by_material(unidentified, names, seen.tolist())  # each value once, per material
    return {"stderr": stderr, "singular_values": s.tolist(), "unidentified": unidentified}
