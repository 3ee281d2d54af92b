"""Whole-process wall times: what a user waits for, from the shell prompt back to the prompt.

    python -m benchmarks.process_times [--out results] [--repeats 3] [--no-peers] [--timeout 900] [--only TEXT]

Every figure is one fresh subprocess timed from the outside (time.perf_counter around
subprocess.run): interpreter start-up, imports, reading the inputs, tracing, XLA compilation
or loading from the compilation cache, the work itself and writing the output are all
included. Each case runs --repeats times; the table gives the median, min and max.

Cases
  - jaxphong render: `jaxphong render --out X.png` of the shipped spot example.
  - jaxphong fit: `jaxphong fit --scene S.json --target T.png --free kd,ks,shininess --out R.json`,
    the spot example at 256x256. Every run (cold, the warm cache's filling run, warm) fits a
    scene of its own: the camera eye moved a little further out and the true and initial
    diffuse colours changed per run, so that no fit's covered-pixel count or values are
    those of a fit before it (a warm run must reuse programs across problems, not replay
    one). Scene JSONs (absolute mesh paths) and targets are written to a temp folder first;
    the targets are rendered by `jaxphong render` with a cache folder of their own, untimed.
  - jaxphong demo: `jaxphong demo --out DIR`.
  - jaxphong diffuse fit: the diffuse-colour fit of benchmarks.fits.diffuse_rows as a whole
    process, `python -c` that builds scenes.diffuse_scene(256, 4), renders the target and calls
    fitting.fit(guess, target, "kd") once (with jaxphong.enable_cache(), as the CLI does).
  - DEODR and Mitsuba 3: `.peers/<peer>/bin/python benchmarks/peers/<peer>_peer.py fit NPZ
    --repeats 1 --max-iters 500 ...` on the same problem (scenes.export_npz of
    scenes.diffuse_scene(256, 4)), as diffuse_rows runs them but with their side timings cut
    to one sample (DEODR --samples 1, Mitsuba --timing-reps 1; Mitsuba --spp 4). Each peer
    process still renders its target and runs one untimed warm-up fit before its timed fit,
    so a peer process holds two fits (jaxphong's process one).

Cold and warm
  - cold: an empty cache folder per run: JAXPHONG_CACHE_DIR for jaxphong (its compiled XLA
    programs), DRJIT_CACHE_DIR for Mitsuba (Dr.Jit's kernel cache; by default $HOME/.drjit),
    HOME for DEODR (DEODR compiles nothing at run time: its C++ core ships compiled in the
    wheel, so its cold and warm runs differ only in an empty HOME).
  - warm: one folder, filled by one untimed run first, then the timed runs.
  The OS file cache and Python's bytecode caches are warm in both.

solve_s is each program's own timing of its fit, median over the runs: jaxphong's
result.json "seconds" (compile_s: "compile_seconds", trace_s: "trace_seconds"); the peers'
fit.seconds_to_1e-3 (their timed fit; Mitsuba's compile_s is its JSON's compile_s, the
warm-up fit's time to 1e-2, compilation or cache loading included).

Writes OUT/process_times.csv and OUT/process_times.txt (the printed table). A peer that is
not installed or fails is a row with skipped = the reason; it never stops the run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from . import peer_runner
from .common import REPO, Tee, fmt, machine, machine_line, table, write_csv

SPOT = os.path.join(REPO, "jaxphong", "examples", "spot.json")
FREE = "kd,ks,shininess"
TIMEOUT_S = 900.0

# The jaxphong diffuse-colour fit of benchmarks.fits.diffuse_rows, as a whole process.
DIFFUSE_FIT = """\
import json, sys
import numpy as np
import jaxphong as jp, fitting
from benchmarks import scenes
jp.enable_cache()
truth = scenes.diffuse_scene(256, 4)
guess = scenes.diffuse_scene(256, 4, diffuse=scenes.DIFFUSE_INIT)
target = np.asarray(jp.jit(jp.render)(jp.simplify(truth)))
r = fitting.fit(guess, target, "kd")
err = float(np.max(np.abs(np.asarray(r.params["material.diffuse"]) - np.asarray(scenes.DIFFUSE_TRUE))))
json.dump({"status": r.status, "steps": r.steps, "seconds": r.seconds, "compile_seconds": r.compile_seconds,
           "trace_seconds": r.trace_seconds, "final_error": err}, open(sys.argv[1], "w"))
"""

EXPORT_NPZ = """\
import sys
from benchmarks import scenes
scenes.export_npz(scenes.diffuse_scene(256, 4), sys.argv[1])
"""


def jaxphong_cmd() -> list[str]:
    """The `jaxphong` entry point beside this interpreter, else `python -m fitting.cli`."""
    exe = os.path.join(os.path.dirname(sys.executable), "jaxphong")
    return [exe] if os.access(exe, os.X_OK) else [sys.executable, "-m", "fitting.cli"]


def child_env(**over) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("JAXPHONG_CACHE", "JAXPHONG_CACHE_DIR", "DRJIT_CACHE_DIR")}
    env.update(over)
    return env


def run_once(cmd: list[str], env: dict, timeout_s: float) -> dict:
    """One process, timed from the outside: {"seconds", "rc" (None on timeout), "stdout", "stderr"}."""
    t = time.perf_counter()
    try:
        p = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout_s)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired:
        rc, out, err = None, "", f"timed out after {timeout_s:.0f} s"
    except OSError as e:
        rc, out, err = -1, "", str(e)
    return {"seconds": time.perf_counter() - t, "rc": rc, "stdout": out or "", "stderr": err or ""}


def last_line(done: dict) -> str:
    lines = (done["stderr"].strip() or done["stdout"].strip()).splitlines()
    return lines[-1][:200] if lines else "no output"


def files_under(path: str) -> int:
    return sum(len(files) for _, _, files in os.walk(path))


def read_json(path: str | None) -> dict:
    if not path:
        return {}
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return {}


def median_or_none(values):
    values = [v for v in values if isinstance(v, (int, float))]
    return statistics.median(values) if values else None


def measure(case: dict, repeats: int, tmp: str, timeout_s: float, log) -> list[dict]:
    """The cold row and the warm row of one case.

    case: tool, what (short label), command (shown in the CSV), make(i) -> (cmd, json path
    or None) for run index i (cold 0..R-1, filling run R, warm R+1..2R), cache_env(folder)
    -> env overrides, solve(json) -> {solve_s, compile_s, trace_s}, ok_codes, notes.
    """
    rows = []
    base = {"tool": case["tool"], "what": case["what"], "command": case["command"]}

    def timed(i, folder):
        cmd, out_json = case["make"](i)
        done = run_once(cmd, child_env(**case["cache_env"](folder)), timeout_s)
        done["result"] = read_json(out_json)
        return done

    def row(cache, runs, extra_note=""):
        bad = [r for r in runs if r["rc"] not in case["ok_codes"]]
        times = [r["seconds"] for r in runs]
        solves = [case["solve"](r["result"]) for r in runs]
        out = {**base, "cache": cache, "repeats": len(runs), "median_s": statistics.median(times),
               "min_s": min(times), "max_s": max(times),
               "solve_s": median_or_none([s.get("solve_s") for s in solves]),
               "compile_s": median_or_none([s.get("compile_s") for s in solves]),
               "trace_s": median_or_none([s.get("trace_s") for s in solves]),
               "exit_codes": " ".join(str(r["rc"]) for r in runs), "times_s": " ".join(f"{t:.2f}" for t in times),
               "skipped": (f"failed (exit {bad[0]['rc']}): {last_line(bad[0])}" if bad else None),
               "notes": "; ".join(n for n in (case.get("notes"), extra_note) if n)}
        log(f"  {case['tool']} {case['what']} {cache}: median {out['median_s']:.2f} s (times {out['times_s']})"
            + (f"  SKIPPED {out['skipped']}" if bad else ""))
        return out

    # Cold: a new empty cache folder per run.
    cold, seen = [], []
    for i in range(repeats):
        folder = tempfile.mkdtemp(prefix="cold-", dir=tmp)
        cold.append(timed(i, folder))
        seen.append(files_under(folder))
        if cold[-1]["rc"] not in case["ok_codes"]:
            break  # the rest would fail the same way
    rows.append(row("cold", cold, f"cache files after a cold run: {seen[0]}"))
    if rows[-1]["skipped"]:
        rows.append({**base, "cache": "warm", "skipped": "not run: the cold run failed"})
        return rows
    # Warm: one folder, filled by an untimed run, then the timed runs.
    folder = tempfile.mkdtemp(prefix="warm-", dir=tmp)
    fill = timed(repeats, folder)
    if fill["rc"] not in case["ok_codes"]:
        rows.append({**base, "cache": "warm", "skipped": f"filling run failed (exit {fill['rc']}): {last_line(fill)}"})
        return rows
    filled = files_under(folder)
    warm = [timed(repeats + 1 + i, folder) for i in range(repeats)]
    rows.append(row("warm", warm, f"filling run {fill['seconds']:.1f} s left {filled} cache files"))
    return rows


def jaxphong_solve(res: dict) -> dict:
    return {"solve_s": res.get("seconds"), "compile_s": res.get("compile_seconds"), "trace_s": res.get("trace_seconds")}


def fit_scenes(tmp: str, count: int, log) -> list[tuple[str, str]]:
    """(guess scene JSON, target PNG) for run indices 0..count-1: each its own eye and colours."""
    with open(SPOT) as fh:
        spot = json.load(fh)
    spot["mesh"]["path"] = os.path.abspath(os.path.join(os.path.dirname(SPOT), spot["mesh"]["path"]))
    folder = os.path.join(tmp, "fit-scenes")
    os.makedirs(folder)
    cache = os.path.join(tmp, "target-cache")  # the targets' renders compile apart from every timed run
    out = []
    t = time.perf_counter()
    for i in range(count):
        truth = json.loads(json.dumps(spot))
        e = truth["camera"]["eye"]
        truth["camera"]["eye"] = [e[0] + 0.06 * i, e[1] - 0.03 * i, e[2] + 0.08 * i]
        truth["material"]["diffuse"] = [0.7 - 0.02 * i, 0.35 + 0.015 * i, 0.2 + 0.01 * i, 1]
        guess = json.loads(json.dumps(truth))
        guess["material"].update(diffuse=[0.4 + 0.01 * i, 0.45, 0.4 - 0.01 * i, 1],
                                 specular=[0.2, 0.2, 0.2, 1], shininess=15 + i)
        paths = [os.path.join(folder, f"{name}_{i}.json") for name in ("truth", "guess")]
        for p, s in zip(paths, (truth, guess)):
            with open(p, "w") as fh:
                json.dump(s, fh, indent=1)
        target = os.path.join(folder, f"target_{i}.png")
        done = run_once(jaxphong_cmd() + ["render", paths[0], "--out", target],
                        child_env(JAXPHONG_CACHE_DIR=cache), TIMEOUT_S)
        if done["rc"] != 0:
            raise RuntimeError(f"rendering target {i} failed: {last_line(done)}")
        out.append((paths[1], target))
    log(f"  {count} fit targets rendered in {time.perf_counter() - t:.1f} s (untimed)")
    return out


def jaxphong_cases(tmp: str, repeats: int, log) -> list[dict]:
    jp = jaxphong_cmd()
    shown = "jaxphong" if len(jp) == 1 else "python -m fitting.cli"
    env = lambda folder: {"JAXPHONG_CACHE_DIR": folder}
    cases = [{"tool": "jaxphong", "what": "render spot", "command": f"{shown} render --out X.png",
              "make": lambda i: (jp + ["render", "--out", os.path.join(tmp, f"render_{i}.png")], None),
              "cache_env": env, "solve": lambda res: {}, "ok_codes": (0,)}]
    try:
        problems = fit_scenes(tmp, 2 * repeats + 1, log)
    except RuntimeError as e:
        problems = None
        cases.append({"tool": "jaxphong", "what": f"fit spot {FREE}", "command": f"{shown} fit ...",
                      "skip": str(e)})
    if problems:
        def make_fit(i):
            out = os.path.join(tmp, f"fit_{i}.json")
            scene, target = problems[i]
            return jp + ["fit", "--scene", scene, "--target", target, "--free", FREE, "--out", out], out
        cases.append({"tool": "jaxphong", "what": f"fit spot 256 {FREE}",
                      "command": f"{shown} fit --scene S.json --target T.png --free {FREE} --out R.json",
                      "make": make_fit, "cache_env": env, "solve": jaxphong_solve, "ok_codes": (0, 3),
                      "notes": "a new eye and new colours every run"})

    def make_demo(i):
        out = os.path.join(tmp, f"demo_{i}")
        return jp + ["demo", "--out", out], os.path.join(out, "result.json")
    cases.append({"tool": "jaxphong", "what": "demo", "command": f"{shown} demo --out DIR", "make": make_demo,
                  "cache_env": env, "solve": jaxphong_solve, "ok_codes": (0, 3)})

    def make_diffuse(i):
        out = os.path.join(tmp, f"diffuse_{i}.json")
        return [sys.executable, "-c", DIFFUSE_FIT, out], out
    cases.append({"tool": "jaxphong", "what": "diffuse fit (sphere 5120, 256)",
                  "command": "python -c: scenes.diffuse_scene(256, 4), render target, fitting.fit(guess, target, 'kd')",
                  "make": make_diffuse, "cache_env": env, "solve": jaxphong_solve, "ok_codes": (0,),
                  "notes": "the process also builds the icosphere and renders the target"})
    return cases


def peer_solve(res: dict) -> dict:
    fit = res.get("fit") or {}
    return {"solve_s": fit.get("seconds_to_1e-3"), "compile_s": res.get("compile_s")}


def peer_cases(tmp: str, log) -> list[dict]:
    npz = os.path.join(tmp, "diffuse_4.npz")
    done = run_once([sys.executable, "-c", EXPORT_NPZ, npz], child_env(JAXPHONG_CACHE="off"), TIMEOUT_S)
    export_failed = None if done["rc"] == 0 else f"exporting the scene failed: {last_line(done)}"
    specs = (("deodr", ["--samples", "1"], lambda folder: {"HOME": folder},
              "DEODR compiles nothing at run time; cold = an empty HOME"),
             ("mitsuba", ["--spp", "4", "--timing-reps", "1"], lambda folder: {"DRJIT_CACHE_DIR": folder},
              "cold = an empty DRJIT_CACHE_DIR (Dr.Jit's kernel cache, default ~/.drjit)"))
    cases = []
    for peer, extra, cache_env, notes in specs:
        python, script = peer_runner.paths(peer)
        args = ["fit", npz, "--repeats", "1", "--max-iters", "500", *extra]
        case = {"tool": peer, "what": "diffuse fit (sphere 5120, 256)",
                "command": f".peers/{peer}/bin/python benchmarks/peers/{peer}_peer.py {' '.join(args)} --out X.json"
                .replace(npz, "NPZ"),
                "cache_env": cache_env, "solve": peer_solve, "ok_codes": (0,),
                "notes": notes + "; the process also renders its target and runs one untimed warm-up fit"}

        def make(i, peer=peer, python=python, script=script, args=args):
            out = os.path.join(tmp, f"{peer}_{i}.json")
            return [python, script, *args, "--out", out], out
        case["make"] = make
        case["skip"] = export_failed or peer_runner.installed(peer)
        cases.append(case)
    return cases


def run(out_dir: str, repeats: int = 3, peers: bool = True, timeout_s: float = TIMEOUT_S, log=print,
        only: str | None = None) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="jaxphong-process-") as tmp:
        cases = jaxphong_cases(tmp, repeats, log)
        if peers:
            cases += peer_cases(tmp, log)
        for case in cases:
            if only is not None and only not in case["what"]:
                continue
            if case.get("skip"):
                log(f"  {case['tool']} {case['what']}: skipped: {case['skip']}")
                rows += [{"tool": case["tool"], "what": case["what"], "command": case["command"], "cache": c,
                          "skipped": case["skip"]} for c in ("cold", "warm")]
                continue
            rows += measure(case, repeats, tmp, timeout_s, log)
    return rows


def report(rows: list[dict]) -> str:
    body = [[r["tool"], r["what"], r["cache"], r.get("repeats") or "-", fmt(r.get("median_s"), ".2f"),
             fmt(r.get("min_s"), ".2f"), fmt(r.get("max_s"), ".2f"), fmt(r.get("solve_s"), ".3f"),
             fmt(r.get("compile_s"), ".2f"), fmt(r.get("trace_s"), ".2f"),
             ("skipped: " + r["skipped"]) if r.get("skipped") else ""] for r in rows]
    text = ["Whole-process wall times (seconds, fresh process each; median, min, max over the runs)",
            table(body, ["tool", "what", "cache", "n", "median", "min", "max", "solve", "compile", "trace", ""],
                  "lllrrrrrrrl"),
            "", "commands:"]
    for r in rows:
        if r["cache"] == "cold":
            text.append(f"  {r['tool']} {r['what']}: {r['command']}")
    return "\n".join(text)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.process_times", description=__doc__.split("\n")[0])
    p.add_argument("--out", default="results", help="folder for process_times.csv / .txt (default: results)")
    p.add_argument("--repeats", type=int, default=3, help="timed processes per case and cache state (default 3)")
    p.add_argument("--no-peers", action="store_true", help="jaxphong only")
    p.add_argument("--timeout", type=float, default=TIMEOUT_S, help="seconds allowed to one process")
    p.add_argument("--only", help="only the cases whose description contains this text (e.g. 'fit spot')")
    a = p.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    log = Tee()
    try:
        log(machine_line(machine()))
    except Exception as e:  # noqa: BLE001 (the machine line is a courtesy)
        log(f"machine: unknown ({e})")
    t = time.perf_counter()
    rows = run(a.out, max(1, a.repeats), not a.no_peers, a.timeout, log, a.only)
    write_csv(os.path.join(a.out, "process_times.csv"), rows)
    log("")
    log(report(rows))
    log(f"\ntotal {time.perf_counter() - t:.0f} s; wrote {os.path.join(a.out, 'process_times.csv')}")
    with open(os.path.join(a.out, "process_times.txt"), "w") as fh:
        fh.write("\n".join(log.lines) + "\n")


if __name__ == "__main__":
    main()
