"""Where the test suite's time goes: wall, XLA compiling and JAX tracing, per test and per file.

    python -m benchmarks.suite_profile [--top 25] [--raw FILE] [PYTEST ARGS ...]

Runs `python -m pytest` (the README's command, with any PYTEST ARGS, e.g. a file or
`-k mesa`) with this module as a pytest plugin. The plugin listens to JAX's monitoring
events in each pytest worker (`/jax/core/compile/backend_compile_duration`, and the
trace and lowering events `jaxpr_trace_duration`, `jaxpr_to_mlir_module_duration`) and
writes one JSON line per test: its wall time, the seconds XLA compiled and JAX traced
and lowered in it, the number of compilations, and the compilations and seconds of each
program by name. The summary prints the totals, the files by time, the programs by
compile time and the slowest tests. Time in processes a test starts (the CLI, notebook
kernels) counts as that test's wall time only: their compiling is not seen.

A run's compilation cache is the suite's own (`.pytest_cache/jaxphong-compilation`): clear
it (`rm -rf .pytest_cache`) to profile a fresh clone's run.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time

_OUT = "JAXPHONG_SUITE_PROFILE"  # the plugin's output path prefix (one file per worker)
_COMPILE = "/jax/core/compile/backend_compile_duration"
_TRACE = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration")
_spans: list = []
_listening: list = []


def _record(event: str, duration: float, fun_name: str = "?", **_) -> None:
    if event == _COMPILE:
        _spans.append(("compile", duration, fun_name))
    elif event in _TRACE:
        _spans.append(("trace", duration, fun_name))


try:  # the plugin half: imported by pytest (`-p benchmarks.suite_profile`)
    import pytest

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        if _OUT not in os.environ:
            yield
            return
        if not _listening:
            import jax
            jax.monitoring.register_event_duration_secs_listener(_record)
            _listening.append(True)
        first, start = len(_spans), time.perf_counter()
        yield
        spans = _spans[first:]
        programs: dict = {}  # name -> [compilations, seconds]
        for kind, duration, name in spans:
            if kind == "compile":
                programs.setdefault(name, [0, 0.0])
                programs[name][0] += 1
                programs[name][1] += duration
        line = {"test": item.nodeid, "wall": time.perf_counter() - start,
                "compile": sum(s for _, s in programs.values()),
                "compilations": sum(n for n, _ in programs.values()),
                "trace": sum(d for k, d, _ in spans if k == "trace"), "programs": programs}
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(f"{os.environ[_OUT]}.{worker}.jsonl", "a") as f:
            f.write(json.dumps(line) + "\n")
except ImportError:  # pytest is a test extra: the summary half needs none of it
    pass


def summary(lines: list[dict], top: int) -> str:
    total = {k: sum(x[k] for x in lines) for k in ("wall", "compile", "trace", "compilations")}
    out = [f"{len(lines)} tests: {total['wall']:.0f} s of test time (all workers), {total['compile']:.0f} s "
           f"XLA compiling ({total['compilations']} compilations), {total['trace']:.0f} s tracing and lowering"]
    files = collections.defaultdict(lambda: collections.Counter())
    for x in lines:
        f = files[x["test"].split("::")[0]]
        for k in ("wall", "compile", "trace"):
            f[k] += x[k]
        f["tests"] += 1
    out.append("\nfile                                   tests   wall s  compile s  trace s")
    for name, f in sorted(files.items(), key=lambda kv: -kv[1]["wall"]):
        out.append(f"{name:38s} {f['tests']:5d} {f['wall']:8.1f} {f['compile']:10.1f} {f['trace']:8.1f}")
    programs = collections.defaultdict(lambda: [0, 0.0])
    for x in lines:
        for name, (count, seconds) in x.get("programs", {}).items():
            programs[name][0] += count
            programs[name][1] += seconds
    out.append(f"\nprograms by XLA compile time (top {top})        compilations  compile s")
    for name, (count, seconds) in sorted(programs.items(), key=lambda kv: -kv[1][1])[:top]:
        out.append(f"{name[:50]:50s} {count:8d} {seconds:10.1f}")
    out.append(f"\nslowest {top} tests                                                  wall s  compile s  trace s")
    for x in sorted(lines, key=lambda x: -x["wall"])[:top]:
        out.append(f"{x['test'][:66]:66s} {x['wall']:6.1f} {x['compile']:10.1f} {x['trace']:8.1f}")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--top", type=int, default=25, help="how many of the slowest tests to list")
    ap.add_argument("--raw", metavar="FILE", help="also write every test's record, one JSON line each, to FILE")
    args, pytest_args = ap.parse_known_args()
    with tempfile.TemporaryDirectory() as folder:
        prefix = os.path.join(folder, "profile")
        start = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "benchmarks.suite_profile", *pytest_args],
                           env=dict(os.environ, **{_OUT: prefix}))
        wall = time.perf_counter() - start
        lines = []
        for name in sorted(os.listdir(folder)):
            with open(os.path.join(folder, name)) as f:
                lines += [json.loads(line) for line in f]
    if args.raw:
        with open(args.raw, "w") as f:
            f.writelines(json.dumps(line) + "\n" for line in lines)
    print(f"\npytest exited {r.returncode} after {wall:.0f} s wall")
    print(summary(lines, args.top) if lines else "no test ran")
    return r.returncode


if __name__ == "__main__":
    sys.exit(main())
