"""`jaxphong fit-many`: a manifest of fits, solved in chunks, one JSON line of result each.

A manifest holds one JSON object a line, one fitting problem each (see `read_manifest`).
Results are appended to a JSON-lines file as each chunk of problems finishes, one line a
problem, written with one write and an fsync: a crash or a kill loses at most the problems
in flight, and a re-run skips every id the results file already holds (a bad-input line
excepted: that one is tried again, the file perhaps fixed). A kill in the middle of a write
leaves a torn last line; the next run cuts it off.

Past one machine, JAX's multi-process runtime (`jax.distributed`) splits the manifest:
process I of N takes the lines L with (L - 1) % N == I and appends to a file of its own,
RESULTS.process-I (so that no two processes write one file and no lock is needed, on a
shared file system too); after a barrier of all processes, process 0 merges those files
into RESULTS. A part file left by a run that did not reach the merge is read back as done
by the next run, whatever its number of processes, and merged at its end.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import sys
import time

from jaxphong.cli import CliError
from jaxphong.exit_codes import (
    EXIT_BAD_INPUT,
    EXIT_BAD_LINES,
    EXIT_FLAGGED,
    EXIT_INTERRUPTED,
    EXIT_NOT_CONVERGED,
    EXIT_OK,
)

from ._exit import exit_code
from ._inputs import read_inputs, result_json
from ._interrupts import deferred, keep, raise_if_lost, stop_signals
from ._results_file import BAD_INPUT, ResultsFile, done_results, merge, part_path

# A result line's "outcome", and the per-problem exit code it stands for (`exit_code`'s).
OUTCOMES = {EXIT_OK: "ok", EXIT_FLAGGED: "flagged", EXIT_NOT_CONVERGED: "not converged",
            EXIT_BAD_INPUT: "bad input"}

KEYS = ("id", "scene", "scenes", "target", "targets", "mask", "masks", "free", "solver", "max_steps", "noise",
        "srgb", "encoding")


@dataclasses.dataclass
class Entry:
    """One manifest line: the files (full paths, one scene per target) and options of one
    fit, or `error`, why the line cannot be fitted."""

    line: int
    id: str
    entry: object = None           # the line as given (parsed JSON, or its text if not JSON)
    scenes: list = dataclasses.field(default_factory=list)
    targets: list = dataclasses.field(default_factory=list)
    masks: list = dataclasses.field(default_factory=list)
    free: str | None = None
    solver: str = "lm"
    max_steps: int | None = None  # None: the default step limit (`fitting._loop.step_limit`)
    noise: float | None = None
    srgb: bool = False
    encoding: str = "auto"
    error: str | None = None
    duplicate: bool = False        # its id is an earlier line's: reported, never written (the id is that line's)

    def options(self) -> tuple:
        """What problems must share to be solved in one batch."""
        return (self.free, self.solver, self.max_steps, self.noise)

    def spec(self) -> dict:
        """The inputs and options as resolved: a stored result is for this problem only if
        its spec is equal."""
        return {"scenes": self.scenes, "targets": self.targets, "masks": self.masks, "free": self.free,
                "solver": self.solver, "max_steps": self.max_steps, "noise": self.noise, "srgb": self.srgb,
                # a stored result of the same files read another way is not this one's
                **({"encoding": self.encoding} if self.encoding not in ("auto", "srgb") else {})}

# ---------------------------------------------------------------------------------------
# The manifest


def read_manifest(path: str, defaults: dict) -> list[Entry]:
    """Every problem of the manifest, in order; a line that cannot be a problem has its
    `error` set (and is reported, not fitted). Blank lines are skipped.

    A line: {"id": optional string (default: the line number), "scene": path or "scenes":
    [paths], "target": path or "targets": [paths], "mask": path or "masks": [paths]
    (optional: one for all targets or one per target), and optional "free", "solver",
    "max_steps", "noise", "encoding" (or "srgb": true) in place of the command's options}. One scene serves every
    target, or give one per target. Relative paths are taken from the manifest's folder.

    Raises:
        CliError: the manifest cannot be read at all.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise CliError(f"{path}: cannot read the manifest ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise CliError(f"{path}: not a UTF-8 text file (byte {e.start}); a manifest is JSON lines") from None
    base = os.path.dirname(os.path.abspath(path))
    problems, seen = [], {}
    for number, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        p = _entry(raw, number, base, defaults)
        if p.error is None and p.id in seen:
            p.error = f"id {p.id!r} is also line {seen[p.id]}'s; ids must be unique"
            p.duplicate = True
        seen.setdefault(p.id, number)
        problems.append(p)
    return problems


def _entry(raw: str, number: int, base: str, defaults: dict) -> Entry:
    """The entry of one manifest line, or one with `error` saying what is wrong with it."""
    try:
        entry = json.loads(raw)
    except ValueError as e:
        return Entry(number, str(number), entry=raw, error=f"not JSON ({e})")
    if not isinstance(entry, dict):
        return Entry(number, str(number), entry=entry,
                       error=f"expected a JSON object, got {type(entry).__name__}")
    given_id = entry.get("id", number)
    pid = str(given_id) if isinstance(given_id, (str, int)) and not isinstance(given_id, bool) else str(number)
    p = Entry(number, pid, entry=entry)
    try:
        if pid != str(given_id) or not pid.strip():
            raise ValueError(f"id: expected a non-empty string, got {given_id!r}")
        unknown = sorted(set(entry) - set(KEYS))
        if unknown:
            raise ValueError(f"unknown key {unknown[0]!r}; a line has {', '.join(KEYS)}")
        p.scenes = _paths(entry, "scene", base, required=True)
        p.targets = _paths(entry, "target", base, required=True)
        p.masks = _paths(entry, "mask", base, required=False)
        if len(p.scenes) == 1:
            p.scenes = p.scenes * len(p.targets)
        if len(p.scenes) != len(p.targets):
            raise ValueError(f"{len(p.scenes)} scenes but {len(p.targets)} targets (one scene for all, or one each)")
        if len(p.masks) not in (0, 1, len(p.targets)):
            raise ValueError(f"{len(p.masks)} masks for {len(p.targets)} targets (one for all, or one each)")
        _options(p, entry, defaults)
    except ValueError as e:
        p.error = str(e)
    return p


def _paths(entry: dict, key: str, base: str, required: bool) -> list[str]:
    """The full paths under `key` (one path) or `key`s (a list of them)."""
    if key in entry and key + "s" in entry:
        raise ValueError(f"give {key!r} or {key + 's'!r}, not both")
    if key in entry:
        values = [entry[key]]
    elif key + "s" in entry:
        values = entry[key + "s"]
        if not isinstance(values, list) or not values:
            raise ValueError(f"{key}s: expected a non-empty list of paths, got {json.dumps(values)[:60]}")
    elif required:
        raise ValueError(f"no {key!r}: each line names its {key} file")
    else:
        return []
    for v in values:
        if not isinstance(v, str) or not v:
            raise ValueError(f"{key}: expected a path (a string), got {json.dumps(v)[:60]}")
    return [os.path.normpath(os.path.join(base, v)) for v in values]


def _options(p: Entry, entry: dict, defaults: dict) -> None:
    """Set the line's options: its own, else the command's; ValueError for a bad one."""
    from ._checks import FitError, check_max_steps
    from ._fit import SOLVERS

    free = entry.get("free", defaults["free"])
    if isinstance(free, list) and free and all(isinstance(f, str) for f in free):
        free = ",".join(free)
    if free is None:
        raise ValueError("no free parameters: give the line a 'free' or the command --free")
    if not isinstance(free, str) or not free.strip():
        raise ValueError(f"free: expected names such as \"kd,ks\" (or a list of them), got {json.dumps(free)[:60]}")
    p.free = free
    p.solver = entry.get("solver", defaults["solver"])
    if p.solver not in SOLVERS:
        raise ValueError(f"solver: expected one of {list(SOLVERS)}, got {json.dumps(p.solver)[:40]}")
    max_steps = entry.get("max_steps", defaults["max_steps"])
    try:
        p.max_steps = check_max_steps(max_steps)  # the library's rule
    except FitError:
        raise ValueError(f"max_steps: expected a whole number >= 1, got {json.dumps(max_steps)[:40]}") from None
    p.noise = entry.get("noise", defaults["noise"])
    if p.noise is not None and (isinstance(p.noise, bool) or not isinstance(p.noise, (int, float))
                                or not (math.isfinite(p.noise) and p.noise > 0)):
        raise ValueError(f"noise: expected a positive finite number or null, got {json.dumps(p.noise)[:40]}")
    p.noise = None if p.noise is None else float(p.noise)
    p.srgb = entry.get("srgb", False)
    if not isinstance(p.srgb, bool):
        raise ValueError(f"srgb: expected true or false, got {json.dumps(p.srgb)[:40]}")
    if p.srgb and "encoding" in entry:
        raise ValueError("srgb and encoding: give one of them (\"srgb\": true is \"encoding\": \"srgb\")")
    from ._photo import parse_encoding
    p.encoding = str(parse_encoding("srgb" if p.srgb else entry.get("encoding", defaults.get("encoding", "auto"))))
    p.srgb = p.encoding == "srgb"


def input_files(problems) -> list[str]:
    """Every file the problems read (bar the meshes, known once their scenes are read)."""
    return [f for p in problems for f in (*p.scenes, *p.targets, *p.masks)]


# ---------------------------------------------------------------------------------------
# Solving


def solve_batch(scenes, targets, free, masks, **options) -> list:
    """`fitting.fit_many`: one entry a problem in each argument (a scene, target and mask,
    or a list of them for a problem of several targets; masks None for none)."""
    from ._many import fit_many

    return fit_many(scenes, targets, free, masks=masks, **options)


def _setup_error(result) -> str | None:
    """Why `fit_many` could not set a problem up (its inputs are bad), or None for a result
    of the solver (or anything else)."""
    return getattr(result, "setup_error", None)


def _solve(problems, inputs) -> list:
    """The results of `problems` (of one options tuple), `inputs` their (scenes, targets,
    masks) as read: in one batch, or one by one with `fit` for a model to choose ("auto").
    A problem that cannot be fitted has a FitError as its result. Stops after an
    interrupted fit: the problems after it have None."""
    from . import FitError, fit

    free, solver, max_steps, noise = problems[0].options()
    options = {"solver": solver, "max_steps": max_steps, "noise": noise}
    if free.strip() != "auto":
        results = _batch(inputs, free, options)
        return results + [None] * (len(problems) - len(results))
    results = [None] * len(problems)
    for i, (scenes, targets, masks) in enumerate(inputs):
        try:
            results[i] = fit(scenes, targets, free, masks=masks or None, **options)
        except FitError as e:
            results[i] = e
        if _interrupted(results[i]):
            break
    return results


def _batch(inputs, free, options) -> list:
    """`solve_batch` on problems of one free-parameter set. A FitError (one problem's
    inputs) makes the batch be solved a problem at a time, so that only that problem
    fails, the error its result; so does `fit_many`'s setup failure."""
    from . import FitError

    one = lambda xs: xs[0] if len(xs) == 1 else xs  # a problem of one target: its scene, not a list
    masks = [one(m) if m else None for _, _, m in inputs]
    try:
        results = solve_batch([one(s) for s, _, _ in inputs], [one(t) for _, t, _ in inputs], free,
                              masks if any(m is not None for m in masks) else None, **options)
    except FitError as e:
        if len(inputs) == 1:
            return [e]
        results = []
        for item in inputs:
            results += _batch([item], free, options)
            if _interrupted(results[-1]):
                break
        return results
    return [r if _setup_error(r) is None else FitError(_setup_error(r)) for r in results]


def _interrupted(result) -> bool:
    return getattr(result, "status", None) == "interrupted"


# ---------------------------------------------------------------------------------------
# The job


@dataclasses.dataclass
class Job:
    """What `run` needs: the manifest, results file, shared options, chunk size, the
    command line (for the record) and this process's place among `processes`."""

    manifest: str
    out: str
    defaults: dict
    chunk: int = 32
    command: tuple = ()
    process: int = 0
    processes: int = 1
    allow_outside: bool = False  # see `jaxphong.load_scene`


def run(job: Job) -> int:
    """Fit the manifest's problems not done yet (this process's share), appending a line
    each; then the summary, and the exit code over every problem of the share (all of
    them in the merged file, for process 0 of several)."""
    start = time.perf_counter()
    problems = read_manifest(job.manifest, job.defaults)
    check_outputs(job, problems)
    mine = [p for p in problems if (p.line - 1) % job.processes == job.process]
    own = job.out if job.processes == 1 else part_path(job.out, job.process)
    done = done_results(job.out, own)
    _warn_changed(mine, done)
    todo = [p for p in mine if p.duplicate or p.id not in done]
    if done and todo:
        print(f"resuming: {sum(p.id in done and not p.duplicate for p in mine)} of {len(mine)} problems already in "
              f"{job.out}")
    token = _run_token(job)
    writer = ResultsFile(own)
    interrupted = 0  # the exit status if stopped
    with stop_signals() as stop:  # (the command's own, when run from it)
        try:
            _run_problems(job, todo, writer, done, len(mine))
        except KeyboardInterrupt as e:
            keep(e)  # (see `fitting._interrupts.keep`)
            interrupted = stop.code or EXIT_INTERRUPTED
            print(f"jaxphong fit-many: {stop.what}; the problems in flight are not written, a re-run fits them",
                  file=sys.stderr)
        finally:
            writer.close()
    share = mine
    if not interrupted:
        merged = _finish(job, token)
        if merged is not None:
            done, share = {r["id"]: r for r in merged}, problems
    return _summary(share, done, time.perf_counter() - start, interrupted, job)


def check_outputs(job: Job, problems) -> None:
    """--out (and the part files) must not be an input of the job."""
    from jaxphong.cli import check_not_an_input, check_out_dir

    check_out_dir(job.out, "--out")
    inputs = [job.manifest, *input_files(problems)]
    for path in (job.out, part_path(job.out, job.process)):
        check_not_an_input(path, "--out", inputs)


def _warn_changed(problems, done: dict) -> None:
    """A kept result for other inputs or options than the manifest now gives: said, not redone."""
    for p in problems:
        stored = done.get(p.id, {}).get("problem")
        if p.error is None and stored is not None and stored != p.spec():
            print(f"jaxphong fit-many: warning: line {p.line} (id {p.id!r}): the result kept is for other files or "
                  "options than the manifest gives now; remove its line from the results to fit it again",
                  file=sys.stderr)


def _run_problems(job: Job, todo, writer: ResultsFile, done: dict, total: int) -> None:
    """Bad lines reported first, then chunks of problems of equal options, each chunk's
    results written as soon as it is solved."""
    counter = [total - len(todo)]

    def record(p, line):
        with deferred():  # a line and its count, whole
            writer.append(line)
            done[p.id] = line
            counter[0] += 1
            _progress(p, line, counter[0], total)

    for p in todo:
        if p.duplicate:
            bad_line(p, p.error, job)  # said, and counted as bad input, but the id's line is another's
        elif p.error is not None:
            record(p, bad_line(p, p.error, job))
    groups = {}
    for p in todo:
        if p.error is None:
            groups.setdefault(p.options(), []).append(p)
    for group in groups.values():
        for i in range(0, len(group), job.chunk):
            raise_if_lost()
            _run_chunk(job, group[i:i + job.chunk], record)


def _run_chunk(job: Job, chunk, record) -> None:
    """Read the chunk's files (a bad one makes its line bad input), solve the rest, write."""
    ready, inputs = [], []
    for p in chunk:
        try:
            inputs.append(_read(p, job))
            ready.append(p)
        except _bad_input_errors() as e:  # evaluated only when raised
            record(p, bad_line(p, str(e), job))
    if not ready:
        return
    results = _solve(ready, inputs)
    stopped = False
    for p, r in zip(ready, results):
        if r is None or _interrupted(r):
            stopped = True
        elif isinstance(r, Exception):
            record(p, bad_line(p, str(r), job))
        else:
            record(p, result_line(p, r, job))
    if stopped:
        raise KeyboardInterrupt


def _read(p: Entry, job: Job):
    """(scenes, targets, masks) of a problem; also refuses a scene whose mesh (or a
    material library it names) is --out."""
    from jaxphong.cli import check_not_an_input, scene_inputs

    scenes, targets, masks = read_inputs(p.scenes, p.targets, p.masks, encoding=p.encoding, free=p.free,
                                         free_label="free", allow_outside=job.allow_outside)
    files = [f for s, path in zip(scenes, p.scenes) for f in scene_inputs(s, path)]
    for path in (job.out, part_path(job.out, job.process)):
        check_not_an_input(path, "--out", files)
    return scenes, targets, masks


def _bad_input_errors() -> tuple:
    """What makes a problem's files bad input (imported here: not needed until one is)."""
    import jaxphong as jp
    from jaxphong import MeshError

    from . import FitError, ParameterError
    return (CliError, jp.SceneError, MeshError, FitError, ParameterError, OSError)


def result_line(p: Entry, result, job: Job) -> dict:
    """A fit's result line: which problem, its outcome, then what RESULT.json holds."""
    code = exit_code(result)
    body = result_json(result, command=job.command, scene_paths=p.scenes, target_paths=p.targets,
                       mask_paths=p.masks, encoding=p.encoding, free_given=p.free)
    body["inputs"]["manifest"] = os.path.abspath(job.manifest)
    return {"id": p.id, "line": p.line, "outcome": OUTCOMES[code], "exit_code": code, **body,
            "problem": p.spec()}


def bad_line(p: Entry, message: str, job: Job) -> dict:
    """The result line of a problem that could not be fitted, and its message on stderr."""
    print(f"jaxphong fit-many: {job.manifest}: line {p.line} (id {p.id!r}): bad input: {message}", file=sys.stderr)
    return {"id": p.id, "line": p.line, "outcome": OUTCOMES[EXIT_BAD_INPUT], "exit_code": EXIT_BAD_INPUT,
            "ok": False, "status": BAD_INPUT, "message": message,
            "inputs": {"command": list(job.command), "manifest": os.path.abspath(job.manifest), "entry": p.entry}}


def _progress(p: Entry, line: dict, count: int, total: int) -> None:
    what = line["outcome"]
    if line["status"] != BAD_INPUT:
        what += f" ({line['status']}, {line['steps']} steps, rmse {line['rmse']:.3g})"
    print(f"[{count}/{total}] {p.id}: {what}", flush=True)


def _finish(job: Job, token: str):
    """Alone: fold in part files an earlier run left, and keep one line an id (a bad line
    tried again is written again). Of several processes: wait for all, then process 0
    merges the parts. The merged lines (alone or process 0), or None."""
    if job.processes == 1:
        return merge(job.out)
    _all_done(job, token)
    if job.process != 0:
        return None
    merged = merge(job.out)
    print(f"merged the results of {job.processes} processes into {job.out}")
    return merged


# How long a process that has done its share waits for the others at the end.
FINISH_WAIT_SECONDS = 7 * 24 * 3600


def mark_path(out: str, process: int, what: str) -> str:
    """The file by which process `process` of a run says `what` ("done": its share is
    written whole; "seen": it saw every process done)."""
    return f"{part_path(out, process)}.{what}"


def _run_token(job: Job) -> str:
    """An id of this run that all its processes share: process 0's random one, sent to the
    others (`multihost_utils.broadcast_one_to_all`, a collective every process reaches
    at once, at the start). Process 0 first removes the marks an earlier run that was
    stopped left; "" alone."""
    if job.processes == 1:
        return ""
    import numpy as np
    from jax.experimental import multihost_utils

    if job.process == 0:
        _remove_marks(job)
    mine = np.frombuffer(os.urandom(8), np.uint32)
    return "".join(f"{int(x):08x}" for x in np.asarray(multihost_utils.broadcast_one_to_all(mine)))


def _remove_marks(job: Job) -> None:
    for i in range(job.processes):
        for what in ("done", "seen"):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(mark_path(job.out, i, what))


def _all_done(job: Job, token: str) -> None:
    """Say this process's share is written, then wait until every process of the run has
    said so; process 0 also waits until every other saw that, then removes the marks.
    Files in the shared folder of --out holding the run's token, not a collective: the
    processes finish their shares far apart (a CPU collective gives up when they arrive
    more than 30 s apart), and the barrier of JAX's coordination service has no public
    API. A process that dies is seen by that service's heartbeat, which ends the others;
    their part files stay, and a re-run merges them."""
    from jaxphong.files import atomic_write_text

    atomic_write_text(mark_path(job.out, job.process, "done"), token)
    _wait_for(job, token, "done", range(job.processes))
    atomic_write_text(mark_path(job.out, job.process, "seen"), token)
    if job.process == 0:
        _wait_for(job, token, "seen", range(1, job.processes))
        _remove_marks(job)


def _wait_for(job: Job, token: str, what: str, processes, poll_seconds: float = 0.25) -> None:
    """Until each of `processes` has its `what` mark of this run (FINISH_WAIT_SECONDS at most)."""
    deadline = time.monotonic() + FINISH_WAIT_SECONDS
    waiting = set(processes)
    while waiting and time.monotonic() < deadline:
        for i in sorted(waiting):
            try:
                with open(mark_path(job.out, i, what)) as fh:
                    if fh.read() == token:
                        waiting.discard(i)
            except OSError:
                pass
        if waiting:
            time.sleep(poll_seconds)


def _summary(problems, done: dict, seconds: float, interrupted: int, job: Job) -> int:
    """Counts by outcome of `problems`' results, a line of it, and the job's exit code
    (`interrupted`'s, if not 0: the run was stopped)."""
    counts = {name: 0 for name in OUTCOMES.values()}
    missing = 0
    for p in problems:
        if p.duplicate:  # its id's result is another line's
            counts[OUTCOMES[EXIT_BAD_INPUT]] += 1
        elif p.id in done:
            counts[done[p.id]["outcome"]] += 1
        else:
            missing += 1
    who = f" (process {job.process} of {job.processes})" if job.processes > 1 else ""
    parts = [f"{n} {name}" for name, n in counts.items()] + ([f"{missing} not done"] if missing else [])
    print(f"fit-many{who}: {len(problems)} problems: {', '.join(parts)}; {seconds:.1f} s; results in {job.out}")
    if interrupted:
        return interrupted
    if counts["bad input"]:
        return EXIT_BAD_LINES
    if counts["not converged"]:
        return EXIT_NOT_CONVERGED
    if counts["flagged"]:
        return EXIT_FLAGGED
    return EXIT_OK
