"""Texture and vertex-colour recovery beside the peers: jaxphong against Mitsuba 3 (a bitmap
texture, Adam) and DEODR (per-vertex colours, Adam), on the same problems, in one run.

    bash benchmarks/peers/setup.sh                   # once: the peers' venvs under .peers/
    python -m benchmarks.texture_peers [--maps 64:160 256:512] [--colours 160] [--repeats 3]
        [--process-repeats 3] [--cap-s 120] [--mitsuba-lr 0.002] [--deodr-lr 0.05]
        [--out results/texture_peers]

Problems (`benchmarks/peer_problems.py`): spot seen from four cameras spread over 120
degrees, diffuse only, one directional light; a MAP x MAP texture recovered from SIZE x SIZE
views (flat grey start), and spot's 2,930 vertex colours from SIZE x SIZE views (grey start,
ambient 0.2). Each system fits its own renderer's images of the same truth, so the truth is
an exact minimiser for each (the peers' scripts say what their image formation changes).
The error, the same for all: the median absolute error, RGB, over the texels (vertices)
that at least three of jaxphong's pixels sample and that are lit there (`judged`); the
threshold 1e-3.

Timed for each system:
  to 1e-3   the solve alone, warm, until the error first reaches 1e-3 (or --cap-s), the
            error's own evaluation left out: the peers' Adam loops, and jaxphong's
            Gauss-Newton loop stopped there by a `fitting.fit` callback (`StopAt`; its
            `FitResult.seconds`); median of --repeats after a warm-up fit.
  converged jaxphong only: the solve run to its own convergence (`FitResult.seconds`), as
            a user's fit runs: it knows no truth to stop at.
  fit call  jaxphong only: the whole warm `fitting.fit` call to convergence (visibility,
            solve, report).
  process   one fresh process, from its start to the fitted map saved, the fit stopped as
            in "to 1e-3" (each system's process stops where its timed solve does):
            imports, the scene, rendering the targets, compiling or loading compiled
            code (jaxphong from its persistent compilation cache and kept traces, warmed by this run; Mitsuba from
            Dr.Jit's kernel cache ~/.drjit, warmed by its timed fits; DEODR compiles
            nothing) and the fit; timed from outside, median of --process-repeats, the
            systems' processes alternated (jaxphong, the peer, jaxphong, ...) so that both
            see the same load. jaxphong's processes also report where their time went
            (`parts`: imports, the problem with its targets, the fit's tracing, loading
            compiled programs and solve, writing), from marks taken in the process; they
            end as the `jaxphong` command does, without the interpreter's teardown of JAX
            (`os._exit` once the results are written).
The vertex colours are fitted by jaxphong twice: phong (lit per pixel) and gouraud (lit
per vertex and interpolated, DEODR's model), each against its own renders of the truth.
A peer whose venv is missing is reported as "not installed"; one that does not reach 1e-3
within the cap as "not reached in N s". Writes OUT/report.json and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

from . import peer_runner
from .common import REPO, run_command

TEXTURE, COLOURS = "texture", "vertex colours"


def judged(m: dict):
    """The texels (vertices) the error is taken over: at least three of jaxphong's pixels
    sample them, and they are lit there (a finite standard error: the images depend on them)."""
    import numpy as np

    return (np.asarray(m["coverage"]) >= 3) & np.all(np.isfinite(np.asarray(m["stderr"])), axis=-1)


def _problem(kind: str, size: int, map_side: int, shading: str = "phong"):
    """(start scenes, targets, truth, the free name) of the `kind` problem (vertex colours
    in `shading`)."""
    from . import peer_problems as P

    if kind == TEXTURE:
        return (*P.texture_problem(size, map_side), P.MAP)
    return (*P.colour_problem(size, shading), "vertex_colors")


def _judge(m: dict, truth, seen=None):
    """(the error, the judged mask, the fitted RGB values) of a fit's map or colours `m`:
    the median absolute RGB error over the judged texels (vertices), `seen` if given."""
    import numpy as np

    seen = judged(m) if seen is None else seen
    values = np.asarray(m["values"])[..., :3]
    return float(np.median(np.abs(values[seen] - truth[..., :3][seen]))), seen, values


class StopAt:
    """A `fitting.fit` callback that ends the fit (KeyboardInterrupt: status "interrupted")
    at the first step whose error (`_judge`'s, over `seen`) is at most `threshold`, as the
    peers' loops stop (`benchmarks/peers/timed_loop.py`). `reached`: that step, or None;
    `spent`: the seconds the error's own evaluation took, which, as the peers' loops do,
    the timing leaves out (the values it is given, jaxphong computes each step anyway for
    a callback, and they stay counted)."""

    def __init__(self, truth, seen, name: str, threshold: float):
        self.truth, self.seen, self.name, self.threshold = truth, seen, name, threshold
        self.reached, self.spent, self.error = None, 0.0, None

    def __call__(self, step, loss, size, values):
        t = time.perf_counter()
        self.error = _judge({"values": values[self.name]}, self.truth, self.seen)[0]
        self.spent += time.perf_counter() - t
        if self.error <= self.threshold:
            self.reached = step
            raise KeyboardInterrupt


def _fit_stats(kind: str, size: int, map_side: int, repeats: int, shading: str = "phong",
               seen=None) -> tuple[dict, dict]:
    """jaxphong in this process: the problem, one first fit, then `repeats` warm fits each
    way: to its own convergence (the solve and the whole `fit` call) and stopped at the
    threshold (`StopAt`: the time to 1e-3). The error is taken over `seen` if given (else
    over the first fit's own judged entries)."""
    import fitting

    from . import peer_problems as P

    starts, targets, truth, name = _problem(kind, size, map_side, shading)
    t = time.perf_counter()
    r = fitting.fit(starts, targets, name)  # compiles (or loads from the cache), fills the cache
    first_s = time.perf_counter() - t
    seen = judged(r.maps[name]) if seen is None else seen
    solves, calls, to_threshold, steps_to = [], [], [], []
    for _ in range(repeats):
        t = time.perf_counter()
        r = fitting.fit(starts, targets, name)
        calls.append(time.perf_counter() - t)
        solves.append(r.seconds)
        stop = StopAt(truth, seen, name, P.THRESHOLD)
        stopped = fitting.fit(starts, targets, name, callback=stop)
        if stop.reached is not None:
            to_threshold.append(stopped.seconds - stop.spent)
            steps_to.append(stop.reached)
    error, seen, _ = _judge(r.maps[name], truth, seen)
    row = {"system": "jaxphong" if shading == "phong" else f"jaxphong {shading}", "shading": shading,
           "solver": "Gauss-Newton", "steps": r.steps, "error": error,
           "to_threshold_s": statistics.median(to_threshold) if len(to_threshold) == repeats else None,
           "steps_to_threshold": statistics.median(steps_to) if steps_to else None,
           "solve_s": statistics.median(solves), "fit_call_s": statistics.median(calls),
           "first_call_s": first_s, "seen": int(seen.sum()), "of": int(seen.size), "status": r.status,
           "message": r.message.splitlines()[0] if r.message else ""}
    export = P.export_texture if kind == TEXTURE else P.export_colours
    return row, {"export": lambda path: export(path, starts, truth, seen), "seen": seen}


def _child(kind: str, size: int, map_side: int, shading: str, cache: str, out: str, spawned: float,
           seen_path: str) -> int:
    """The whole-process run of jaxphong: problem, fit stopped at the threshold (as the
    peers' processes stop; over the texels or vertices in `seen_path`, .npy), fitted
    values saved; JSON to `out` with `parts`, the seconds of each part of the process
    (`spawned`: the parent's time.time() just before it started this process)."""
    marks = {"imports": time.time()}
    import jaxphong as jp

    jp.enable_cache(cache)
    import numpy as np

    import fitting

    from . import peer_problems as P  # (imported here: its import is the benchmark's, not the problem's)

    fit = fitting.fit  # (fitting imports its solver's modules when `fit` is first asked for)

    marks["imports"] = time.time()
    starts, targets, truth, name = _problem(kind, size, map_side, shading)
    seen = np.load(seen_path)
    marks["problem"] = time.time()
    stop = StopAt(truth, seen, name, P.THRESHOLD)
    r = fit(starts, targets, name, callback=stop)
    marks["fit"] = time.time()
    error, _, values = _judge(r.maps[name], truth, seen)
    tmp = out + ".tmp.npy"
    np.save(tmp, values)
    os.replace(tmp, out + ".npy")
    marks["write"] = time.time()
    at, parts = spawned, {}
    for k, t in marks.items():
        parts[k], at = t - at, t
    parts["total"], parts["fit_s"] = at - spawned, parts.pop("fit")
    parts["fit"] = {"trace": r.trace_seconds, "load_compiled": r.compile_seconds, "solve": r.seconds,
                    "rest": parts["fit_s"] - r.trace_seconds - r.compile_seconds - r.seconds,
                    "setup": r.setup_seconds, "report": r.report_seconds}
    with open(out + ".tmp", "w") as fh:
        json.dump({"error": error, "reached": stop.reached, "compile_seconds": r.compile_seconds,
                   "trace_seconds": r.trace_seconds, "seconds": r.seconds, "parts": parts}, fh)
    os.replace(out + ".tmp", out)
    return 0


def _process(kind, size, map_side, shading, cache, out, timeout_s, seen_path) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.texture_peers", "--child", kind, str(size), str(map_side), shading,
           cache, out, repr(time.time()), seen_path]
    t = time.perf_counter()
    done = run_command(cmd, timeout_s, cwd=REPO)
    wall = time.perf_counter() - t
    if done is None or done[0] != 0:
        return {"skipped": "timed out" if done is None else f"failed: {done[2].strip().splitlines()[-1:]}"}
    with open(out) as fh:
        got = json.load(fh)
    if got["reached"] is None:
        return {"skipped": f"its fit did not reach 1e-3 (error {got['error']:.2g})"}
    return dict(got, wall_s=wall)


def _median_parts(runs: list[dict]) -> dict:
    """Per part of jaxphong's process (`_child`'s `parts`), the median over `runs`."""
    out = {k: statistics.median(r["parts"][k] for r in runs) for k in runs[0]["parts"] if k != "fit"}
    out["fit"] = {k: statistics.median(r["parts"]["fit"][k] for r in runs) for k in runs[0]["parts"]["fit"]}
    return out


def _peer(peer, script, problem, out_dir, label, lr, repeats, cap_s) -> tuple[dict, list | None]:
    """The peer's timed fits: (its row, the arguments of its whole-process run, None where
    the solve did not reach 1e-3: that process would only run into the same cap)."""
    timeout = 2 * (repeats + 1) * cap_s + 300
    args = [problem, "--lr", str(lr), "--repeats", str(repeats), "--cap-s", str(cap_s)]
    timed = peer_runner.run_peer(peer, args, os.path.join(out_dir, f"{label}.json"), timeout, None, label, script)
    if timed.get("skipped"):
        return {"system": peer, "skipped": timed["skipped"]}, None
    first = timed["first"]
    reached = first["seconds_to_threshold"] is not None
    row = {"system": peer, "solver": f"Adam lr {lr}", "lr": lr,
           "steps": timed["iterations"] if reached else first["iterations"],
           "error": timed["final_error"] if reached else first["final_error"],
           "to_threshold_s": timed["seconds_to_threshold"], "solve_s": timed["seconds_to_threshold"],
           "first_fit_s": first["seconds"], "iteration_ms": timed.get("iteration_ms"),
           "not_reached": None if reached else f"not reached in {cap_s:.0f} s ({first['iterations']} iterations, "
                                               f"error {first['final_error']:.2g})",
           "process_note": None if reached else "not run: the solve did not reach 1e-3",
           "version": timed.get("version")}
    once = args + ["--no-warmup", "--save", os.path.join(out_dir, f"{label}-fitted.npy")]
    return row, (once if reached else None)


def _peer_process(peer, script, args, out_dir, label, cap_s, k) -> dict:
    """One whole-process run of the peer (one fit, fresh process): {"wall_s"} or {"skipped"}."""
    once = peer_runner.run_peer(peer, args, os.path.join(out_dir, f"{label}-process{k}.json"), cap_s + 300, None,
                                label, script)
    if once.get("skipped"):
        return {"skipped": once["skipped"]}
    if once["first"]["seconds_to_threshold"] is None:
        return {"skipped": "its one fit did not reach 1e-3"}
    return {"wall_s": once["wall_s"]}


def _processes(systems: list, repeats: int) -> list[list[dict]]:
    """`repeats` rounds of one whole process of each system in turn: per system its runs.
    `systems`: functions of the round's number that run one process."""
    runs = [[] for _ in systems]
    for k in range(repeats):
        for run, into in zip(systems, runs):
            into.append(run(k))
    return runs


def _process_figures(runs: list[dict]) -> dict:
    """The row's process fields from its whole-process runs: the median wall time, each
    run's, and (jaxphong) the median of each part; or why there is none."""
    bad = [r["skipped"] for r in runs if r.get("skipped")]
    if bad:
        return {"process_s": None, "process_note": bad[0]}
    walls = [r["wall_s"] for r in runs]
    out = {"process_s": statistics.median(walls), "process_runs_s": walls, "process_note": None}
    if "parts" in runs[0]:
        out.update(process_parts=_median_parts(runs),
                   process_compile_s=statistics.median(r["compile_seconds"] for r in runs),
                   process_trace_s=statistics.median(r["trace_seconds"] for r in runs))
    return out


def _fmt(x, unit="s"):
    return "" if x is None else f"{x:.3g} {unit}" if x < 100 else f"{x:.0f} {unit}"


def table(rows: list[dict]) -> str:
    lines = ["| problem | system | solver | steps | error | to 1e-3 (solve) | converged (solve) | fit call | process "
             "| to 1e-3 / jaxphong's |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("skipped"):
            lines.append(f"| {r['problem']} | {r['system']} | {r['skipped']} ||||||||")
            continue
        base = next(b for b in rows if b["problem"] == r["problem"] and b["system"] == "jaxphong")
        ratio = (f"{r['to_threshold_s'] / base['to_threshold_s']:.1f}x" if r["to_threshold_s"] and base["to_threshold_s"]
                 else "")
        to = (_fmt(r["to_threshold_s"]) if r["to_threshold_s"] is not None else r.get("not_reached")
              or (f"{r['status']}: {r['message']}" if r.get("status") == "failed" else "not reached"))
        proc = _fmt(r.get("process_s")) if r.get("process_s") is not None else (r.get("process_note") or "")
        if r.get("steps_to_threshold") is not None:
            to += f" ({r['steps_to_threshold']:g} steps)"
        own = _fmt(r["solve_s"]) if r["system"].startswith("jaxphong") else ""
        lines.append(f"| {r['problem']} | {r['system']} | {r['solver']} | {r['steps']} | {r['error']:.2g} | {to} | "
                     f"{own} | {_fmt(r.get('fit_call_s'))} | {proc} | {ratio} |")
    return "\n".join(lines)


def ratios(rows: list[dict]) -> list[str]:
    """Per problem, each jaxphong row against the peer's: the peer's solve over jaxphong's
    (the target: 5x or more) and jaxphong's whole process over the peer's (at most 1)."""
    out = []
    for peer in (r for r in rows if not r.get("skipped") and not r["system"].startswith("jaxphong")):
        for r in (b for b in rows if b["problem"] == peer["problem"] and b["system"].startswith("jaxphong")):
            solve = (f"{peer['to_threshold_s'] / r['to_threshold_s']:.1f}x" if peer["to_threshold_s"]
                     and r["to_threshold_s"] else "n/a")
            proc = (f"{r['process_s'] / peer['process_s']:.2f}" if peer.get("process_s") and r.get("process_s")
                    else "n/a")
            out.append(f"{peer['problem']}: {peer['system']}'s solve / {r['system']}'s {solve}; "
                       f"{r['system']}'s process / {peer['system']}'s {proc}")
    return out


def parts_line(r: dict) -> str:
    """Where a jaxphong process's time went (medians), one line."""
    p = r["process_parts"]
    f = p["fit"]
    return (f"{r['problem']}, {r['system']} process {r['process_s']:.2f} s: start and imports {p['imports']:.2f}, "
            f"problem and targets {p['problem']:.2f}, fit {p['fit_s']:.2f} (tracing {f['trace']:.2f}, loading "
            f"compiled programs {f['load_compiled']:.2f}, solve {f['solve']:.2f}, rest {f['rest']:.2f}), "
            f"writing {p['write']:.2f}, exit {r['process_s'] - p['total']:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--maps", nargs="*", default=["64:160", "256:512"], help="MAP:SIZE, texture side and view side")
    ap.add_argument("--colours", type=int, nargs="*", default=[160], help="view sides of the vertex-colour fit")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--process-repeats", type=int, default=3, help="whole-process runs of each system")
    ap.add_argument("--cap-s", type=float, default=120.0, help="a peer's fit stops after this many seconds")
    ap.add_argument("--mitsuba-lr", type=float, default=0.002)
    ap.add_argument("--deodr-lr", type=float, default=0.05)
    ap.add_argument("--out", default=os.path.join(REPO, "results", "texture_peers"))
    ap.add_argument("--child", nargs=8, metavar=("KIND", "SIZE", "MAP", "SHADING", "CACHE", "OUT", "SPAWNED", "SEEN"),
                    help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        kind, size, map_side, shading, cache, out, spawned, seen_path = a.child
        _child(kind, int(size), int(map_side), shading, cache, out, float(spawned), seen_path)
        # Ended as the `jaxphong` command ends a run that loaded JAX: its results are
        # written, and the interpreter's teardown of JAX (0.3 to 1 s of freeing compiled
        # programs and arrays) would keep the user waiting for nothing.
        sys.stdout.flush()
        os._exit(0)

    import jax
    import numpy as np

    import jaxphong as jp

    os.makedirs(a.out, exist_ok=True)
    cache = os.path.join(a.out, "jax-cache")
    jp.enable_cache(cache)  # this run's first fits fill it; the whole-process runs read it
    load = [os.getloadavg()[0]]
    t_run = time.perf_counter()
    rows = []
    cases = [(TEXTURE, int(s), int(m)) for m, s in (c.split(":") for c in a.maps)]
    cases += [(COLOURS, s, 0) for s in a.colours]
    for kind, size, map_side in cases:
        label = f"texture{map_side}" if kind == TEXTURE else f"colours{size}"
        problem_name = (f"texture {map_side}x{map_side}, 4 views {size}x{size}" if kind == TEXTURE
                        else f"vertex colours, 4 views {size}x{size}")
        row, extra = _fit_stats(kind, size, map_side, a.repeats)
        problem = os.path.join(a.out, f"{label}.npz")
        extra["export"](problem)
        seen_path = os.path.join(a.out, f"{label}-seen.npy")
        np.save(seen_path, extra["seen"])
        mine = [row]
        if kind == COLOURS:  # DEODR's model: lit per vertex; judged over the same vertices
            mine.append(_fit_stats(kind, size, map_side, a.repeats, "gouraud", extra["seen"])[0])
        jax.clear_caches()
        if kind == TEXTURE:
            peer, once = _peer("mitsuba", "mitsuba_texture_peer", problem, a.out, f"{label}-mitsuba", a.mitsuba_lr,
                               a.repeats, a.cap_s)
        else:
            peer, once = _peer("deodr", "deodr_colors_peer", problem, a.out, f"{label}-deodr", a.deodr_lr,
                               a.repeats, a.cap_s)
        # The whole processes, alternated: jaxphong's (each shading), then the peer's, N times.
        runs = [lambda k, r=r: _process(kind, size, map_side, r["shading"], cache,
                                        os.path.join(a.out, f"{label}-{r['system'].replace(' ', '-')}-process{k}.json"),
                                        1800, seen_path) for r in mine]
        if once is not None:
            runs.append(lambda k: _peer_process(peer["system"], "mitsuba_texture_peer" if kind == TEXTURE
                                                else "deodr_colors_peer", once, a.out, f"{label}-{peer['system']}",
                                                a.cap_s, k))
        done = _processes(runs, a.process_repeats)
        for r, got in zip(mine + ([peer] if once is not None else []), done):
            r.update(_process_figures(got))
        for r in mine + [peer]:
            r["problem"] = problem_name
            rows.append(r)
            print(json.dumps(r), flush=True)
        load.append(os.getloadavg()[0])
    report = {"rows": rows, "load_average_1min": load, "run_s": time.perf_counter() - t_run,
              "repeats": a.repeats, "process_repeats": a.process_repeats, "cap_s": a.cap_s, "jax": jax.__version__}
    with open(os.path.join(a.out, "report.json.tmp"), "w") as fh:
        json.dump(report, fh, indent=2)
    os.replace(os.path.join(a.out, "report.json.tmp"), os.path.join(a.out, "report.json"))
    print(table(rows))
    for line in ratios(rows) + [parts_line(r) for r in rows if r.get("process_parts")]:
        print(line)
    print(f"1-minute load average during the run: {', '.join(f'{x:.1f}' for x in load)} "
          f"on {os.cpu_count()} cores; {time.perf_counter() - t_run:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
