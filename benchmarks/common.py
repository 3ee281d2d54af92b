"""Helpers shared by the benchmark sections: timing, the machine line, tables, CSVs.

Nothing here imports JAX, so the Mesa worker and small tools can use it too.
"""

from __future__ import annotations

import csv
import math
import os
import platform
import signal
import statistics
import subprocess
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def median_time(f, repeats: int, warmup: int = 2, min_seconds: float = 0.0,
                max_repeats: int = 500) -> tuple[float, float, list[float]]:
    """(first-call seconds, median seconds of the further timed calls, all those times).

    The first call is timed apart: for a jitted function it is compilation plus one run.
    Then `warmup` untimed calls: the first few warm calls of an XLA CPU executable run
    up to 1.7x slower (suzanne 128: 5.2 ms falling to 3.0 ms over five calls). Then at
    least `repeats` timed calls, and more until they add up to `min_seconds` (at most
    `max_repeats`): on a shared machine the median of five 3 ms calls moves by ~20%
    from run to run, the median of a second's worth by a few percent.
    """
    t = time.perf_counter()
    f()
    first = time.perf_counter() - t
    for _ in range(warmup):
        f()
    times = []
    while len(times) < repeats or (sum(times) < min_seconds and len(times) < max_repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return first, statistics.median(times), times


def spread(times_s: list[float]) -> str:
    """'p25-p75' of a list of seconds, in milliseconds: the figure beside a median."""
    q = statistics.quantiles(times_s, n=4) if len(times_s) > 1 else [times_s[0]] * 3
    return f"{1e3 * q[0]:.3g}-{1e3 * q[2]:.3g}"


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def memory_gib() -> float:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return float("nan")


def machine() -> dict:
    import jax  # only the driver calls this

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "usable_cores": usable,
            "memory_gib": round(memory_gib(), 1), "python": platform.python_version(),
            "jax": jax.__version__, "jax_backend": jax.default_backend(),
            "os": f"{platform.system()} {platform.release()}"}


def machine_line(m: dict) -> str:
    return (f"machine: {m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), {m['memory_gib']} GiB; "
            f"{m['os']}; Python {m['python']}; jax {m['jax']} ({m['jax_backend']})")


def fmt(x, spec: str = ".1f", missing: str = "-") -> str:
    """Format a number, or `missing` for None / NaN; strings pass through."""
    if x is None:
        return missing
    if isinstance(x, str):
        return x
    if isinstance(x, float) and math.isnan(x):
        return missing
    return format(x, spec)


def table(rows: list[list], header: list[str], align: str | None = None) -> str:
    """A plain text table; `align` is a string of 'l'/'r' per column (default: first left)."""
    cells = [[str(c) for c in header]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    align = align or "l" + "r" * (len(header) - 1)
    out = []
    for k, r in enumerate(cells):
        out.append("  ".join(c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(r, widths, align)))
        if k == 0:
            out.append("  ".join("-" * w for w in widths))
    return "\n".join(out)


class Tee:
    """Print and keep every line (for a report file written at the end)."""

    def __init__(self):
        self.lines = []

    def __call__(self, *parts):
        line = " ".join(str(p) for p in parts)
        print(line, flush=True)
        self.lines.append(line)


def write_csv(path: str, rows: list[dict]) -> None:
    """Rows of dicts to CSV; columns in first-seen order over all rows."""
    fields: list[str] = []
    for r in rows:
        for k in r:
            if k not in fields:
                fields.append(k)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})


def ratio(a, b):
    """a / b, or None when either is missing or b is zero."""
    if a is None or b is None or not b or (isinstance(a, float) and math.isnan(a)) or (
            isinstance(b, float) and math.isnan(b)):
        return None
    return a / b


def run_command(cmd: list[str], timeout_s: float, **kwargs):
    """Run `cmd` in its own process group; (returncode, stdout, stderr), or None on timeout.

    On timeout the whole group is killed, so that a peer's own child processes (the
    jaxrenderer peer runs its work in one) do not outlive it.
    """
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, **kwargs)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.communicate()
        return None
    return proc.returncode, out, err
