"""What a new process compiles: programs, and the seconds of tracing, lowering and XLA.

    python -m benchmarks.compile_parts [--cache DIR] [--size 256]

In one fresh process (run it twice with the same `--cache` to see a warm cache): render
the shipped spot example eagerly (`jp.render`), then fit k_d, k_s and shininess to that
image from a guess (`fitting.fit`, Levenberg-Marquardt), then fit a second target of
another camera and material (a different covered-pixel count). For each step it prints
how many programs JAX compiled (or loaded from the cache) and the seconds JAX spent
tracing, lowering to MLIR and compiling with XLA (or loading), from JAX's monitoring
events, with the programs that cost most. Nothing here is timed by hand but the totals.
"""

from __future__ import annotations

import argparse
import collections
import time

_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
           "/jax/core/compile/backend_compile_duration": "compile"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cache", help="compilation cache directory (default: none)")
    parser.add_argument("--size", type=int, default=256)
    args = parser.parse_args()
    start = time.perf_counter()
    import jax
    import numpy as np

    records = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, fun_name="?", **_: records.append((_EVENTS[event], fun_name, seconds))
        if event in _EVENTS else None)
    import equinox as eqx

    import fitting
    import jaxphong as jp
    print(f"imports: {time.perf_counter() - start:.2f} s")
    if args.cache:
        jp.enable_cache(args.cache)

    truth = jp.load_scene(jp.example_path("spot.json")).replace(width=args.size, height=args.size)
    other = truth.replace(camera=eqx.tree_at(lambda c: c.eye, truth.camera,
                                             jax.device_put(np.array([2.1, 1.3, 3.6], np.float32))),
                          material=jp.Material(ambient=truth.material.ambient, diffuse=[0.3, 0.5, 0.6, 1],
                                               specular=[0.4, 0.4, 0.4, 1], shininess=25.0))
    guess = lambda s: s.replace(material=jp.Material(ambient=s.material.ambient, diffuse=[0.5, 0.5, 0.5, 1],
                                                     specular=[0.2, 0.2, 0.2, 1], shininess=10.0))
    steps = [("render (eager)", lambda: np.asarray(jp.render(jp.simplify(truth)))),
             ("fit", lambda: fitting.fit(guess(truth), np.asarray(jp.render(jp.simplify(truth))), "kd,ks,shininess")),
             ("fit, other camera", lambda: fitting.fit(guess(other), np.asarray(jp.render(jp.simplify(other))),
                                                       "kd,ks,shininess"))]
    for name, step in steps:
        first = len(records)
        wall = time.perf_counter()
        step()
        wall = time.perf_counter() - wall
        mine = records[first:]
        totals = collections.Counter()
        per_program = collections.Counter()
        for kind, fun, seconds in mine:
            totals[kind] += seconds
            per_program[fun] += seconds
        n = sum(1 for kind, _, _ in mine if kind == "compile")
        print(f"{name}: {wall:.2f} s wall; {n} programs; trace {totals['trace']:.2f} s, lower "
              f"{totals['lower']:.2f} s, XLA compile or cache load {totals['compile']:.2f} s "
              "(nested traces are counted in each)")
        top = ", ".join(f"{fun} {sec:.2f}" for fun, sec in per_program.most_common(6))
        print(f"  costliest: {top}")
    print(f"total: {time.perf_counter() - start:.2f} s")


if __name__ == "__main__":
    main()
