"""What a warm jaxphong process cannot go below: imports, and loading its compiled programs.

    python -m benchmarks.process_floor [--repeats 3] [--out results/process_floor]

The process is texture_peers' vertex-colour one (spot's 2,930 vertex colours from four
160x160 phong views: the scene, its four target renders, the fit), on a cache this run
fills first. Each figure is the median over --repeats fresh processes:

  imports     `python -c "import jax, equinox; jnp.zeros(1)"` (JAX's CPU backend started),
              and the same with lineax and optimistix, whole processes timed from outside
              (a warm fit imports neither: the floor counts them only where the child did)
  programs    per kept program the process runs (`jaxphong._compile.kept`, patched in the
              child to time each first call's parts):
                read    the kept trace read and deserialised (`jax.export`)
                lower   lowering it to StableHLO (what JAX looks the cache up with)
                load    XLA's executable loaded from the persistent compilation cache
                ready   the same executable loaded ready-made instead
                        (`jax.experimental.serialize_executable.deserialize_and_load`,
                        compiled and serialised in a process without the cache: an
                        executable JAX loaded from its cache serialises without its
                        kernels), the fastest of three loads
  process     the child's time from its start to the fitted colours (the fit stopped at
              an error of 1e-3, as texture_peers' processes stop; the programs' calls
              reuse the lowering and executable timed, so each is counted once)

It reaches into jaxphong's compile layer (`jaxphong._compile.kept._load_or_export`) to
time those parts: a benchmark's licence, not an API.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

from .common import REPO, run_command

PROGRAM_PARTS = ("read", "lower", "load")


def _child(cache: str, out: str, mode: str, spawned: float) -> None:
    """One vertex-colour process. mode "parts": time each kept program's first call
    (read, lower, load); mode "ready": the compilation cache off, each program compiled
    afresh, serialised and loaded back three times (the fastest timed)."""
    import jax

    import jaxphong as jp
    from jaxphong._compile import kept

    original = kept._load_or_export
    rows = []

    def timed(folder, name, fun, leaves, treedef, keys, extra=(), on_miss=lambda: None, device=None):
        t = time.perf_counter()
        program = original(folder, name, fun, leaves, treedef, keys, extra, on_miss, device)
        read = time.perf_counter() - t
        arrays = [x for x in leaves if kept._is_array(x)]
        t = time.perf_counter()
        lowered = program.lower(*arrays)
        lower = time.perf_counter() - t
        t = time.perf_counter()
        compiled = lowered.compile()
        load = time.perf_counter() - t
        row = {"name": name, "read": read, "lower": lower, "load": load}
        if mode == "ready":
            from jax.experimental import serialize_executable

            body, in_tree, out_tree = serialize_executable.serialize(compiled)
            loads = []
            for _ in range(3):
                t = time.perf_counter()
                serialize_executable.deserialize_and_load(body, in_tree, out_tree,
                                                          execution_devices=jax.local_devices()[:1])
                loads.append(time.perf_counter() - t)
            row.update(ready=min(loads), bytes=len(body))
        rows.append(row)
        return program

    kept._load_or_export = timed
    jp.enable_cache(cache)
    if mode == "ready":
        jax.config.update("jax_enable_compilation_cache", False)
    import numpy as np

    import fitting

    from . import peer_problems as P
    from .texture_peers import StopAt

    starts, targets, truth = P.colour_problem(160, "phong")
    seen = np.load(os.path.join(os.path.dirname(out), "seen.npy"))
    stop = StopAt(truth, seen, "vertex_colors", P.THRESHOLD)
    r = fitting.fit(starts, targets, "vertex_colors", callback=stop)
    done = time.time()
    # (The programs' own calls reuse the lowering and the executable timed above: counted once.)
    with open(out + ".tmp", "w") as fh:
        json.dump({"programs": rows, "process_s": done - spawned, "reached": stop.reached,
                   "solver_libraries": "optimistix" in sys.modules or "lineax" in sys.modules,
                   "steps": r.steps, "solve_s": r.seconds}, fh)
    os.replace(out + ".tmp", out)


def _python(code: str, repeats: int) -> float:
    walls = []
    for _ in range(repeats):
        t = time.perf_counter()
        done = run_command([sys.executable, "-c", code], 300, cwd=REPO)
        if done is None or done[0] != 0:
            raise RuntimeError(f"{code!r} failed: {done and done[2]}")
        walls.append(time.perf_counter() - t)
    return statistics.median(walls)


def _run_child(cache: str, out: str, mode: str) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.process_floor", "--child", cache, out, mode, repr(time.time())]
    done = run_command(cmd, 900, cwd=REPO)
    if done is None or done[0] != 0:
        raise RuntimeError(f"the {mode} child failed: {done and done[2][-2000:]}")
    with open(out) as fh:
        return json.load(fh)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=os.path.join(REPO, "results", "process_floor"))
    ap.add_argument("--child", nargs=4, metavar=("CACHE", "OUT", "MODE", "SPAWNED"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        cache, out, mode, spawned = a.child
        _child(cache, out, mode, float(spawned))
        sys.stdout.flush()
        os._exit(0)  # as the `jaxphong` command ends: no teardown of JAX

    import numpy as np

    import fitting
    import jaxphong as jp

    from . import peer_problems as P
    from .texture_peers import judged

    os.makedirs(a.out, exist_ok=True)
    cache = os.path.join(a.out, "jax-cache")
    jp.enable_cache(cache)
    starts, targets, truth = P.colour_problem(160, "phong")
    first = fitting.fit(starts, targets, "vertex_colors")  # fills the cache
    np.save(os.path.join(a.out, "seen.npy"), judged(first.maps["vertex_colors"]))
    _run_child(cache, os.path.join(a.out, "warm.json"), "parts")  # the kept traces of a stopped fit too

    floor = _python("import jax, equinox, jax.numpy as jnp; jnp.zeros(1).block_until_ready()", a.repeats)
    solvers = _python("import jax, equinox, lineax, optimistix, jax.numpy as jnp; jnp.zeros(1).block_until_ready()",
                      a.repeats)
    runs = [_run_child(cache, os.path.join(a.out, f"parts{k}.json"), "parts") for k in range(a.repeats)]
    ready = _run_child(cache, os.path.join(a.out, "ready.json"), "ready")
    names = [row["name"] for row in runs[0]["programs"]]
    table = ["| program | read | lower | load (cache) | load (ready executable) | executable |",
             "|---|---|---|---|---|---|"]
    totals = dict.fromkeys((*PROGRAM_PARTS, "ready"), 0.0)
    for i, name in enumerate(names):
        med = {k: statistics.median(r["programs"][i][k] for r in runs) for k in PROGRAM_PARTS}
        rd = ready["programs"][i] if i < len(ready["programs"]) and ready["programs"][i]["name"] == name else None
        for k in PROGRAM_PARTS:
            totals[k] += med[k]
        totals["ready"] += rd["ready"] if rd else float("nan")
        table.append(f"| {name} | {med['read']:.3f} | {med['lower']:.3f} | {med['load']:.3f} | "
                     f"{rd['ready']:.3f} | {rd['bytes'] / 1e6:.2f} MB |" if rd else "| | n/a | |")
    table.append(f"| all {len(names)} | {totals['read']:.3f} | {totals['lower']:.3f} | {totals['load']:.3f} | "
                 f"{totals['ready']:.3f} | |")
    process = statistics.median(r["process_s"] for r in runs)
    report = {"imports_jax_equinox_s": floor, "imports_with_solvers_s": solvers, "programs": names,
              "totals": totals, "process_s": process, "runs": runs, "ready": ready}
    with open(os.path.join(a.out, "report.json.tmp"), "w") as fh:
        json.dump(report, fh, indent=2)
    os.replace(os.path.join(a.out, "report.json.tmp"), os.path.join(a.out, "report.json"))
    print("\n".join(table))
    print(f"python + import jax, equinox + a first array: {floor:.2f} s; with lineax and optimistix: {solvers:.2f} s")
    solve = statistics.median(r["solve_s"] for r in runs)
    print(f"the process (vertex colours, fit stopped at 1e-3 in {runs[0]['reached']} steps, solve {solve:.2f} s), "
          f"from its start: {process:.2f} s")
    loaded = any(r["solver_libraries"] for r in runs)
    imports = solvers if loaded else floor
    print(f"the process imported optimistix or lineax: {loaded}")
    floor_s = imports + totals["read"] + totals["lower"] + totals["load"]
    print(f"imports, programs and solve alone: {floor_s + solve:.2f} s; with ready executables (no trace read, "
          f"no lowering): {imports + totals['ready'] + solve:.2f} s; the rest of the process (jaxphong's Python, "
          f"the programs' runs): {process - floor_s - solve:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
