"""Many independent fits at once: batched (`jax.vmap`) and sharded over the local devices.

`fit_many` solves B problems (each one or more targets of its own scenes, the same free
parameter names) as few programs: problems whose prepared `Problem` pytrees have the same
structure and array shapes (the shape buckets of `make_target`: other meshes, cameras and
materials land in one) are stacked along a leading batch axis, and each solver step runs
for the whole batch in one call. The per-problem logic of `fit` (best-so-far, the
rounding-floor stop, divergence, the report) runs on the host with one entry per
problem; a problem that has stopped is frozen (its state no longer changes) while the
rest go on, and the batch is compacted to a smaller one once at most half of it is
still running. Each result is what `fit` reports for that problem alone.

`fit_multistart` runs one problem from K spread initial guesses as one such batch and
returns the best.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import jaxphong as jp
from jaxphong._jit import filter_jit
from jaxphong._kept import kept_call

from ._fit import (NOISE_FLOOR, FitError, FitResult, Problem, _init_parts, _named, _Parts, _problem,
                   _step_parts, _warnings, check_noise, identifiability, make_solver)
from ._params import MAX_SHININESS, ParameterError, resolve, to_unconstrained

BATCH_AXIS = "batch"
# Compaction moves the running rows of a batch of at least this many into one of half
# the size or less. Each new batch size compiles its step once (seconds on a CPU) and a
# step's cost stops shrinking with the rows at a few of them, so small batches keep
# their stopped rows frozen instead.
COMPACT_MIN_ROWS = 8


# ----------------------------------------------------------------------------- programs
#
# Each takes the problems' arrays with a leading batch axis (or, `shared`, one problem's
# arrays for every row: the starts of `fit_multistart`) and the problems' static part
# apart, so that a batch of other values compiles nothing new.

def _one_init(solver, static, arrays, u):
    problem = eqx.combine(arrays, static)
    return _init_parts(solver, problem, u)


def _one_step(solver, static, arrays, u, state, active):
    problem = eqx.combine(arrays, static)
    new_u, done, result, succeeded, loss, kept, *new_state = _step_parts(solver, problem, u, tuple(state))
    # A problem that has stopped keeps its u and state: its later rows are ignored, and a
    # frozen row cannot drift into non-finite values that a solver's inner loops (which
    # run, batched, until every row is done) would then chase.
    new_u = jnp.where(active, new_u, u)
    new_state = [jnp.where(active, n, o) for n, o in zip(new_state, state)]
    return (new_u, done, result, succeeded, loss, kept, *new_state)


def _one_initial(static, arrays):
    return eqx.combine(arrays, static).initial()


def _batched(fun, mesh, shared, n_batched):
    """`fun` vmapped over the leading axis of its last `n_batched` arguments (and of the
    problem's arrays, the first of them, unless `shared`). With a mesh, the inputs come
    split over its devices along that axis (`_put`) and the compiler partitions the
    program the same way: rows never interact, so each device runs its own."""
    del mesh
    axes = (None if shared else 0,) + (0,) * (n_batched - 1)
    return jax.vmap(fun, in_axes=axes)


def _init_program(solver, static, mesh, shared, arrays, u):
    return tuple(_batched(lambda a, u: _one_init(solver, static, a, u), mesh, shared, 2)(arrays, u))


def _step_program(solver, static, mesh, shared, arrays, u, state, active):
    return tuple(_batched(lambda a, u, s, act: _one_step(solver, static, a, u, s, act), mesh, shared, 4)(
        arrays, u, state, active))


def _initial_program(static, mesh, shared, arrays):
    return (_batched(lambda a: _one_initial(static, a), mesh, shared, 1)(arrays),)


_SHARDED = {}


def _call(name, mesh, program, *args):
    """`program(*args)` compiled: without a mesh kept on disk (`jaxphong._kept`: a new
    process skips tracing); with one a plain compiled call (a kept program is exported
    for one device)."""
    if mesh is None:
        return kept_call(name, program, *args)
    if name not in _SHARDED:
        _SHARDED[name] = filter_jit(program)
    return _SHARDED[name](*args)


# ----------------------------------------------------------------------------- batches

def _bucket_key(problem: Problem):
    """What must agree for problems to share one batch: the pytree structure (static
    fields included) and every array leaf's shape and dtype."""
    arrays, static = eqx.partition(problem, eqx.is_array)
    leaves, treedef = jax.tree.flatten(arrays)
    return (treedef, jax.tree.structure(static), str(jax.tree.leaves(static)),
            tuple((x.shape, str(x.dtype)) for x in leaves))


def _ladder(n: int) -> int:
    """The batch size rung >= n of {1, 2, 3, 4, 6, 8, 12, 16, 24, 32, ...}: batches of
    nearby sizes share one compiled program, with at most a third of the rows padding."""
    if n <= 2:
        return max(n, 1)
    power = 1 << (n - 1).bit_length()
    return 3 * power // 4 if 3 * power // 4 >= n else power


def _batch_size(n: int, n_devices: int) -> int:
    """Rows for n problems: a rung of `_ladder`, a multiple of the device count."""
    rows = _ladder(n)
    return -(-rows // n_devices) * n_devices


def _mesh(devices) -> Mesh | None:
    """A 1-D mesh over `devices` (None: no sharding, for one device)."""
    devices = list(devices)
    return Mesh(np.array(devices), (BATCH_AXIS,)) if len(devices) > 1 else None


def _put(tree, mesh, sharded=True):
    """Place a batch's arrays: split along the batch axis over the mesh (or replicated,
    `sharded` False), or on the default device without a mesh."""
    if mesh is None:
        return jax.device_put(tree)
    spec = PartitionSpec(BATCH_AXIS) if sharded else PartitionSpec()
    return jax.device_put(tree, NamedSharding(mesh, spec))


def _stack(problems: Sequence[Problem], rows: Sequence[int]):
    """(the batch's arrays: each leaf (len(rows), ...) with row k from problems[rows[k]],
    the static part they share)."""
    parts = [eqx.partition(p, eqx.is_array) for p in problems]
    static = parts[0][1]
    arrays = jax.tree.map(lambda *xs: np.stack([np.asarray(xs[r]) for r in rows]), *[a for a, _ in parts])
    return arrays, static


def _take(tree, index: np.ndarray, mesh):
    """Rows `index` of every leaf, placed as a batch."""
    return _put(jax.tree.map(lambda x: x[index], jax.device_get(tree)), mesh)


# ----------------------------------------------------------------------------- progress

class _Progress:
    """One line on stderr, rewritten in place: problems done / total, elapsed, ETA."""

    def __init__(self, total: int, enabled: bool | None, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else bool(enabled)
        self.total, self.done, self.start, self.shown = total, 0, time.perf_counter(), 0.0
        self.width = 0

    def update(self, done: int | None = None, note: str = "", force: bool = False) -> None:
        if done is not None:
            self.done = done
        now = time.perf_counter()
        if not self.enabled or (not force and now - self.shown < 0.2):
            return
        self.shown = now
        elapsed = now - self.start
        eta = ""
        if 0 < self.done < self.total:
            eta = f", ETA {elapsed * (self.total - self.done) / self.done:.0f} s"
        line = f"fit_many: {self.done}/{self.total} done, {elapsed:.1f} s{eta}{note}"
        self.stream.write("\r" + line.ljust(self.width))
        self.stream.flush()
        self.width = len(line)

    def close(self) -> None:
        if self.enabled:
            self.update(force=True)
            self.stream.write("\n")
            self.stream.flush()


# ----------------------------------------------------------------------------- fit_many

@dataclasses.dataclass
class _Case:
    """One problem of `fit_many` on its way: its inputs, then its prepared Problem."""

    scenes: list
    targets: list
    masks: list | None
    weights: list | None
    problem: Problem | None = None
    fitted_scenes: list | None = None
    error: str | None = None
    setup_seconds: float = 0.0
    result: FitResult | None = None


def _cases(scenes, targets, masks, weights) -> list[_Case]:
    if len(scenes) != len(targets):
        raise FitError(f"{len(scenes)} problems' scenes but {len(targets)} problems' targets")
    for name, extra in (("masks", masks), ("weights", weights)):
        if extra is not None and len(extra) != len(scenes):
            raise FitError(f"{name}: {len(extra)} entries for {len(scenes)} problems (give None for none)")
    out = []
    for i, (s, t) in enumerate(zip(scenes, targets)):
        s_list = [s] if isinstance(s, jp.Scene) else list(s)
        # One array is one target; a list (or tuple) of arrays is one per scene.
        t_list = list(t) if isinstance(t, (list, tuple)) else [t]
        m = None if masks is None else masks[i]
        w = None if weights is None else weights[i]
        m_list = None if m is None else (list(m) if isinstance(m, (list, tuple)) else [m])
        w_list = None if w is None else (list(w) if isinstance(w, (list, tuple)) else [w])
        out.append(_Case(s_list, t_list, m_list, w_list))
    return out


def _setup(case: _Case, free, simplify: bool, buckets: bool) -> None:
    """Prepare one problem (its visibility, its pixels); a FitError or ParameterError is
    kept as the problem's failure rather than raised."""
    parts = _Parts()
    try:
        if len(case.scenes) != len(case.targets):
            raise FitError(f"{len(case.scenes)} scenes but {len(case.targets)} targets")
        case.problem, case.fitted_scenes = _problem(case.scenes, case.targets, free, case.masks, case.weights,
                                                    simplify, buckets)
    except (FitError, ParameterError) as e:
        case.error = str(e)
    case.setup_seconds = parts.lap()


def _free_names(free, scene) -> list[str]:
    try:
        return [p.name for p in resolve(free, scene)]
    except ParameterError:
        return [n.strip() for n in free.split(",") if n.strip()] if isinstance(free, str) else list(free)


def _setup_failure(case: _Case, free, options: dict) -> FitResult:
    """The result of a problem whose setup failed: status "failed", the reason, no values."""
    return FitResult(status="failed", message=f"setup failed: {case.error}", steps=0, seconds=0.0,
                     compile_seconds=0.0, rmse=math.nan, n_residuals=0, initial_rmse=math.nan, params={},
                     stderr={}, singular_values=[], unidentified=[], warnings=[], scenes=list(case.scenes),
                     setup_seconds=case.setup_seconds, free=_free_names(free, case.scenes[0]), **options)


def fit_many(scenes, targets, free, *, masks=None, weights=None, solver: str = "lm", max_steps: int = 100,
             rtol: float = 1e-4, atol: float = 1e-6, learning_rate: float = 0.02, noise: float | None = None,
             simplify: bool = True, buckets: bool = True, progress: bool | None = None,
             devices=None, compact: bool = True) -> list[FitResult]:
    """Fit B independent problems together; what `fit` reports for each, in order.

    Args:
        scenes: B entries, each a `Scene` or a list of scenes (one per target of that
            problem); each problem's own initial guess.
        targets: B entries, each an (H, W, 3|4) array in [0, 1] (one target) or a list of
            them (one per scene of the problem).
        free: the free-parameter names, shared by all problems ("kd,ks,shininess", ...;
            not "auto": select a model per problem with `fit`).
        masks, weights: None, or B entries, each None, an (H, W) array or a list of them.
        solver, max_steps, rtol, atol, learning_rate, noise, simplify, buckets: as `fit`.
        progress: a line on stderr with problems done / total and an ETA; default on
            when stderr is a terminal.
        devices: the devices to shard each batch over (default `jax.local_devices()`;
            one device runs unsharded).
        compact: move the problems still running into a batch of half the size (or
            less) once they fit in it, from batches of COMPACT_MIN_ROWS rows or more (each
            batch size compiles its own step once); False keeps the first batch to the
            end, stopped problems frozen in it.

    Returns:
        One `FitResult` per problem, in order, each as `fit` gives for that problem alone
        (values, status, message, steps, stderr, unidentified, warnings, to float
        rounding: batched arithmetic may round differently). Timings are shares:
        `seconds`, `compile_seconds` and `trace_seconds` are the problem's share of its
        batch's (the batch's time over its problems). A problem whose setup fails (an
        empty mask, a target of the wrong size, a scene without a named parameter) does
        not stop the rest: its result has status "failed" and the reason in `message`
        ("setup failed: ..."), no values, and `ok` False. Arguments shared by all
        problems that are wrong (a solver name, the noise level, B scenes and B' targets)
        raise FitError at once.

    Raises:
        FitError: on wrong shared arguments (see above).

    A KeyboardInterrupt ends the call early: problems in flight get status "interrupted"
    and their best values so far, problems not yet started status "interrupted" and no
    values; nothing is lost of those already done.

    Calls on chunks of a longer list (32 problems at a time, say) reuse the compiled
    programs: batch sizes are rounded up to a small ladder (1, 2, 3, 4, 6, 8, 12, 16, 24,
    32, ...) with padding rows that never count.
    """
    noise = check_noise(noise)
    if isinstance(free, str) and free.strip() == "auto":
        raise FitError("free='auto' selects a model per problem; fit_many fits one model: name the free "
                       "parameters, or call fit(..., free='auto') per problem")
    opt = make_solver(solver, rtol, atol, learning_rate)
    if max_steps < 1:
        raise FitError(f"max_steps: must be at least 1, got {max_steps}")
    cases = _cases(list(scenes), list(targets), masks, weights)
    devices = list(jax.local_devices() if devices is None else devices)
    options = {"solver": solver, "noise": noise, "max_steps": max_steps}
    bar = _Progress(len(cases), progress)
    bar.update(0, " (preparing)", force=True)
    for case in cases:
        _setup(case, free, simplify, buckets)
    groups: dict = {}
    for i, case in enumerate(cases):
        if case.error is not None:
            case.result = _setup_failure(case, free, options)
        else:
            groups.setdefault(_bucket_key(case.problem), []).append(i)
    done = sum(c.result is not None for c in cases)
    bar.update(done, force=True)
    try:
        for members in groups.values():
            batch = [cases[i] for i in members]
            _solve_cases(opt, batch, noise, max_steps, options, devices, compact,
                         lambda n, before=done: bar.update(before + n))
            done += len(members)
            bar.update(done, force=True)
    except KeyboardInterrupt:
        for case in cases:
            if case.result is None:
                case.error = "interrupted before its fit started"
                case.result = dataclasses.replace(_setup_failure(case, free, options), status="interrupted",
                                                  message=case.error)
    finally:
        bar.close()
    return [c.result for c in cases]


_RESULT_TREE = jax.tree.structure(optx.RESULTS.successful)
_DIVERGED = (optx.RESULTS.nonfinite, optx.RESULTS.nonlinear_divergence)


class _Rows:
    """The host side of a batch: per problem, what `fit`'s loop keeps in its locals, and
    its loop's rules, row by row."""

    def __init__(self, loss0: np.ndarray, u0: np.ndarray, n_res: np.ndarray, max_steps: int):
        n = len(loss0)
        self.max_steps = max_steps
        self.loss0 = np.asarray(loss0, np.float64)
        self.best_u, self.best_loss = np.array(u0), self.loss0.copy()
        self.steps = np.zeros(n, int)
        self.rejected = np.zeros(n, int)
        self.status = ["max_steps"] * n
        self.message = [f"stopped after {max_steps} steps without converging"] * n
        # As `fit`: the sum of squares float rounding of the colours alone leaves.
        self.floor = np.asarray(n_res, np.float64) * (16 * float(jnp.finfo(u0.dtype).eps)) ** 2

    def advance(self, i: int, new_u, done, result, succeeded, loss, kept) -> bool:
        """Problem i's step, taken as `fit`'s loop takes it; True when the problem stops."""
        self.steps[i] += 1
        loss, succeeded = float(loss), bool(succeeded)
        self.rejected[i] = self.rejected[i] + 1 if bool(kept) else 0
        if self.rejected[i] >= 2 and self.best_loss[i] <= self.floor[i] and succeeded:
            self.status[i] = "converged"
            self.message[i] = "converged (to float rounding: further steps are rejected)"
            return True
        if np.isfinite(loss) and loss <= self.best_loss[i]:
            self.best_u[i], self.best_loss[i] = new_u, loss
        if not succeeded:
            code = jax.tree.unflatten(_RESULT_TREE, [np.asarray(result)])
            self.status[i] = "diverged" if code in _DIVERGED else "failed"
            self.message[i] = optx.RESULTS[code] or "solver error"
            return True
        if bool(done):
            self.status[i], self.message[i] = "converged", "converged"
            return True
        return self.steps[i] >= self.max_steps

    def interrupt(self, i: int) -> None:
        self.status[i], self.message[i] = "interrupted", f"interrupted after {self.steps[i]} steps"

    def finish(self) -> None:
        """`fit`'s last rule: a best loss not below the start is divergence."""
        for i, (best, start) in enumerate(zip(self.best_loss, self.loss0)):
            if not np.isfinite(best) or best > start * (1 + 1e-6):
                self.status[i], self.message[i] = "diverged", "the loss never went below its starting value"


@dataclasses.dataclass
class _Outcome:
    """One row's solve: `fit`'s loop state at its end, and its values in scene units."""

    status: str
    message: str
    steps: int
    loss0: float
    best_loss: float
    values: list
    seconds: float
    compile_seconds: float
    trace_seconds: float


def _solve(opt, problems: list, u0: np.ndarray | None, *, shared: bool, max_steps: int, devices: list,
           compact: bool, on_stop=None) -> list[_Outcome]:
    """Run `fit`'s solver loop for every row of a batch at once.

    problems: the batch's problems (equal structure and shapes), one per row; or, with
        `shared`, one problem that every row fits (from its own start).
    u0: (rows, p) starts in the unconstrained parameterisation, or None for each
        problem's own initial guess (not with `shared`).
    on_stop: called with the number of rows stopped so far, after each step.

    Returns one `_Outcome` per row; a KeyboardInterrupt marks the rows still running
    "interrupted", and is raised again once their outcomes are made (in `interrupted`
    of the exception's args, the outcomes).
    """
    parts = _Parts()
    mesh = _mesh(devices)
    n_dev = len(devices)
    n = len(u0) if shared else len(problems)
    rows = _batch_size(n, n_dev)
    # Padding rows repeat row 0 and never run: their values are never read.
    owner = np.concatenate([np.arange(n), np.zeros(rows - n, int)])
    if shared:
        arrays, static = eqx.partition(problems[0], eqx.is_array)
        arrays = _put(arrays, mesh, sharded=False)
    else:
        arrays, static = _stack(problems, owner)
        arrays = _put(arrays, mesh)
    if u0 is None:
        u0 = np.asarray(_call("fit-many-initial", mesh, _initial_program, static, mesh, False, arrays)[0])[:n]
    u = _put(np.asarray(u0)[owner], mesh)
    loss0, *state = _call("fit-many-init", mesh, _init_program, opt, static, mesh, shared, arrays, u)
    n_res = [max(p.n_pixels * 3, 1) for p in problems]
    host = _Rows(np.asarray(loss0)[:n], np.asarray(u0), n_res if not shared else n_res * n, max_steps)
    active = np.zeros(rows, bool)
    active[:n] = True
    interrupted = None
    try:
        while active.any():
            new_u, done, result, succeeded, loss, kept, *state = _call(
                "fit-many-step", mesh, _step_program, opt, static, mesh, shared, arrays, u, tuple(state), active)
            u = new_u
            h = jax.device_get((new_u, done, result, succeeded, loss, kept))
            for r in np.flatnonzero(active):
                if host.advance(owner[r], *(x[r] for x in h)):
                    active[r] = False
            if on_stop is not None:
                on_stop(n - int(active.sum()))
            if compact and rows >= COMPACT_MIN_ROWS and active.any() and _batch_size(int(active.sum()), n_dev) <= rows // 2:
                arrays, u, state, owner, active = _compacted(arrays, u, state, owner, active, mesh, n_dev, shared)
                rows = len(owner)
    except KeyboardInterrupt as e:
        interrupted = e
        for r in np.flatnonzero(active):
            host.interrupt(owner[r])
    host.finish()
    solve = parts.lap()
    values = _natural_values(static.params, host.best_u)
    share = 1.0 / n
    out = [_Outcome(host.status[i], host.message[i], int(host.steps[i]), float(host.loss0[i]),
                    float(host.best_loss[i]), [v[i] for v in values], solve * share,
                    parts.compile * share, parts.trace * share) for i in range(n)]
    if interrupted is not None:
        raise KeyboardInterrupt(out)
    return out


def _compacted(arrays, u, state, owner, active, mesh, n_dev, shared):
    """The running rows alone, in a batch of the smaller size they fit (padded with
    stopped copies of the first)."""
    keep = np.flatnonzero(active)
    rows = _batch_size(len(keep), n_dev)
    index = np.concatenate([keep, np.full(rows - len(keep), keep[0])])
    if not shared:
        arrays = _take(arrays, index, mesh)
    u = _take(u, index, mesh)
    state = _take(list(state), index, mesh)
    new_active = np.zeros(rows, bool)
    new_active[:len(keep)] = True
    return arrays, u, state, owner[index], new_active


def _natural_program(shell, u):
    return tuple(jax.vmap(lambda u: tuple(shell.natural(u)))(u))


def _natural_values(params, u: np.ndarray) -> list[np.ndarray]:
    """Unconstrained rows (n, p) -> per parameter (n, k) values in scene units, as
    `Problem.natural` (elementwise: the same numbers as one row at a time)."""
    rows = _ladder(len(u))
    padded = np.concatenate([u, np.repeat(u[:1], rows - len(u), axis=0)])
    return [np.asarray(v)[:len(u)] for v in kept_call("fit-many-natural", _natural_program,
                                                      Problem([], params), jax.device_put(padded))]


def _report(problem: Problem, fitted_scenes: list, outcome: _Outcome, noise, setup_seconds: float,
            options: dict) -> FitResult:
    """The `FitResult` `fit` builds after its loop, for one solved problem."""
    parts = _Parts()
    values = outcome.values
    n_res = max(problem.n_pixels * 3, 1)
    report = identifiability(problem, values, outcome.best_loss, n_res, noise)
    rmse = float(np.sqrt(outcome.best_loss / n_res))
    warnings = _warnings(problem, values, rmse, max(noise or 0.0, NOISE_FLOOR))
    fitted = [problem.scene_with(s, values) for s in fitted_scenes]
    report_seconds = parts.lap()
    return FitResult(
        status=outcome.status, message=outcome.message, steps=outcome.steps, seconds=outcome.seconds,
        compile_seconds=outcome.compile_seconds + parts.compile, trace_seconds=outcome.trace_seconds + parts.trace,
        rmse=rmse, n_residuals=n_res, initial_rmse=float(np.sqrt(outcome.loss0 / n_res)),
        params=_named(problem, values), stderr=report["stderr"], singular_values=report["singular_values"],
        unidentified=report["unidentified"], warnings=warnings, scenes=fitted, setup_seconds=setup_seconds,
        report_seconds=report_seconds, free=[p.name for p in problem.params], **options)


def _solve_cases(opt, batch: list[_Case], noise, max_steps, options, devices, compact, on_stop) -> None:
    """Solve one bucket's problems together and set each case's result."""
    try:
        outcomes = _solve(opt, [c.problem for c in batch], None, shared=False, max_steps=max_steps,
                          devices=devices, compact=compact, on_stop=on_stop)
        interrupted = None
    except KeyboardInterrupt as e:
        if not (e.args and isinstance(e.args[0], list)):
            raise
        outcomes, interrupted = e.args[0], e
    for case, outcome in zip(batch, outcomes):
        case.result = _report(case.problem, case.fitted_scenes, outcome, noise, case.setup_seconds, options)
    if interrupted is not None:
        raise KeyboardInterrupt()



# ----------------------------------------------------------------------------- multi-start

# Relative agreement (|a - b| <= AGREE * max(|b|, 0.05), every component) under which
# two starts count as having reached the same minimum: a basin test, not a precision one
# (converged LM runs from different starts differ by ~rtol; other minima by far more).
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


@dataclasses.dataclass
class MultiStartResult(FitResult):
    """A `FitResult` of the best of several starts, with what the other starts found.

    starts: how many starts ran.
    starts_agreeing: how many reached the best one's values (each component within
        AGREE relative, see `fit_multistart`), the best included.
    start_rmse: each start's final RMSE (NaN where it diverged or failed), in start order
        (start 0 is the scenes' own guess).
    start_status: each start's status.
    best_start: which start is the result.
    """

    starts: int = 1
    starts_agreeing: int | None = None
    start_rmse: list = dataclasses.field(default_factory=list)
    start_status: list = dataclasses.field(default_factory=list)
    best_start: int = 0


def _agrees(a: list, b: list, rtol: float) -> bool:
    return all(np.all(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))
                      <= rtol * np.maximum(np.abs(np.asarray(y, np.float64)), 0.05)) for x, y in zip(a, b))


def fit_multistart(scenes, targets, free, starts: int = 8, seed: int = 0, *, masks=None, weights=None,
                   solver: str = "lm", max_steps: int = 100, rtol: float = 1e-4, atol: float = 1e-6,
                   learning_rate: float = 0.02, noise: float | None = None, simplify: bool = True,
                   buckets: bool = True, devices=None, compact: bool = True, agree: float = AGREE
                   ) -> MultiStartResult:
    """Fit one problem from `starts` spread initial guesses, run as one batch; the best.

    Args:
        scenes, targets, free, masks, weights: one problem, as `fit` takes it.
        starts: how many starts (>= 1): the scenes' own guess and starts - 1 points of a
            Latin hypercube (seeded by `seed`) over each free value's plausible range
            (see `spread_starts`), in the solver's unconstrained parameterisation.
        agree: relative tolerance under which two starts count as one minimum.
        The rest as `fit` (and `fit_many` for devices, compact).

    Returns:
        `MultiStartResult`: the start of lowest final loss among those that neither
        diverged nor failed (if all did, start 0), reported as `fit` reports a fit
        (identifiability and warnings at its values), with how many starts reached it.
        When starts > 1 and only the best start itself reached its values, a warning
        says so (and `ok` is False): the minimum's basin is small, and a lower one may
        lie where no start went. `steps` is the best start's; `seconds`,
        `compile_seconds`, `trace_seconds` are the whole batch's.

    Raises:
        FitError: on inputs `fit` refuses (the problem's setup), or starts < 1.
    """
    noise = check_noise(noise)
    if int(starts) != starts or starts < 1:
        raise FitError(f"starts: expected a whole number >= 1, got {starts!r}")
    starts = int(starts)
    opt = make_solver(solver, rtol, atol, learning_rate)
    (case,) = _cases([scenes], [targets], None if masks is None else [masks],
                     None if weights is None else [weights])
    parts = _Parts()
    problem, fitted_scenes = _problem(case.scenes, case.targets, free, case.masks, case.weights, simplify, buckets)
    u0 = spread_starts(problem, starts, seed)
    setup_seconds = parts.lap()
    devices = list(jax.local_devices() if devices is None else devices)
    outcomes = _solve(opt, [problem], u0, shared=True, max_steps=max_steps, devices=devices, compact=compact)
    usable = [i for i, o in enumerate(outcomes) if o.status not in ("diverged", "failed")
              and np.isfinite(o.best_loss)]
    best = min(usable, key=lambda i: outcomes[i].best_loss) if usable else 0
    agreeing = sum(_agrees(outcomes[i].values, outcomes[best].values, agree) for i in usable) if usable else 0
    total = dataclasses.replace(outcomes[best], seconds=sum(o.seconds for o in outcomes),
                                compile_seconds=sum(o.compile_seconds for o in outcomes),
                                trace_seconds=sum(o.trace_seconds for o in outcomes))
    options = {"solver": solver, "noise": noise, "max_steps": max_steps}
    result = _report(problem, fitted_scenes, total, noise, setup_seconds + parts.lap(), options)
    n_res = max(problem.n_pixels * 3, 1)
    result = MultiStartResult(**{f.name: getattr(result, f.name) for f in dataclasses.fields(FitResult)},
                              starts=starts, starts_agreeing=agreeing, best_start=best,
                              start_rmse=[float(np.sqrt(o.best_loss / n_res)) if i in usable else math.nan
                                          for i, o in enumerate(outcomes)],
                              start_status=[o.status for o in outcomes])
    if starts > 1:
        result.message += f" (start {best} of {starts}, its values reached by {agreeing})"
        if agreeing <= 1 and usable:
            result.warnings.append(
                f"the best fit was reached by 1 of {starts} starts: its basin is small, and a lower minimum may "
                "lie where no start went (try more starts, or a better initial guess)")
    return result
