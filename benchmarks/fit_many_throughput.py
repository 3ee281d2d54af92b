"""Throughput of `fitting.fit_many` against a loop of `fitting.fit`: fits per second
against batch size and (forced CPU) device count.

    python -m benchmarks.fit_many_throughput [--size 128] [--batches 1,2,4,8,16,32]
        [--vmap-batches 1,2,4,8] [--devices 1,2,4] [--repeats 3] [--out DIR]

Problems: kd, ks and shininess of the spot example (spot.json, gouraud shading) at
SIZE x SIZE, each target rendered from its own material (seeded: kd in [0.2, 0.8], ks
in [0.2, 0.6], shininess in [10, 80]), all fitted from one guess (kd (0.3, 0.6, 0.5),
ks (0.2, 0.25, 0.3), shininess 15: the fits benchmark's).

Timed, both warm (every program compiled by an untimed first call) in one process: the
whole `fit_many(first B problems)` call, and a loop of `fit` over the same B problems;
median over repeats; fits per second = B / median seconds. Beside them each
problem's values against the loop's (the largest absolute difference over every value,
and whether status, steps, unidentified and ok agree). fit_many runs both ways:
batch="vmap" (each step one call for the whole batch) and batch="loop" (one problem
after another through fit's own programs); its default "auto" is the faster on the
backend. batch="vmap" runs only at the sizes of --vmap-batches: each batch size compiles
its own step (and the compacted sizes below it), and on a 2-core CPU the batch-32 programs
take longer to compile than the rest of the run.

Devices: each count of `--devices` runs in its own process with
XLA_FLAGS=--xla_force_host_platform_device_count=N (the flag must precede importing
JAX) and times fit_many (batch="vmap") on the largest of --vmap-batches there. Forced CPU devices share the
machine's cores: this checks that sharding costs little and changes nothing, not
that devices add speed (on a machine of N accelerators each gets its rows).

Writes DIR/fit_many_throughput.csv and, where matplotlib is installed,
DIR/fit_many_throughput.png (fits per second against batch size, a line per device
count and the loop of fit).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from .common import REPO, Tee, fmt, machine, machine_line, table, write_csv

FREE = "kd,ks,shininess"
GUESS = {"kd": (0.3, 0.6, 0.5), "ks": (0.2, 0.25, 0.3), "shininess": 15.0}


def problems(n: int, size: int, seed: int = 0):
    """(guess scene, [n targets], [n true materials as (kd, ks, shininess)])."""
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np

    import jaxphong as jp

    base = jp.load_scene(jp.example_path("spot.json")).replace(shading="gouraud", width=size, height=size)

    def with_material(kd, ks, shininess):
        m = eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), base.material,
                        (jnp.array([*kd, 1.0]), jnp.array([*ks, 1.0]), jnp.asarray(float(shininess))))
        return base.replace(material=m)

    rng = np.random.default_rng(seed)
    truths = [(rng.uniform(0.2, 0.8, 3), rng.uniform(0.2, 0.6, 3), rng.uniform(10, 80)) for _ in range(n)]
    render = jp.jit(jp.render)
    targets = [np.asarray(render(with_material(*t))) for t in truths]
    return with_material(GUESS["kd"], GUESS["ks"], GUESS["shininess"]), targets, truths


def timed(f, repeats: int) -> tuple[float, list[float], object]:
    """(seconds of the first, untimed-for-the-median call; the timed calls; the last
    call's return value)."""
    t = time.perf_counter()
    out = f()
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return first, times, out


def compare(many, loop) -> dict:
    """The largest value difference and how many results agree in status, steps,
    unidentified and ok."""
    import numpy as np
    worst, same = 0.0, 0
    for a, b in zip(many, loop):
        for name in b.params:
            worst = max(worst, float(np.max(np.abs(np.asarray(a.params[name]) - np.asarray(b.params[name])))))
        same += (a.status, a.steps, a.unidentified, a.ok) == (b.status, b.steps, b.unidentified, b.ok)
    return {"max_value_diff": worst, "agree": same, "n": len(loop)}


def worker(size: int, batch: int, repeats: int) -> dict:
    """fit_many on `batch` problems in this process (its forced device count)."""
    import jax

    import fitting
    guess, targets, _ = problems(batch, size)
    first, times, results = timed(lambda: fitting.fit_many([guess] * batch, targets, FREE, batch="vmap"), repeats)
    return {"devices": len(jax.devices()), "batch": batch, "first_s": first, "median_s": statistics.median(times),
            "fits_per_s": batch / statistics.median(times),
            "params": [r.params for r in results], "steps": [r.steps for r in results]}


def in_process(devices: int, size: int, batch: int, repeats: int) -> dict:
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}", JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-m", "benchmarks.fit_many_throughput", "--worker", "--size", str(size),
           "--batches", str(batch), "--repeats", str(repeats)]
    out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(f"{devices}-device worker failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def chart(rows: list[dict], device_rows: list[dict], path: str) -> bool:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(6, 4))
    b = [r["batch"] for r in rows]
    v = [r for r in rows if r["many_fits_per_s"] is not None]
    ax.plot([r["batch"] for r in v], [r["many_fits_per_s"] for r in v], "o-", label="fit_many batch='vmap', 1 device")
    ax.plot(b, [r["many_loop_fits_per_s"] for r in rows], "x-", label="fit_many batch='loop'")
    ax.plot(b, [r["loop_fits_per_s"] for r in rows], "s--", label="loop of fit")
    for d in device_rows:
        ax.plot([d["batch"]], [d["fits_per_s"]], "^", label=f"fit_many batch='vmap', {d['devices']} forced CPU devices")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("problems in the call (batch size)")
    ax.set_ylabel("fits per second (warm)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--batches", default="1,2,4,8,16,32")
    ap.add_argument("--vmap-batches", default="1,2,4,8", help="the batch sizes batch='vmap' runs at")
    ap.add_argument("--devices", default="1,2,4")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None, help="folder for the CSV and the chart")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    vmap_batches = [int(b) for b in args.vmap_batches.split(",")]
    if not set(vmap_batches) <= set(batches):
        # The forced-device runs are compared with this process's vmap run of their size.
        ap.error(f"--vmap-batches {args.vmap_batches}: each must be one of --batches {args.batches}")
    if args.worker:
        print(json.dumps(worker(args.size, batches[-1], args.repeats)))
        return 0

    import fitting
    log = Tee()
    log(machine_line(machine()))
    n = max(batches)
    guess, targets, _ = problems(n, args.size)
    rows, vmapped = [], None
    for b in batches:
        scenes = [guess] * b
        many_first, many_t, many = None, None, None
        if b in vmap_batches:
            many_first, many_t, many = timed(lambda: fitting.fit_many(scenes, targets[:b], FREE, batch="vmap"),
                                             args.repeats)
            if b == max(vmap_batches):
                vmapped = many
        loop_mode_first, loop_mode_t, looped = timed(
            lambda: fitting.fit_many(scenes, targets[:b], FREE, batch="loop"), args.repeats)
        loop_first, loop_t, loop = timed(lambda: [fitting.fit(guess, t, FREE) for t in targets[:b]], args.repeats)
        m = statistics.median(many_t) if many_t else None
        fz, lp = statistics.median(loop_mode_t), statistics.median(loop_t)
        rows.append({"batch": b, "many_s": m, "many_loop_s": fz, "loop_s": lp, "many_first_s": many_first,
                     "many_fits_per_s": b / m if m else None, "many_loop_fits_per_s": b / fz,
                     "loop_fits_per_s": b / lp, "speedup": lp / m if m else None,
                     "loop_speedup": lp / fz, "steps_mean": statistics.mean(r.steps for r in loop),
                     **compare(many if many else looped, loop)})
        log(f"  batch {b}: fit_many vmap {fmt(m, '.3f')} s, fit_many loop {fz:.3f} s, loop of fit {lp:.3f} s")
    log(f"\nfit_many against a loop of fit: spot example {args.size}x{args.size} gouraud, {FREE}, "
        f"warm, median of {args.repeats}")
    log(table([[r["batch"], fmt(r["many_fits_per_s"], ".2f"), fmt(r["many_loop_fits_per_s"], ".2f"),
                fmt(r["loop_fits_per_s"], ".2f"), fmt(r["speedup"], ".2f"), fmt(r["loop_speedup"], ".2f"),
                fmt(r["steps_mean"], ".1f"),
                f"{r['max_value_diff']:.1e}", f"{r['agree']}/{r['n']}", fmt(r["many_first_s"], ".1f")] for r in rows],
              ["batch", "vmap fits/s", "fit_many loop fits/s", "loop of fit fits/s", "vmap speedup",
               "fit_many loop speedup", "steps", "max |diff|",
               "same status/steps", "first call s"]))
    device_rows = []
    for d in [int(x) for x in args.devices.split(",")]:
        rec = in_process(d, args.size, max(vmap_batches), args.repeats)
        worst = max(abs(a - b) for pa, pb in zip(rec["params"], [r.params for r in vmapped]) for k in pb
                    for a, b in zip(pa[k], pb[k]))
        rec["max_value_diff_vs_1"] = worst
        device_rows.append(rec)
    log(f"\nfit_many (vmap) of {max(vmap_batches)} problems, forced CPU devices (each in its own process; the devices share "
        f"{os.cpu_count()} cores)")
    log(table([[r["devices"], fmt(r["fits_per_s"], ".2f"), fmt(r["median_s"], ".3f"), fmt(r["first_s"], ".1f"),
                f"{r['max_value_diff_vs_1']:.1e}"] for r in device_rows],
              ["devices", "fits/s", "median s", "first call s", "max |diff| vs this process"]))
    best = next((r for r in rows if r["batch"] == 32), None)
    if best is not None and best["speedup"] is not None:
        ok = best["speedup"] >= 5 and best["max_value_diff"] <= 1e-5
        log(f"\nbar: 32 problems, >= 5x the loop's throughput, every value within 1e-5: "
            f"x{best['speedup']:.2f}, max |diff| {best['max_value_diff']:.1e}: {'met' if ok else 'missed'}")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        write_csv(os.path.join(args.out, "fit_many_throughput.csv"),
                  rows + [{k: v for k, v in r.items() if k not in ("params", "steps")} for r in device_rows])
        png = os.path.join(args.out, "fit_many_throughput.png")
        log(f"wrote {png}" if chart(rows, device_rows, png) else "matplotlib not installed: no chart")
    return 0


if __name__ == "__main__":
    sys.exit(main())
