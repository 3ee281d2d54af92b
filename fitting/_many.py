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

import jaxphong as jp

from ._fit import (
    NOISE_FLOOR,
    STALLED,
    FitError,
    FitResult,
    Problem,
    _assemble,
    _init_parts,
    _initial,
    _natural,
    _Parts,
    _problem,
    _result,
    _run,
    _step_parts,
    DEFAULT_MAX_STEPS,
    check_max_steps,
    check_noise,
    check_starts,
    identifiability,
    make_solver,
    stalled,
    step_limit,
)
from ._interrupts import keep
from ._kept import kept_call
from ._params import (
    MAX_SHININESS,
    ParameterError,
    resolve,
    split_names,
    to_unconstrained,
)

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


def _one_step(solver, static, arrays, u, state):
    problem = eqx.combine(arrays, static)
    return _step_parts(solver, problem, u, tuple(state))


def _one_initial(static, arrays):
    return eqx.combine(arrays, static).initial()


def _init_program(solver, static, shared, arrays, u):
    body = jax.vmap(lambda a, u: _one_init(solver, static, a, u), in_axes=(None if shared else 0, 0))
    return tuple(body(arrays, u))


def _step_program(solver, static, shared, arrays, u, state, active):
    step = jax.vmap(lambda a, u, s: _one_step(solver, static, a, u, s), in_axes=(None if shared else 0, 0, 0))
    new_u, done, result, succeeded, loss, kept, *new_state = step(arrays, u, tuple(state))

    # A problem that has stopped keeps its u and state: its later rows are ignored, and a
    # frozen row cannot drift into non-finite values. The selection reads and writes the
    # whole state (~0.8 MB a row at 128x128), a fifth of a step's cost on a CPU, so it
    # runs only once some row has stopped.
    def frozen():
        keep = lambda n, o: jnp.where(active.reshape(active.shape + (1,) * (n.ndim - 1)), n, o)
        return (keep(new_u, u), *[keep(n, o) for n, o in zip(new_state, state)])

    new_u, *new_state = jax.lax.cond(jnp.all(active), lambda: (new_u, *new_state), frozen)
    return (new_u, done, result, succeeded, loss, kept, *new_state)


def _initial_program(static, arrays):
    return (jax.vmap(lambda a: _one_initial(static, a))(arrays),)


_PER_DEVICE = {}


def _call(name, n_devices, program, *args):
    """`program(*args)` compiled: on one device kept on disk (`jaxphong._kept`: a new
    process skips tracing); split over several a plain compiled call (placed where its
    inputs are: one compilation per device)."""
    if n_devices == 1:
        return kept_call(name, program, *args)
    if name not in _PER_DEVICE:
        _PER_DEVICE[name] = jp.filter_jit(program)
    return _PER_DEVICE[name](*args)


def _split(tree, devices: list, shared: bool = False) -> list:
    """A batch's arrays as one part per device: its rows cut into len(devices) equal runs
    (or, `shared`, the whole tree on each), each placed on its device; on one device the
    whole batch on the default device.

    Rows never interact, so each device steps its own part with the same program, the
    devices exchange nothing, and dispatch being asynchronous they run at once. (One
    program partitioned by the compiler, jit over a `NamedSharding` of a 1-D mesh, gives
    the same values but deadlocks on CPU devices that outnumber the cores: each device's
    partition runs on a thread of XLA's intra-op pool, and jaxlib's batched LAPACK
    kernels (the QR of `TallQR`'s blocks) hand their work to that same pool and block
    until it is done, so with every thread held by a waiting partition nothing runs. Seen
    with 2 forced devices on 2 cores, 128x128, 4 problems a device; gdb shows the threads
    in `jax::ParallelBatchMap` waiting on a `BlockingCounter`.)
    """
    if len(devices) == 1:
        return [jax.device_put(tree)]
    if shared:
        return [jax.device_put(tree, d) for d in devices]
    host = jax.device_get(tree)
    rows = len(jax.tree.leaves(host)[0]) // len(devices)
    return [jax.device_put(jax.tree.map(lambda x: x[k * rows:(k + 1) * rows], host), d)
            for k, d in enumerate(devices)]


def _gather(parts: list):
    """The parts of `_split` (or outputs per device) as one host tree, rows in order."""
    return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *jax.device_get(parts))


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


def _stack(problems: Sequence[Problem], rows: Sequence[int]):
    """(the batch's arrays: each leaf (len(rows), ...) with row k from problems[rows[k]],
    the static part they share)."""
    parts = [eqx.partition(p, eqx.is_array) for p in problems]
    static = parts[0][1]
    arrays = jax.tree.map(lambda *xs: np.stack([np.asarray(xs[r]) for r in rows]), *[a for a, _ in parts])
    return arrays, static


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
    prepared: object = None  # targets from files (`fitting._photo.prepare`): their noise, how read


def _case_options(case: _Case, options: dict) -> dict:
    """`options` for one case: a stated noise, else its files' own."""
    if case.prepared is None or options["noise"] is not None:
        return options
    return {**options, "noise": case.prepared.noise}


def _finish(case: _Case) -> None:
    if case.prepared is not None and case.result is not None:
        from ._photo import finish
        case.result = finish(case.result, case.prepared, case.weights)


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
        from ._photo import prepare
        prepared = prepare(s_list, t_list, "auto", m_list, None)  # `TargetImage`s: linear, and their noise
        out.append(_Case(s_list, t_list if prepared is None else prepared.targets,
                         m_list if prepared is None else prepared.masks, w_list, prepared=prepared))
    return out


def _setup(case: _Case, free, simplify: bool, buckets: bool, shared: dict) -> None:
    """Prepare one problem (its visibility, its pixels; `shared` across the problems of a
    call, so that problems of one mesh and camera rasterise once); a FitError or
    ParameterError is kept as the problem's failure rather than raised."""
    parts = _Parts()
    try:
        if len(case.scenes) != len(case.targets):
            raise FitError(f"{len(case.scenes)} scenes but {len(case.targets)} targets")
        case.problem, case.fitted_scenes = _problem(case.scenes, case.targets, free, case.masks, case.weights,
                                                    simplify, buckets, shared)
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
    return FitResult(status="failed", message=f"setup failed: {case.error}", setup_error=str(case.error),
                     steps=0, seconds=0.0,
                     compile_seconds=0.0, rmse=math.nan, n_residuals=0, initial_rmse=math.nan, params={},
                     stderr={}, singular_values=[], unidentified=[], warnings=[], scenes=list(case.scenes),
                     setup_seconds=case.setup_seconds, free=_free_names(free, case.scenes[0]), **options)


BATCH_MODES = ("auto", "vmap", "loop")


def _batch_mode(batch: str, devices: list) -> str:
    """"vmap" or "loop" for `batch` (see `fit_many`); FitError for another name."""
    if batch not in BATCH_MODES:
        raise FitError(f"batch: expected one of {list(BATCH_MODES)}, got {batch!r}")
    if batch == "auto":
        return "loop" if all(d.platform == "cpu" for d in devices) else "vmap"
    return batch


def fit_many(scenes, targets, free, *, masks=None, weights=None, solver: str = "lm", max_steps: int | None = None,
             rtol: float = 1e-4, atol: float = 1e-6, learning_rate: float = 0.02, noise: float | None = None,
             simplify: bool = True, buckets: bool = True, progress: bool | None = None,
             devices=None, compact: bool = True, batch: str = "auto") -> list[FitResult]:
    """Fit B independent problems together; what `fit` reports for each, in order.

    Args:
        scenes: B entries, each a `Scene` or a list of scenes (one per target of that
            problem); each problem's own initial guess.
        targets: B entries, each an (H, W, 3|4) array in [0, 1] (one target) or a list of
            them (one per scene of the problem).
        free: the free-parameter names, shared by all problems ("kd,ks,shininess", ...;
            not "auto": select a model per problem with `fit`).
        masks: optional (default None): B entries, each None, an (H, W) boolean array or
            a list of them (one per target of that problem).
        weights: optional (default None): B entries, as `masks`, of per-pixel weights.
        solver, max_steps, rtol, atol, learning_rate, noise, simplify, buckets: as `fit`.
        progress: a line on stderr with problems done / total and an ETA; default on
            when stderr is a terminal.
        devices: with batch "vmap", the devices to split each batch over (default
            `jax.local_devices()`; one device runs unsplit).
        compact: with batch "vmap", move the problems still running into a batch of
            half the size (or less) once they fit in it, from batches of
            COMPACT_MIN_ROWS rows or more (each batch size compiles its own step once);
            False keeps the first batch to the end, stopped problems frozen in it.
        batch: how the problems run (see `BATCH_MODES`). "vmap": each shape bucket's
            problems as one batch, every solver step one call for all of them (vmapped,
            split over `devices`). "loop": one problem after another through `fit`'s own
            single-problem programs on the default device (each result exactly `fit`'s).
            "auto" (default): "loop" on a CPU, where a vmapped step was measured to cost
            each row about 1.5-2x an unbatched step (the solver's branches, run as
            selects under vmap, do both sides' work), so a batch only adds work; "vmap"
            on other platforms, where one problem leaves most of an accelerator idle and
            a batch fills it (an expectation, not measured here).

    Returns:
        One `FitResult` per problem, in order, each as `fit` gives for that problem alone
        (values, status, message, steps, stderr, unidentified, warnings; with "vmap" to
        float rounding: batched arithmetic may round differently). With "vmap" timings
        are shares: `seconds`, `compile_seconds` and `trace_seconds` are the problem's
        share of its batch's (the batch's time over its problems). A problem whose setup fails (an
        empty mask, a target of the wrong size, a scene without a named parameter) does
        not stop the rest: its result has status "failed" and the reason in `message`
        ("setup failed: ..."), no values, and `ok` False. Arguments shared by all
        problems that are wrong (a solver name, the noise level, max_steps, B scenes and
        B' targets) raise FitError at once, and a `free` with an empty name ("kd,")
        ParameterError.

    Raises:
        FitError: on wrong shared arguments (see above).
        ParameterError: on an empty name in `free`.

    A KeyboardInterrupt ends the call early: problems in flight get status "interrupted"
    and their best values so far, problems not yet started status "interrupted" and no
    values; nothing is lost of those already done.

    Problems whose scenes have the same mesh, camera and image size (by value) are
    rasterised once, and those that also fit the same pixels share their surface: 16
    targets of one scene at 128x128 set up in 3 ms a problem instead of 16 ms (a fit's
    own setup, on a loaded machine), and the call ran 1.05-1.1x a loop of `fit`
    (`python -m benchmarks.fit_many_throughput --batches 16,32`).

    Calls on chunks of a longer list (32 problems at a time, say) reuse the compiled
    programs: batch sizes are rounded up to a small ladder (1, 2, 3, 4, 6, 8, 12, 16, 24,
    32, ...) with padding rows that never count.
    """
    noise = check_noise(noise)
    if isinstance(free, str) and free.strip() == "auto":
        raise FitError("free='auto' selects a model per problem; fit_many fits one model: name the free "
                       "parameters, or call fit(..., free='auto') per problem")
    make_solver(solver, rtol, atol, learning_rate)  # a wrong name fails before any setup
    max_steps = check_max_steps(max_steps)
    split_names(free)  # the names' spelling is shared: a stray comma fails every problem
    cases = _cases(list(scenes), list(targets), masks, weights)
    devices = list(jax.local_devices() if devices is None else devices)
    batch = _batch_mode(batch, devices)
    # (a problem whose setup fails records the limit asked for, or the default)
    options = {"solver": solver, "noise": noise, "max_steps": max_steps or DEFAULT_MAX_STEPS}
    bar = _Progress(len(cases), progress)
    bar.update(0, " (preparing)", force=True)
    shared: dict = {}  # visibility and surfaces, by mesh, camera and pixels (`_make_target`)
    for case in cases:
        _setup(case, free, simplify, buckets, shared)
    del shared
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
            group = [cases[i] for i in members]
            solve = _solve_cases if batch == "vmap" else _loop_cases
            # The group's problems share their parameters' structure, so their solver
            # and step limit.
            opt = make_solver(solver, rtol, atol, learning_rate, group[0].problem.params)
            limit = step_limit(max_steps, np.size(_initial(group[0].problem)))
            solve(opt, group, noise, limit, {**options, "max_steps": limit}, devices, compact,
                  lambda n, before=done: bar.update(before + n))
            done += len(members)
            bar.update(done, force=True)
    except KeyboardInterrupt as e:
        keep(e)  # (see `fitting._interrupts.keep`)
        for case in cases:
            if case.result is None:
                case.error = "interrupted before its fit started"
                # (Not a setup failure: its inputs are fine, it was never started.)
                case.result = dataclasses.replace(_setup_failure(case, free, options), status="interrupted",
                                                  message=case.error, setup_error=None)
    finally:
        bar.close()
    return [c.result for c in cases]


_RESULT_TREE = jax.tree.structure(optx.RESULTS.successful)
_DIVERGED = (optx.RESULTS.nonfinite, optx.RESULTS.nonlinear_divergence)


class _Rows:
    """The host side of a batch: per problem, what `fit`'s loop keeps in its locals, and
    its loop's rules, row by row."""

    def __init__(self, loss0: np.ndarray, u0: np.ndarray, n_res: np.ndarray, max_steps: int,
                 noise: float | None | bool = None):
        """noise: the stated level for the stall rule (as `fit`'s), False for none."""
        n = len(loss0)
        self.history = None if noise is False else [[float(x)] for x in np.asarray(loss0, np.float64)]
        self.level = max(noise or 0.0, NOISE_FLOOR)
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
        if self.history is not None:
            self.history[i].append(float(self.best_loss[i]))
            if stalled(self.history[i], self.level):
                self.status[i], self.message[i] = "converged", STALLED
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
           compact: bool, on_stop=None, noise: float | None = None) -> list[_Outcome]:
    """Run `fit`'s solver loop for every row of a batch at once.

    problems: the batch's problems (equal structure and shapes), one per row; or, with
        `shared`, one problem that every row fits (from its own start).
    u0: (rows, p) starts in the unconstrained parameterisation, or None for each
        problem's own initial guess (not with `shared`).
    on_stop: called with the number of rows stopped so far, after each step.
    noise: the images' stated level, for `fit`'s stall rule.

    Returns one `_Outcome` per row; a KeyboardInterrupt marks the rows still running
    "interrupted", and is raised again once their outcomes are made (in `interrupted`
    of the exception's args, the outcomes).
    """
    parts = _Parts()
    n_dev = len(devices)
    n = len(u0) if shared else len(problems)
    rows = _batch_size(n, n_dev)
    # Padding rows repeat row 0 and never count: their values are never read.
    owner = np.concatenate([np.arange(n), np.zeros(rows - n, int)])
    if shared:
        arrays, static = eqx.partition(problems[0], eqx.is_array)
    else:
        arrays, static = _stack(problems, owner)
    arrays = _split(arrays, devices, shared)
    if u0 is None:
        u0 = _gather([_call("fit-many-initial", n_dev, _initial_program, static, a)[0] for a in arrays])[:n]
    u = _split(np.asarray(u0)[owner], devices)
    outs = [_call("fit-many-init", n_dev, _init_program, opt, static, shared, a, x) for a, x in zip(arrays, u)]
    loss0 = _gather([o[0] for o in outs])
    state = [tuple(o[1:]) for o in outs]
    n_res = [p.n_residuals for p in problems]
    host = _Rows(loss0[:n], np.asarray(u0), n_res if not shared else n_res * n, max_steps,
                 noise if isinstance(opt, optx.AbstractGaussNewton) else False)
    active = np.zeros(rows, bool)
    active[:n] = True
    real = active.copy()
    interrupted = None
    try:
        while active.any():
            # Padding rows (copies of row 0, never read) step along with row 0, so that
            # the program freezes rows only once a real one has stopped.
            stepping = _split(active | (~real & active[0]), devices)
            # One call per device, each dispatched before any result is read.
            outs = [_call("fit-many-step", n_dev, _step_program, opt, static, shared, a, x, st, act)
                    for a, x, st, act in zip(arrays, u, state, stepping)]
            u, state = [o[0] for o in outs], [tuple(o[6:]) for o in outs]
            h = _gather([o[:6] for o in outs])
            for r in np.flatnonzero(active):
                if host.advance(owner[r], *(x[r] for x in h)):
                    active[r] = False
            if on_stop is not None:
                on_stop(n - int(active.sum()))
            if compact and rows >= COMPACT_MIN_ROWS and active.any() and _batch_size(int(active.sum()), n_dev) <= rows // 2:
                arrays, u, state, owner, active = _compacted(arrays, u, state, owner, active, devices, shared)
                rows, real = len(owner), active.copy()
    except KeyboardInterrupt as e:
        interrupted = e
        keep(e)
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


def _compacted(arrays, u, state, owner, active, devices, shared):
    """The running rows alone, in a batch of the smaller size they fit (padded with
    stopped copies of the first), split over the devices again."""
    keep = np.flatnonzero(active)
    rows = _batch_size(len(keep), len(devices))
    index = np.concatenate([keep, np.full(rows - len(keep), keep[0])])
    take = lambda parts: _split(jax.tree.map(lambda x: x[index], _gather(parts)), devices)
    if not shared:
        arrays = take(arrays)
    u, state = take(u), [tuple(s) for s in take([list(s) for s in state])]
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
    n_res = problem.n_residuals
    report = identifiability(problem, outcome.values, outcome.best_loss, n_res, noise)
    return _assemble(problem, fitted_scenes, outcome.values, report, parts, best_loss=outcome.best_loss,
                     loss0=outcome.loss0, compile_before=outcome.compile_seconds,
                     trace_before=outcome.trace_seconds, status=outcome.status, message=outcome.message,
                     steps=outcome.steps, seconds=outcome.seconds, setup_seconds=setup_seconds, **options)


def _solve_cases(opt, batch: list[_Case], noise, max_steps, options, devices, compact, on_stop) -> None:
    """Solve one bucket's problems together and set each case's result."""
    try:
        outcomes = _solve(opt, [c.problem for c in batch], None, shared=False, max_steps=max_steps,
                          devices=devices, compact=compact, on_stop=on_stop, noise=noise)
        interrupted = None
    except KeyboardInterrupt as e:
        if not (e.args and isinstance(e.args[0], list)):
            raise
        outcomes, interrupted = e.args[0], e
    for case, outcome in zip(batch, outcomes):
        more = _case_options(case, options)
        case.result = _report(case.problem, case.fitted_scenes, outcome, more["noise"], case.setup_seconds, more)
        _finish(case)
    if interrupted is not None:
        raise KeyboardInterrupt()



def _loop_cases(opt, group: list[_Case], noise, max_steps, options, devices, compact, on_stop) -> None:
    """Solve one bucket's problems one after another as `fit` does (its programs, its
    report) and set each case's result; on a KeyboardInterrupt the problem in flight
    keeps its best values so far (status "interrupted") and the interrupt goes on."""
    del devices, compact
    for k, case in enumerate(group):
        parts = _Parts()
        u0 = _initial(case.problem)
        run = _run(opt, case.problem, u0, max_steps, parts, noise=noise)
        case.result = _result(opt, case.problem, case.fitted_scenes, run, parts,
                              case.setup_seconds + parts.lap(), **_case_options(case, options))
        _finish(case)
        on_stop(k + 1)
        if run.interrupted:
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
    make_solver(solver, rtol, atol, learning_rate)  # a wrong name fails before any setup
    (case,) = _cases([scenes], [targets], None if masks is None else [masks],
                     None if weights is None else [weights])
    devices = list(jax.local_devices() if devices is None else devices)
    batch = _batch_mode(batch, devices)
    parts = _Parts()
    problem, fitted_scenes = _problem(case.scenes, case.targets, free, case.masks, case.weights, simplify, buckets)
    opt = make_solver(solver, rtol, atol, learning_rate, problem.params)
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
