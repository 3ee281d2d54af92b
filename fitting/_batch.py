"""Batched solves: the problems of a batch (equal structure and array shapes) stacked
along a leading axis, each solver step one vmapped call for all of them, split over the
local devices.

The loop is `fit`'s own (`fitting._loop.solve_loop`, one `Track` of its rules per
problem, on the host); a problem that has stopped is frozen (its state no longer
changes) while the rest go on, and the batch is compacted to a smaller one once at most
half of it is still running.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxphong as jp

from ._kept import kept_call
from ._loop import Track, _init_parts, _Parts, _step_parts, solve_loop
from ._problem import Problem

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
    """`program(*args)` compiled: on one device kept on disk (`jaxphong.kept_call`: a new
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


class _Batched:
    """How `solve_loop` steps a batch: one vmapped call a step per device for every row,
    rows that have stopped frozen, the batch compacted once few rows still run.

    Rows map to tracks through `owner` (padding rows repeat track 0's row and are never
    read); `real` marks the rows that are not padding.
    """

    def __init__(self, opt, static, arrays, u, state, owner: np.ndarray, n: int, *, shared: bool, devices: list,
                 compact: bool, on_stop=None):
        self.opt, self.static, self.arrays, self.u, self.state = opt, static, arrays, u, state
        self.owner, self.n, self.shared, self.devices = owner, n, shared, devices
        self.compact, self.on_stop = compact, on_stop
        self.real = np.arange(len(owner)) < n

    def step(self, running):
        active = running[self.owner] & self.real
        # Padding rows (copies of row 0, never read) step along with row 0, so that
        # the program freezes rows only once a real one has stopped.
        stepping = _split(active | (~self.real & active[0]), self.devices)
        # One call per device, each dispatched before any result is read.
        outs = [_call("fit-many-step", len(self.devices), _step_program, self.opt, self.static, self.shared, a, x,
                      st, act)
                for a, x, st, act in zip(self.arrays, self.u, self.state, stepping)]
        self.u, self.state = [o[0] for o in outs], [tuple(o[6:]) for o in outs]
        new_u, done, result, succeeded, loss, kept = _gather([o[:6] for o in outs])
        return [(self.owner[r], (new_u[r], done[r], np.asarray(result[r]),
                                 succeeded[r], loss[r], kept[r]))
                for r in np.flatnonzero(active)]

    def after(self, running):
        if self.on_stop is not None:
            self.on_stop(self.n - int(running.sum()))
        active = running[self.owner] & self.real
        rows = len(self.owner)
        if (self.compact and rows >= COMPACT_MIN_ROWS and active.any()
                and _batch_size(int(active.sum()), len(self.devices)) <= rows // 2):
            self.arrays, self.u, self.state, self.owner, self.real = _compacted(
                self.arrays, self.u, self.state, self.owner, active, self.devices, self.shared)


def _solve(opt, problems: list, u0: np.ndarray | None, *, shared: bool, max_steps: int, devices: list,
           compact: bool, on_stop=None, noise: float | None = None) -> list[_Outcome]:
    """Run the solver loop (`solve_loop`) for every row of a batch at once.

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
    u0 = np.array(u0)
    u = _split(u0[owner], devices)
    outs = [_call("fit-many-init", n_dev, _init_program, opt, static, shared, a, x) for a, x in zip(arrays, u)]
    loss0 = _gather([o[0] for o in outs])
    state = [tuple(o[1:]) for o in outs]
    n_res = [p.n_residuals for p in problems] if not shared else [problems[0].n_residuals] * n
    stall = opt.least_squares
    tracks = [Track(loss0[i], u0[i], n_res[i], u0.dtype, max_steps, stall=stall, noise=noise) for i in range(n)]
    batch = _Batched(opt, static, arrays, u, state, owner, n, shared=shared, devices=devices, compact=compact,
                     on_stop=on_stop)
    interrupted = solve_loop(tracks, batch.step, batch.after)
    solve = parts.lap()
    values = _natural_values(static.params, np.array([t.best_u for t in tracks], u0.dtype))
    share = 1.0 / n
    out = [_Outcome(t.status, t.message, t.steps, t.loss0, t.best_loss, [v[i] for v in values], solve * share,
                    parts.compile * share, parts.trace * share) for i, t in enumerate(tracks)]
    if interrupted:
        raise KeyboardInterrupt(out)
    return out


def _compacted(arrays, u, state, owner, active, devices, shared):
    """The running rows alone, in a batch of the smaller size they fit (padded with
    stopped copies of the first), split over the devices again; and which rows are
    real (not padding)."""
    keep = np.flatnonzero(active)
    rows = _batch_size(len(keep), len(devices))
    index = np.concatenate([keep, np.full(rows - len(keep), keep[0])])
    take = lambda parts: _split(jax.tree.map(lambda x: x[index], _gather(parts)), devices)
    if not shared:
        arrays = take(arrays)
    u, state = take(u), [tuple(s) for s in take([list(s) for s in state])]
    real = np.zeros(rows, bool)
    real[:len(keep)] = True
    return arrays, u, state, owner[index], real


def _natural_program(shell, u):
    return tuple(jax.vmap(lambda u: tuple(shell.natural(u)))(u))


def _natural_values(params, u: np.ndarray) -> list[np.ndarray]:
    """Unconstrained rows (n, p) -> per parameter (n, k) values in scene units, as
    `Problem.natural` (elementwise: the same numbers as one row at a time)."""
    rows = _ladder(len(u))
    padded = np.concatenate([u, np.repeat(u[:1], rows - len(u), axis=0)])
    return [np.asarray(v)[:len(u)] for v in kept_call("fit-many-natural", _natural_program,
                                                      Problem([], params), jax.device_put(padded))]
