"""Texture and vertex-colour recovery beside the peers: jaxphong against Mitsuba 3 (a bitmap
texture, Adam) and DEODR (per-vertex colours, Adam), on the same problems, in one run.

    bash benchmarks/peers/setup.sh                   # once: the peers' venvs under .peers/
    python -m benchmarks.texture_peers [--maps 64:160 256:512] [--colours 160] [--repeats 3]
        [--cap-s 120] [--mitsuba-lr 0.002] [--deodr-lr 0.05] [--out results/texture_peers]

Problems (`benchmarks/peer_problems.py`): spot seen from four cameras spread over 120
degrees, diffuse only, one directional light; a MAP x MAP texture recovered from SIZE x SIZE
views (flat grey start), and spot's 2,930 vertex colours from SIZE x SIZE views (grey start,
ambient 0.2). Each system fits its own renderer's images of the same truth, so the truth is
an exact minimiser for each (the peers' scripts say what their image formation changes).
The error, the same for all: the median absolute error, RGB, over the texels (vertices)
that at least three of jaxphong's pixels sample and that are lit there (`judged`); the
threshold 1e-3.

Timed for each system:
  to 1e-3   the solve alone, warm: jaxphong's `FitResult.seconds` (its Gauss-Newton loop,
            run to its own convergence, so an upper bound on its time to 1e-3), the peers'
            Adam loops until the error first reaches 1e-3 (or --cap-s); median of --repeats
            after a warm-up fit.
  fit call  jaxphong only: the whole warm `fitting.fit` call (visibility, solve, report).
  process   one fresh process, from its start to the fitted map saved: imports, the scene,
            rendering the targets, compiling or loading compiled code (jaxphong from its
            persistent compilation cache, warmed by this run; Mitsuba from Dr.Jit's kernel
            cache ~/.drjit, warmed by its timed fits; DEODR compiles nothing) and the fit.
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


def _problem(kind: str, size: int, map_side: int):
    """(start scenes, targets, truth, the free name) of the `kind` problem."""
    from . import peer_problems as P

    if kind == TEXTURE:
        return (*P.texture_problem(size, map_side), P.MAP)
    return (*P.colour_problem(size), "vertex_colors")


def _judge(m: dict, truth):
    """(the error, the judged mask, the fitted RGB values) of a fit's map or colours `m`:
    the median absolute RGB error over the judged texels (vertices)."""
    import numpy as np

    seen = judged(m)
    values = np.asarray(m["values"])[..., :3]
    return float(np.median(np.abs(values[seen] - truth[..., :3][seen]))), seen, values


def _fit_stats(kind: str, size: int, map_side: int, repeats: int) -> tuple[dict, dict]:
    """jaxphong in this process: the problem, one first fit, `repeats` warm fits."""
    import fitting

    from . import peer_problems as P

    starts, targets, truth, name = _problem(kind, size, map_side)
    t = time.perf_counter()
    fitting.fit(starts, targets, name)  # compiles (or loads from the cache), fills the cache
    first_s = time.perf_counter() - t
    solves, calls = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        r = fitting.fit(starts, targets, name)
        calls.append(time.perf_counter() - t)
        solves.append(r.seconds)
    error, seen, _ = _judge(r.maps[name], truth)
    row = {"system": "jaxphong", "solver": "Gauss-Newton", "steps": r.steps, "error": error,
           "to_threshold_s": statistics.median(solves) if error <= P.THRESHOLD else None,
           "solve_s": statistics.median(solves), "fit_call_s": statistics.median(calls),
           "first_call_s": first_s, "seen": int(seen.sum()), "of": int(seen.size), "status": r.status,
           "message": r.message.splitlines()[0] if r.message else ""}
    export = P.export_texture if kind == TEXTURE else P.export_colours
    return row, {"export": lambda path: export(path, starts, truth, seen)}


def _child(kind: str, size: int, map_side: int, cache: str, out: str) -> int:
    """The whole-process run of jaxphong: problem, fit, fitted values saved; JSON to `out`."""
    import jaxphong as jp

    jp.enable_cache(cache)
    import numpy as np

    import fitting

    starts, targets, truth, name = _problem(kind, size, map_side)
    r = fitting.fit(starts, targets, name)
    error, _, values = _judge(r.maps[name], truth)
    np.save(out + ".npy", values)
    with open(out + ".tmp", "w") as fh:
        json.dump({"error": error,
                   "compile_seconds": r.compile_seconds, "trace_seconds": r.trace_seconds,
                   "seconds": r.seconds}, fh)
    os.replace(out + ".tmp", out)
    return 0


def _process(kind, size, map_side, cache, out, timeout_s) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.texture_peers", "--child", kind, str(size), str(map_side), cache, out]
    t = time.perf_counter()
    done = run_command(cmd, timeout_s, cwd=REPO)
    wall = time.perf_counter() - t
    if done is None or done[0] != 0:
        return {"skipped": "timed out" if done is None else f"failed: {done[2].strip().splitlines()[-1:]}"}
    with open(out) as fh:
        return dict(json.load(fh), wall_s=wall)


def _peer(peer, script, problem, out_dir, label, lr, repeats, cap_s) -> dict:
    """The peer's timed fits, then its whole-process run (one fit, fresh process)."""
    timeout = 2 * (repeats + 1) * cap_s + 300
    args = [problem, "--lr", str(lr), "--repeats", str(repeats), "--cap-s", str(cap_s)]
    timed = peer_runner.run_peer(peer, args, os.path.join(out_dir, f"{label}.json"), timeout, None, label, script)
    if timed.get("skipped"):
        return {"system": peer, "skipped": timed["skipped"]}
    first = timed["first"]
    reached = first["seconds_to_threshold"] is not None
    once = {"skipped": "not run: the solve did not reach 1e-3"}
    if reached:  # else the fresh process would only run into the same cap
        once = peer_runner.run_peer(peer, args + ["--no-warmup", "--save", os.path.join(out_dir, f"{label}-fitted.npy")],
                                    os.path.join(out_dir, f"{label}-process.json"), cap_s + 300, None, label, script)
    return {"system": peer, "solver": f"Adam lr {lr}", "lr": lr,
            "steps": timed["iterations"] if reached else first["iterations"],
            "error": timed["final_error"] if reached else first["final_error"],
            "to_threshold_s": timed["seconds_to_threshold"], "solve_s": timed["seconds_to_threshold"],
            "first_fit_s": first["seconds"], "iteration_ms": timed.get("iteration_ms"),
            "not_reached": None if reached else f"not reached in {cap_s:.0f} s ({first['iterations']} iterations, "
                                                f"error {first['final_error']:.2g})",
            "process_s": None if once.get("skipped") or once["first"]["seconds_to_threshold"] is None
            else once["wall_s"], "process_note": once.get("skipped"), "version": timed.get("version")}


def _fmt(x, unit="s"):
    return "" if x is None else f"{x:.3g} {unit}" if x < 100 else f"{x:.0f} {unit}"


def table(rows: list[dict]) -> str:
    lines = ["| problem | system | solver | steps | error | to 1e-3 (solve) | fit call | process | solve / jaxphong's |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("skipped"):
            lines.append(f"| {r['problem']} | {r['system']} | {r['skipped']} |||||||")
            continue
        base = next(b for b in rows if b["problem"] == r["problem"] and b["system"] == "jaxphong")
        ratio = (f"{r['to_threshold_s'] / base['to_threshold_s']:.1f}x" if r["to_threshold_s"] and base["to_threshold_s"]
                 else "")
        to = (_fmt(r["to_threshold_s"]) if r["to_threshold_s"] is not None else r.get("not_reached")
              or (f"{r['status']}: {r['message']}" if r.get("status") == "failed" else "not reached"))
        proc = _fmt(r.get("process_s")) if r.get("process_s") is not None else (r.get("process_note") or "")
        lines.append(f"| {r['problem']} | {r['system']} | {r['solver']} | {r['steps']} | {r['error']:.2g} | {to} | "
                     f"{_fmt(r.get('fit_call_s'))} | {proc} | {ratio} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--maps", nargs="*", default=["64:160", "256:512"], help="MAP:SIZE, texture side and view side")
    ap.add_argument("--colours", type=int, nargs="*", default=[160], help="view sides of the vertex-colour fit")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cap-s", type=float, default=120.0, help="a peer's fit stops after this many seconds")
    ap.add_argument("--mitsuba-lr", type=float, default=0.002)
    ap.add_argument("--deodr-lr", type=float, default=0.05)
    ap.add_argument("--out", default=os.path.join(REPO, "results", "texture_peers"))
    ap.add_argument("--child", nargs=5, metavar=("KIND", "SIZE", "MAP", "CACHE", "OUT"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        kind, size, map_side, cache, out = a.child
        return _child(kind, int(size), int(map_side), cache, out)

    import jax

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
        proc = _process(kind, size, map_side, cache, os.path.join(a.out, f"{label}-jaxphong-process.json"), 1800)
        row.update(problem=problem_name, process_s=proc.get("wall_s"), process_note=proc.get("skipped"),
                   process_compile_s=proc.get("compile_seconds"), process_trace_s=proc.get("trace_seconds"))
        rows.append(row)
        print(json.dumps(row), flush=True)
        jax.clear_caches()
        if kind == TEXTURE:
            peer = _peer("mitsuba", "mitsuba_texture_peer", problem, a.out, f"{label}-mitsuba", a.mitsuba_lr,
                         a.repeats, a.cap_s)
        else:
            peer = _peer("deodr", "deodr_colors_peer", problem, a.out, f"{label}-deodr", a.deodr_lr,
                         a.repeats, a.cap_s)
        peer["problem"] = problem_name
        rows.append(peer)
        print(json.dumps(peer), flush=True)
        load.append(os.getloadavg()[0])
    report = {"rows": rows, "load_average_1min": load, "run_s": time.perf_counter() - t_run,
              "repeats": a.repeats, "cap_s": a.cap_s, "jax": jax.__version__}
    with open(os.path.join(a.out, "report.json.tmp"), "w") as fh:
        json.dump(report, fh, indent=2)
    os.replace(os.path.join(a.out, "report.json.tmp"), os.path.join(a.out, "report.json"))
    print(table(rows))
    print(f"1-minute load average during the run: {', '.join(f'{x:.1f}' for x in load)} "
          f"on {os.cpu_count()} cores; {time.perf_counter() - t_run:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
