"""Signals at chosen moments of first runs: how each process ended.

    python -m benchmarks.interrupts [--tries 10] [--fit-at 2,4,6,8] [--many-at 5,9] [--term-at 3,7]

Each try is a fresh `python -m fitting.cli` process on an empty cache folder of its own
(its first run: start-up, reading, tracing, compiling, then solving), sent SIGINT (or
SIGTERM) the given number of seconds after it started:

  - `fit`: the shipped spot example at 256x256, k_d, k_s and shininess free, from another
    material (its target rendered once first, untimed);
  - `fit-many`: a manifest of four such problems.

For each moment it prints how many tries ended with each exit status (negative: killed by
that signal), how many printed a traceback, how many wrote RESULT.json and with which
status, and the longest time from the signal to the end of the process. A clean run is
every try 130 (SIGINT) or 143 (SIGTERM), or 0 where the run finished first, with no
traceback and no signal death.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time


def _problem(folder: str) -> tuple[str, str]:
    """(guess scene, target) files in `folder`."""
    import jaxphong as jp

    with open(jp.example_path("spot.json")) as fh:
        scene = json.load(fh)
    scene["mesh"]["path"] = os.path.join(os.path.dirname(jp.example_path("spot.json")), scene["mesh"]["path"])
    truth, guess = os.path.join(folder, "truth.json"), os.path.join(folder, "guess.json")
    with open(truth, "w") as fh:
        json.dump(scene, fh)
    scene["material"] = {**scene["material"], "diffuse": [0.3, 0.6, 0.5, 1], "specular": [0.15, 0.15, 0.15, 1],
                         "shininess": 10}
    with open(guess, "w") as fh:
        json.dump(scene, fh)
    target = os.path.join(folder, "target.png")
    subprocess.run([sys.executable, "-m", "fitting.cli", "--no-cache", "render", truth, "--out", target],
                   check=True, capture_output=True)
    return guess, target


def _try(argv, delay: float, sig, cwd: str) -> dict:
    cache = tempfile.mkdtemp(prefix="cache-", dir=cwd)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAXPHONG_CACHE", "XDG_CACHE"))}
    env["JAXPHONG_CACHE_DIR"] = cache
    start = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "fitting.cli", *argv], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)
    time.sleep(max(0.0, delay - (time.perf_counter() - start)))
    sent = time.perf_counter()
    p.send_signal(sig)
    _, err = p.communicate()
    ended = time.perf_counter()
    shutil.rmtree(cache, ignore_errors=True)
    return {"code": p.returncode, "traceback": "Traceback" in err, "lines": err.count("\n"),
            "after_s": ended - sent, "stderr": err[-300:]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tries", type=int, default=10)
    ap.add_argument("--fit-at", default="2,4,6,8", help="seconds after the start: SIGINT to jaxphong fit")
    ap.add_argument("--many-at", default="5,9", help="seconds after the start: SIGINT to jaxphong fit-many")
    ap.add_argument("--term-at", default="", help="seconds after the start: SIGTERM to jaxphong fit")
    args = ap.parse_args(argv)
    folder = tempfile.mkdtemp(prefix="jaxphong-interrupts-")
    guess, target = _problem(folder)
    manifest = os.path.join(folder, "many.jsonl")
    with open(manifest, "w") as fh:
        for i in range(4):
            fh.write(json.dumps({"id": f"p{i}", "scene": guess, "target": target}) + "\n")
    cases = [("fit", float(t), signal.SIGINT) for t in args.fit_at.split(",") if t]
    cases += [("fit-many", float(t), signal.SIGINT) for t in args.many_at.split(",") if t]
    cases += [("fit", float(t), signal.SIGTERM) for t in args.term_at.split(",") if t]
    print(f"{'command':9s} {'signal':7s} {'at s':>5s}  {'exit statuses':28s} {'tracebacks':>10s} "
          f"{'results':22s} {'end after s':>11s}")
    clean = True
    for command, at, sig in cases:
        codes, tracebacks, results, longest = collections.Counter(), 0, collections.Counter(), 0.0
        for i in range(args.tries):
            out = os.path.join(folder, f"out-{i}")
            for leftover in (out + ".json", out + ".jsonl"):
                if os.path.exists(leftover):
                    os.unlink(leftover)
            if command == "fit":
                argv_ = ["fit", "--scene", guess, "--target", target, "--free", "kd,ks,shininess",
                         "--out", out + ".json"]
            else:
                argv_ = ["fit-many", manifest, "--out", out + ".jsonl", "--free", "kd,ks,shininess"]
            r = _try(argv_, at, sig, folder)
            codes[r["code"]] += 1
            tracebacks += r["traceback"]
            longest = max(longest, r["after_s"])
            if command == "fit":
                results[json.load(open(out + ".json"))["status"] if os.path.exists(out + ".json") else "none"] += 1
            else:
                lines = open(out + ".jsonl").read().splitlines() if os.path.exists(out + ".jsonl") else []
                results[f"{len(lines)} lines"] += 1
                results["bad input"] += sum('"bad-input"' in x for x in lines)
            if r["code"] not in (0, 128 + sig) or r["traceback"]:
                clean = False
                print(f"    try {i}: exit {r['code']}: {r['stderr']!r}")
        shown = ", ".join(f"{c}: {n}" for c, n in sorted(codes.items()))
        res = ", ".join(f"{k} {n}" for k, n in sorted(results.items()) if n)
        print(f"{command:9s} {signal.Signals(sig).name:7s} {at:5.1f}  {shown:28s} {tracebacks:10d} {res:22s} "
              f"{longest:11.2f}", flush=True)
    shutil.rmtree(folder, ignore_errors=True)
    print("clean" if clean else "NOT clean: see the tries above")
    return 0 if clean else 1


if __name__ == "__main__":
    sys.exit(main())
