"""The solver loop of every fit: the solver's init and step as kept programs, the one host
loop (`solve_loop`) that `fit`, `fit_many` and `fit_multistart` run, its stopping rules
per problem (`Track`: step limit, rounding floor, the solver's own stop, stall,
divergence), and the clock that tells the loop's time from tracing and compilation.

How a step is taken is the loop's one parameter: one problem's programs (`_One`, here),
or a vmapped batch of problems (`fitting._batch`)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._kept import kept_call
from ._checks import NOISE_FLOOR
from ._interrupts import keep, raise_if_lost
from ._problem import Problem, _named, _natural
from ._solvers import Solver

# A least-squares fit whose sum of squares fell, over its last STALL_STEPS steps, by less
# than the noise variance (chi^2 by less than 1) has stalled, and stops, converged on what
# the images determine: what its steps still change are values along directions the
# images hardly see (the specular colour and shininess of a material whose highlight is
# not seen, a shininess creeping to a bound). The noise variance, not a fraction of the
# misfit: a fall of chi^2 by D over the window leaves values in a slowly converging
# direction some sqrt(D) standard errors from the minimum (0.1% of the Cornell box's
# misfit at 256x256, 61 noise variances, stopped its back wall's diffuse colour 8.6
# standard errors off). A noise-free target's fit, far below the noise, must also fall
# by less than STALL_RTOL of itself, or lie within the noise variance altogether: until
# then its solver's own tolerances end it, as before.
STALL_STEPS = 10
STALL_RTOL = 1e-3


DEFAULT_MAX_STEPS = 100


def step_limit(max_steps: int | None, n_free: int) -> int:
    """The step limit of a fit of `n_free` free values: `max_steps` if given, else
    DEFAULT_MAX_STEPS or twice the number of free values, whichever is more. A
    Levenberg-Marquardt fit needs more steps the more unknowns trade against each other:
    every material of the Cornell box free (72 values) converges at step 103 at 256x256."""
    return max_steps if max_steps is not None else max(DEFAULT_MAX_STEPS, 2 * int(n_free))


def _init_state(solver, problem, u):
    fn = _solver_fn(solver, problem)
    value = fn(u, None)[0]  # the residual vector, or half its sum of squares (a minimiser)
    state = solver.init(fn, u, None, {}, jax.ShapeDtypeStruct(value.shape, value.dtype), None, frozenset())
    return state, (2 * value if value.ndim == 0 else jnp.sum(value * value))


def _init_parts(solver: Solver, problem, u):
    state, loss = _init_state(solver.build(), problem, u)
    return (loss, *jax.tree.leaves(eqx.filter(state, eqx.is_array)))


def _init(solver: Solver, problem, u):
    """The solver's state at `u` (its arrays, a tuple) and the sum of squared residuals
    there, in one program (kept: see `jaxphong.kept_call`)."""
    loss, *state = kept_call("fit-init", _init_parts, solver, problem, u)
    return tuple(state), loss


def _state(solver, problem, u, state_arrays):
    # The state travels between steps as its arrays alone (so that a kept program needs no
    # Python structure from the host); its structure comes from tracing init abstractly.
    template = eqx.filter_eval_shape(_init_state, solver, problem, u)[0]
    shapes, fixed = eqx.partition(template, lambda x: isinstance(x, jax.ShapeDtypeStruct))
    return eqx.combine(jax.tree.unflatten(jax.tree.structure(shapes), state_arrays), fixed)


def _step_parts(description: Solver, problem, u, state_arrays):
    import optimistix as optx

    solver = description.build()
    state = _state(solver, problem, u, state_arrays)
    fn = _solver_fn(solver, problem)
    new_u, new_state, _ = solver.step(fn, u, None, {}, state, frozenset())
    done, result = solver.terminate(fn, u, None, {}, new_state, frozenset())
    result = optx.RESULTS.where(jnp.all(jnp.isfinite(new_u)), result, optx.RESULTS.nonfinite)
    # The least-squares solvers hold the residual at the point they return (their last
    # accepted one); a minimiser's state has only the loss, so it is evaluated again.
    r = new_state.f_info.residual if isinstance(solver, optx.AbstractGaussNewton) else problem.residuals(new_u)
    # Whether the solver kept u (a rejected step) and whether it succeeded, computed here:
    # an eager comparison after the call would be one more dispatch (and in a new process
    # one more compiled program) per step.
    return (new_u, done, *jax.tree.leaves(result), result == optx.RESULTS.successful, jnp.sum(r * r),
            jnp.array_equal(new_u, u), *jax.tree.leaves(eqx.filter(new_state, eqx.is_array)))


def _failure(result) -> tuple[str, str]:
    """(status, message) of a step whose solver result `result` (optimistix's RESULTS as
    its integer) is not success: "diverged" for a non-finite point or a diverging solve,
    else "failed". (optimistix is imported here, when a step fails, not for every fit.)"""
    import optimistix as optx

    code = jax.tree.unflatten(jax.tree.structure(optx.RESULTS.successful), [np.asarray(result)])
    diverged = code in (optx.RESULTS.nonfinite, optx.RESULTS.nonlinear_divergence)
    return ("diverged" if diverged else "failed"), (optx.RESULTS[code] or "solver error")


def _step(solver: Solver, problem, u, state):
    """One solver step: (new u, new state, done, result, succeeded, loss, kept u); result
    is optimistix's RESULTS as its integer (`_failure` reads it)."""
    new_u, done, result, succeeded, loss, kept, *state = kept_call("fit-step", _step_parts, solver, problem,
                                                                   u, tuple(state))
    return new_u, tuple(state), done, result, succeeded, loss, kept


def _state_jacobian_parts(description: Solver, problem, u, state_arrays):
    # A least-squares solver's state holds the Jacobian in the unconstrained u at the point
    # it returned; in scene units its columns are divided by d value / d u (elementwise
    # transforms: a diagonal). Where that derivative is tiny the quotient is not to be
    # trusted, and the caller computes the Jacobian afresh.
    jac_u = _state(description.build(), problem, u, state_arrays).f_info.jac.as_matrix()
    flat = lambda v: jnp.concatenate([jnp.ravel(x) for x in problem.natural(v)])
    dvalue = jax.jacfwd(flat)(u)
    slope = jnp.diagonal(dvalue)
    usable = (jnp.all(dvalue == jnp.diag(slope)) & jnp.all(jnp.isfinite(slope))
              & jnp.all(jnp.abs(slope) >= 1e-20))
    return jac_u / jnp.where(usable, slope, 1), usable


def _state_jacobian(solver: Solver, problem, u, state):
    """d residuals / d parameters in scene units at `u`, the point `state` was returned
    with, from the Jacobian in the state; None where it cannot be used."""
    if not solver.least_squares:
        return None
    jac, usable = jax.device_get(kept_call("fit-state-jacobian", _state_jacobian_parts, solver, problem, u,
                                           tuple(state)))
    return jac if usable else None


class _CompileClock:
    """The spans of time JAX spends, in this process, tracing and lowering (`trace`) and
    compiling with XLA or loading from the persistent cache (`compile`), from its
    monitoring events (start and end of each).

    Spans nest (a jitted function traced inside another; a constant computed, so
    compiled, while tracing): `_Parts` counts the union of all spans, and of that the
    union of the compile spans as compilation, the rest as tracing.
    """

    _KINDS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
              "/jax/core/compile/jaxpr_to_mlir_module_duration": "trace",
              "/jax/core/compile/backend_compile_duration": "compile"}
    spans: list = []
    _listening = False

    @classmethod
    def _record(cls, event: str, start: float, end: float, **_) -> None:
        kind = cls._KINDS.get(event)
        if kind is not None:
            cls.spans.append((kind, start, end))

    @classmethod
    def start(cls) -> int:
        """Listen (on first use, not at import: importing changes nothing); the index of
        the next span."""
        if not cls._listening:
            jax.monitoring.register_event_time_span_listener(cls._record)
            cls._listening = True
        return len(cls.spans)


def _union(spans) -> float:
    total, reach = 0.0, -np.inf
    for start, end in sorted(spans):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


class _Parts:
    """Wall time of consecutive parts of a call, less the tracing and compilation in them
    (which are summed apart, in `trace` and `compile`)."""

    def __init__(self):
        self.first = _CompileClock.start()
        self.wall = time.perf_counter()
        self.trace = self.compile = 0.0

    def lap(self) -> float:
        now = time.perf_counter()
        spans = _CompileClock.spans[self.first:]
        busy = _union([(a, b) for _, a, b in spans])
        compiling = _union([(a, b) for kind, a, b in spans if kind == "compile"])
        self.compile += compiling
        self.trace += busy - compiling
        wall, self.wall, self.first = now - self.wall, now, len(_CompileClock.spans)
        return max(wall - busy, 0.0)


def _solver_fn(solver, problem):
    """The function an optimistix `solver` (built, in a trace) solves for: the residual
    vector, or half its sum of squares for a minimiser."""
    import optimistix as optx

    if problem.matrix_free:
        # Texture maps and vertex colours (`fitting._maps`): the solver's linear solves use
        # the residual's linearisation as an operator; its Jacobian is never formed.
        return lambda u, args: (problem.residuals(u), None)
    if isinstance(solver, optx.AbstractMinimiser):
        return lambda u, args: (0.5 * jnp.sum(problem.residuals(u) ** 2), None)
    return lambda u, args: (_residuals_jacobian_kept(u, problem=problem), None)


@eqx.filter_custom_jvp
def _residuals_jacobian_kept(u, *, problem):
    """`problem.residuals(u)`, whose linearisation keeps the Jacobian itself.

    The least-squares solvers linearise the residual at each point (`jax.linearize`) and
    then materialise the linear map as an N x p matrix for the QR, p tangents through
    it. Linearised as it is, the map would carry every intermediate array of the
    shading (~100 arrays, 2M numbers, in and out of each step) and its p tangents would
    run apart from the evaluation. Here its derivative rule computes the value and the
    p columns together (forward mode, the same arithmetic), so the linear map is a
    product with the stored N x p matrix, and materialising it is exact.
    """
    return problem.residuals(u)


@_residuals_jacobian_kept.def_jvp
def _residuals_jacobian_kept_jvp(primals, tangents, *, problem):
    (u,), (du,) = primals, tangents
    value, jac = _value_and_jacobian(problem.residuals, u)
    return value, None if du is None else jac @ du


def _value_and_jacobian(f, u):
    """(f(u), d f / d u) by forward mode, for a vector u."""
    basis = jnp.eye(u.shape[0], dtype=u.dtype)
    value, columns = jax.vmap(lambda t: jax.jvp(f, (u,), (t,)), out_axes=(None, -1))(basis)
    return value, columns


def stalled(best_losses: Sequence[float], noise: float) -> bool:
    """Whether a fit has stalled (see STALL_STEPS): `best_losses` the lowest sum of squares
    seen before each step and after it (loss0 first), `noise` the level (linear units)."""
    if len(best_losses) <= STALL_STEPS:
        return False
    drop = best_losses[-STALL_STEPS - 1] - best_losses[-1]
    return drop < noise ** 2 and (drop < STALL_RTOL * best_losses[-1] or best_losses[-1] < noise ** 2)


STALLED = (f"converged: the sum of squares fell by less than the noise variance over the last {STALL_STEPS} "
           "steps (what further steps change, the images do not determine)")


AT_FLOOR = "converged (to float rounding: the images are matched to it)"


class Track:
    """One problem's run from one start, as the solver loop keeps it on the host: the
    lowest loss seen and where, and the loop's stopping rules, applied step by step.

    Attributes:
        loss0: the sum of squared residuals at the start (linear colour units squared).
        best_u: (p,) unconstrained values of the lowest loss seen; best_loss that loss.
        steps: solver steps taken; status, message: how the run ended ("max_steps" and
            its message until a rule stops it earlier; see `FitResult.status`).
        losses: the sum of squares at the start, then after each step.

    Args:
        loss0, u0: the start's loss and (p,) unconstrained values.
        n_res: the problem's residual channels (`Problem.n_residuals`), for the rounding
            floor; dtype: the values' float type (its rounding sets the floor).
        max_steps: the step limit (`step_limit`).
        stall: apply the stall rule (`stalled`): for least-squares solvers only. Their
            steps model the residual; a minimiser's slow stretch (Adam's fixed learning
            rate) says nothing about being near a minimum.
        noise: the images' stated level (linear units), for the stall rule.
        callback: called as callback(steps, loss, new_u) after each step's best point
            is kept (may raise KeyboardInterrupt to stop).
        at_floor: None, or the weighted count of residuals (3 x the sum of the fitted
            pixels' weights): stop as soon as the best loss is at the rounding floor of
            residuals so weighted. For Gauss-Newton on texture maps and vertex colours
            (matrix-free): there the residual is float rounding, the images are matched
            to it, and the steps the stall rule would wait out move texels by less than
            a 16-bit image's step (a 64x64 map from four views: 14 steps to
            convergence, the 95th percentile of its texels' error 6.0e-5 at the floor,
            step 5, and 5.2e-5 at step 14).
    """

    def __init__(self, loss0, u0, n_res: int, dtype, max_steps: int, *, stall: bool,
                 noise: float | None = None, callback: Callable | None = None, at_floor: float | None = None):
        self.loss0 = float(loss0)
        self.best_u, self.best_loss = u0, self.loss0
        self.steps, self.rejected = 0, 0
        self.max_steps = max_steps
        self.status, self.message = "max_steps", f"stopped after {max_steps} steps without converging"
        # The sum of squares that float rounding of the colours alone leaves (colours <= 1),
        # per residual: below n_res of them, a trust-region solver's rejected steps cannot
        # lower the loss, and waiting for its shrinking radius to meet rtol/atol only costs
        # steps (spot, LM: 11 of 19).
        rounding = (16 * float(jnp.finfo(dtype).eps)) ** 2
        self.floor = n_res * rounding
        self.history = [self.loss0] if stall else None
        self.level = max(noise or 0.0, NOISE_FLOOR)
        self.losses = [self.loss0]
        self.callback = callback
        # (Weighted: a residual is its pixel's difference times the square root of its
        # weight, so small weights alone would otherwise bring the loss to the floor.)
        self.at_floor = None if at_floor is None else at_floor * rounding

    def advance(self, new_u, done, result, succeeded, loss, kept) -> bool:
        """Take one step's outcome (on the host: the new point, the solver's done flag and
        result, whether it succeeded, the loss at the new point, whether the solver kept
        the old point); True when a rule stops the run."""
        self.steps += 1
        loss, succeeded = float(loss), bool(succeeded)
        self.losses.append(loss)
        self.rejected = self.rejected + 1 if bool(kept) else 0
        if self.rejected >= 2 and self.best_loss <= self.floor and succeeded:
            return self._stop("converged", "converged (to float rounding: further steps are rejected)")
        if np.isfinite(loss) and loss <= self.best_loss:
            self.best_u, self.best_loss = new_u, loss
        if self.callback is not None:
            self.callback(self.steps, loss, new_u)
        if not succeeded:
            return self._stop(*_failure(result))
        if self.at_floor is not None and self.best_loss <= self.at_floor:
            return self._stop("converged", AT_FLOOR)
        if bool(done):
            return self._stop("converged", "converged")
        if self.history is not None:
            self.history.append(self.best_loss)
            if stalled(self.history, self.level):
                return self._stop("converged", STALLED)
        return self.steps >= self.max_steps

    def _stop(self, status: str, message: str) -> bool:
        self.status, self.message = status, message
        return True

    def interrupt(self) -> None:
        self.status, self.message = "interrupted", f"interrupted after {self.steps} steps"

    def finish(self) -> None:
        """The last rule: a best loss not below the start is divergence."""
        if not np.isfinite(self.best_loss) or self.best_loss > self.loss0 * (1 + 1e-6):
            self.status, self.message = "diverged", "the loss never went below its starting value"


def solve_loop(tracks: Sequence[Track], step: Callable, after: Callable | None = None) -> bool:
    """The solver loop of every fit: `fit`, `fit_many` and `fit_multistart`, one problem or
    a batch of them.

    Args:
        tracks: one per problem (or start), each with the loop's rules (`Track`).
        step: how a step is taken: step(running), `running` a (len(tracks),) bool array of
            the tracks still going, takes one solver step for each of them and returns
            (index, outcome) pairs in index order, outcome as `Track.advance` takes it.
        after: called as after(running) after each step (progress, compacting a batch).

    Returns:
        Whether a KeyboardInterrupt ended the loop: the tracks still going then have
        status "interrupted". Every track has had its `finish` rule applied.
    """
    running = np.ones(len(tracks), bool)
    interrupted = False
    try:
        while running.any():
            raise_if_lost()  # (a signal whose interrupt was swallowed: see the function)
            for i, outcome in step(running):
                if tracks[i].advance(*outcome):
                    running[i] = False
            if after is not None:
                after(running)
    except KeyboardInterrupt as e:
        keep(e)  # (see `fitting._interrupts.keep`)
        interrupted = True
        for i in np.flatnonzero(running):
            tracks[i].interrupt()
    for track in tracks:
        track.finish()
    return interrupted


@dataclasses.dataclass
class _Run:
    """`fit`'s solver loop at its end, for one problem from one start.

    best_u: (p,) unconstrained values of the lowest loss seen; last_u and state: the
    point the solver's last state was returned with, and that state's arrays (None
    before a first step); interrupted: the loop ended on a KeyboardInterrupt.
    """

    status: str
    message: str
    steps: int
    loss0: float
    best_u: jax.Array
    best_loss: float
    last_u: jax.Array | None
    state: tuple
    seconds: float
    interrupted: bool = False
    losses: list = dataclasses.field(default_factory=list)  # the sum of squares at the start, then each step


class _One:
    """How `solve_loop` steps one problem: its programs (`_step`), one call a step, the
    solver's point and state kept here between steps."""

    def __init__(self, opt, problem: Problem, u0, state):
        self.opt, self.problem = opt, problem
        self.u, self.previous, self.state = u0, u0, state
        self.last_u = None  # the u the current state was returned with

    def step(self, running):
        new_u, self.state, done, result, succeeded, loss, kept = _step(self.opt, self.problem, self.u, self.state)
        self.last_u, self.previous, self.u = new_u, self.u, new_u
        # One transfer for the step's scalars (each float() or bool() waits on its own).
        return [(0, (new_u, *jax.device_get((done, result, succeeded, loss, kept))))]


def _weighted_residuals(problem: Problem) -> float:
    """3 x the sum of the fitted pixels' weights over the targets (the padding's are 0)."""
    return 3.0 * float(sum(np.sum(w, dtype=np.float64) for w in jax.device_get([t.weight for t in problem.targets])))


def _run(opt, problem: Problem, u0, max_steps: int, parts: _Parts, callback: Callable | None = None,
         noise: float | None = None) -> _Run:
    """`solve_loop` for one prepared problem from the unconstrained start `u0` (p,),
    `noise` the images' stated level (for the stall rule, `stalled`). A KeyboardInterrupt
    ends it with status "interrupted" (and `interrupted` set)."""
    state, loss0 = _init(opt, problem, u0)
    one = _One(opt, problem, u0, state)
    on_step = None
    if callback is not None:
        def on_step(steps, loss, new_u):
            callback(steps, loss, float(np.linalg.norm(np.asarray(new_u) - np.asarray(one.previous))),
                     _named(problem, _natural(problem, new_u)))
    track = Track(loss0, u0, problem.n_residuals, u0.dtype, max_steps,
                  stall=opt.least_squares, noise=noise, callback=on_step,
                  at_floor=_weighted_residuals(problem) if problem.matrix_free else None)
    interrupted = solve_loop([track], one.step)
    seconds = parts.lap()
    return _Run(track.status, track.message, track.steps, track.loss0, track.best_u, track.best_loss, one.last_u,
                one.state, seconds, interrupted, track.losses)
