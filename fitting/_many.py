"""Many independent fits at once (`fit_many`): batched (`jax.vmap`, `fitting._batch`) and
sharded over the local devices, or one after another.

`fit_many` solves B problems (each one or more targets of its own scenes, the same free
parameter names) as few programs: problems whose prepared `Problem` pytrees have the same
structure and array shapes (the shape buckets of `make_target`: other meshes, cameras and
materials land in one) are stacked along a leading batch axis, and each solver step runs
for the whole batch in one call. Each result is what `fit` reports for that problem alone.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import jax
import numpy as np

import jaxphong as jp

from ._batch import _bucket_key, _Outcome, _solve
from ._checks import FitError, check_max_steps, check_noise
from ._fit import _problem
from ._solvers import describe_solver
from ._interrupts import keep
from ._loop import DEFAULT_MAX_STEPS, _Parts, _run, step_limit
from ._params import ParameterError, resolve, split_names
from ._problem import Problem, _initial
from ._report import FitResult, _assemble, _result, identifiability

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
    targets of one scene at 128x128 set up in 3 ms a problem against 16 ms for a fit's
    own setup (on a loaded machine), and the call runs in 1.05-1.1x a loop of `fit`'s time
    (`python -m benchmarks.fit_many_throughput --batches 16,32`).

    Calls on chunks of a longer list (32 problems at a time, say) reuse the compiled
    programs: batch sizes are rounded up to a small ladder (1, 2, 3, 4, 6, 8, 12, 16, 24,
    32, ...) with padding rows that never count.
    """
    noise = check_noise(noise)
    if isinstance(free, str) and free.strip() == "auto":
        raise FitError("free='auto' selects a model per problem; fit_many fits one model: name the free "
                       "parameters, or call fit(..., free='auto') per problem")
    describe_solver(solver, rtol, atol, learning_rate)  # a wrong name fails before any setup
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
            opt = describe_solver(solver, rtol, atol, learning_rate, group[0].problem.params)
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
