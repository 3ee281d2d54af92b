"""Speed against accuracy of `fitting.fit` (issue 6, part 1): a sweep over solvers,
resolutions, precisions, tolerances and coarse-to-fine, on the six problems of
`benchmarks.suite` (known truths, targets rendered by jaxphong itself).

    python -m benchmarks.speed_accuracy [--quick] [--out results] [--repeats 2] [--resume]
    python -m benchmarks.speed_accuracy --replot results/speed_accuracy.csv

Writes under OUT:
  speed_accuracy.csv              one row per fit: every field of `suite.run`'s record
                                  (problem, solver, size, dtype, status, ok, steps, solve_s,
                                  compile_s, wall_s, param_error, stated_error, image_rmse,
                                  unidentified, warnings, rtol, atol, max_steps,
                                  coarse_to_fine, learning_rate) plus part (which part of
                                  the grid),
                                  make_s (building the problem, once per problem/size/dtype,
                                  on its first row), overhead_s, solve_s_runs (every run's
                                  solve time), repeat_note, memory_maps (the process's
                                  memory mappings after the fit) and error (an exception text).
                                  The CSV is rewritten after every fit: a crash keeps the rows.
  speed_accuracy.png              parameter error against solve time, log-log, every run,
                                  colour = solver, marker = resolution, hollow = float64,
                                  black ring = coarse-to-fine; Pareto front as a step line.
  speed_accuracy_rmse.png         the same for the image RMSE of the fitted render.
  speed_accuracy_by_problem.png   parameter error against solve time, one panel per
                                  problem, each with its own Pareto front.
  speed_accuracy.txt              everything printed (a --replot writes
                                  speed_accuracy_replot.txt instead).
and prints: a per-solver summary (median solve time, median error, fraction "ok"), the
Pareto-front runs, the fits that claim success with a wrong answer, the precision,
tolerance and coarse-to-fine comparisons, and a recommendation of defaults per resolution
(the fastest setting that reaches param_error < 1e-3 in at least 5 of the 6 problems).

What is timed (all from `fitting.FitResult`, through `suite.run`):
  solve_s    the solver loop only, after compilation: the x axis of the charts.
  compile_s  compiling the solver's init and step and one warm-up step (for coarse-to-fine,
             both stages). A new (problem, size, dtype, solver, tolerance) compiles anew.
  wall_s     the whole `fitting.fit` call; overhead_s = wall_s - solve_s - compile_s is the
             rest: rasterising the targets (compiled once per problem, size and dtype), the
             identifiability Jacobian and building the problem.
Excluded: making the problem (rendering the targets, reported as make_s) and the image
RMSE evaluation (a render of the fit, after `fitting.fit` returns).
Accuracy: param_error = max over free components of |est - true| / max(|true|, 0.05)
(`suite.Case.error`); image_rmse = RMSE of the fitted render against the target over
covered pixels. On the charts and the Pareto front, errors below FLOOR (1e-9), exact zeros
included, are drawn at FLOOR so that log axes show them (float64 fits reach 1e-15; no use
of these images needs better than 1e-9, and the CSV keeps the exact values).
Solve times are the shortest of REPEATS (2) runs of each fit (the repeat is compiled
already; steps and errors are identical), except Adam's, whose many steps average the
noise of a shared machine already; compile_s, wall_s and overhead_s are the first run's.

The grid. Compilation dominates the cost (each new problem/size/dtype compiles the
rasteriser and the evaluation renders, about 15-25 s with its first fit; each new
solver or tolerance compiles its step, about 3-6 s), so not every axis is crossed with
every other:
  grid       every solver x 64, 128, 256, 512 x the six problems, float32, the default
             tolerances rtol 1e-4 / atol 1e-6 (120 fits);
  float64    lm, gauss-newton, dogleg, bfgs at 128, default tolerances, and lm with the
             loose and tight tolerances (36 fits);
  tolerance  lm, dogleg, bfgs at 128, float32, rtol/atol (1e-3, 1e-5) and (1e-6, 1e-8)
             (36 fits; the default is in the grid);
  coarse_to_fine  lm at 256 and 512, float32, default tolerances (12 fits; the plain fits
             are in the grid).
Solvers other than Adam get the library's max_steps (100). Adam gets ADAM_STEPS (500) at
the library's learning rate 0.02: it mostly stops at that cap without converging, which is
a finding about Adam, not an error of the sweep. The full run (204 fits, 30 problem
builds) took 27 minutes on 2 cores with light other load, and about 36 under heavy load;
the "sweep took" line it prints says how long it took. --quick: two problems
(spot-gouraud-point, teapot-flat-spot) at 64 and 128, every solver (Adam 200 steps),
float64, a tight tolerance and coarse-to-fine on a few: 28 fits, about 4 minutes.
--resume keeps the fits already in OUT/speed_accuracy.csv (it is rewritten after every
fit) and runs the rest; --replot CSV redraws the charts and summary without fitting.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import math
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import fitting

from . import common, suite
from .common import fmt, table

FLOOR = 1e-9            # errors below this (exact zeros included) are drawn here on log axes
REPEATS = 2             # solve time: the shortest of this many runs of each fit (not Adam)
GOOD = 1e-3             # param_error below which a fit counts as accurate
TIE = 1.25              # solve times within this factor of the fastest are reported as ties
DEFAULT_TOL = (1e-4, 1e-6)
TOLERANCES = ((1e-3, 1e-5), DEFAULT_TOL, (1e-6, 1e-8))
ADAM_STEPS = 500
MAX_STEPS = 100         # the library's default for the other solvers

FULL = {
    "problems": suite.NAMES, "sizes": (64, 128, 256, 512), "solvers": fitting.SOLVERS,
    "adam_steps": ADAM_STEPS,
    "f64_sizes": (128,), "f64_solvers": ("lm", "gauss-newton", "dogleg", "bfgs"), "f64_tol_solvers": ("lm",),
    "tol_sizes": (128,), "tol_solvers": ("lm", "dogleg", "bfgs"), "tolerances": TOLERANCES,
    "c2f_sizes": (256, 512), "c2f_solvers": ("lm",),
}
QUICK = {
    "problems": ("spot-gouraud-point", "teapot-flat-spot"), "sizes": (64, 128), "solvers": fitting.SOLVERS,
    "adam_steps": 200,
    "f64_sizes": (64,), "f64_solvers": ("lm", "bfgs"), "f64_tol_solvers": (),
    "tol_sizes": (64,), "tol_solvers": ("lm",), "tolerances": (DEFAULT_TOL, (1e-6, 1e-8)),
    "c2f_sizes": (128,), "c2f_solvers": ("lm",),
}


def plan(grid: dict) -> list[dict]:
    """Every fit to run, as dicts of problem, size, dtype, solver, rtol, atol,
    coarse_to_fine, part; ordered by (dtype, size, problem) so that each problem is made
    once and every fit on it reuses its compiled rasteriser."""
    specs, seen = [], set()

    def add(part, problem, size, dtype, solver, tol, c2f):
        key = (problem, size, dtype, solver, tol, c2f)
        if key not in seen:  # a setting shared by two parts runs once
            seen.add(key)
            specs.append({"part": part, "problem": problem, "size": size, "dtype": dtype, "solver": solver,
                          "rtol": tol[0], "atol": tol[1], "coarse_to_fine": c2f})

    for p in grid["problems"]:
        for size in grid["sizes"]:
            for s in grid["solvers"]:
                add("grid", p, size, "float32", s, DEFAULT_TOL, False)
            if size in grid["tol_sizes"]:
                for s in grid["tol_solvers"]:
                    for tol in grid["tolerances"]:
                        add("tolerance", p, size, "float32", s, tol, False)
            if size in grid["c2f_sizes"]:
                for s in grid["c2f_solvers"]:
                    add("coarse_to_fine", p, size, "float32", s, DEFAULT_TOL, True)
        for size in grid["f64_sizes"]:
            for s in grid["f64_solvers"]:
                add("float64", p, size, "float64", s, DEFAULT_TOL, False)
            for s in grid["f64_tol_solvers"]:
                for tol in grid["tolerances"]:
                    add("float64", p, size, "float64", s, tol, False)
    order = {n: i for i, n in enumerate(grid["problems"])}
    # float32 and float64 of one problem run back to back, so that a shared machine's
    # load drifting over the sweep does not fall on one precision (stable: keeps solvers)
    specs.sort(key=lambda r: (r["size"], order[r["problem"]], r["dtype"]))
    return specs


def _memory_maps() -> int | None:
    try:
        with open("/proc/self/maps") as fh:
            return sum(1 for _ in fh)
    except OSError:
        return None


def _key(r: dict) -> tuple:
    return (r["problem"], int(r["size"]), r["dtype"], r["solver"], float(r["rtol"]), float(r["atol"]),
            bool(r["coarse_to_fine"]))


def sweep(specs: list[dict], adam_steps: int, log, csv_path: str | None = None, repeats: int = REPEATS,
          done: list[dict] | None = None) -> list[dict]:
    """Run `specs` in order; with `csv_path`, rewrite the CSV after every fit so that a
    crash keeps what was measured. Rows in `done` (a resumed sweep) are kept and their
    fits not run again."""
    rows, start = list(done or []), time.perf_counter()
    have = {_key(r) for r in rows if r["status"] != "error"}
    specs = [sp for sp in specs if _key(sp) not in have]
    current, problem = None, None
    for i, spec in enumerate(specs):
        key = (spec["dtype"], spec["size"], spec["problem"])
        f64 = spec["dtype"] == "float64"
        # Both the problem and every fit on it must be made with x64 on: outside the
        # context, float64 arrays would be silently cut to float32.
        with (jax.enable_x64(True) if f64 else contextlib.nullcontext()):
            make_s = None
            if key != current:
                problem = None  # free the previous problem's arrays first
                # Every compiled XLA CPU executable keeps its LLVM-JIT memory mappings for
                # the life of the process; a sweep of ~200 fits then exceeds Linux's
                # vm.max_map_count (65,530) and XLA fails with "LLVM compilation error:
                # Cannot allocate memory" and a segfault (seen here at fit 136). No
                # executable of one problem is reused by the next (other shapes), so drop
                # them all.
                jax.clear_caches()
                gc.collect()
                t = time.perf_counter()
                problem = suite.make(spec["problem"], spec["size"], dtype=jnp.float64 if f64 else None)
                make_s = time.perf_counter() - t
                current = key
                got = str(problem.guess[0].mesh.vertices.dtype), str(np.asarray(problem.targets[0]).dtype)
                if got != (spec["dtype"], spec["dtype"]):
                    raise RuntimeError(f"{key}: problem made as {got}, expected {spec['dtype']}")
            kw = {"rtol": spec["rtol"], "atol": spec["atol"], "coarse_to_fine": spec["coarse_to_fine"],
                  "max_steps": adam_steps if spec["solver"] == "adam" else MAX_STEPS}
            if spec["solver"] == "adam":
                kw["learning_rate"] = 0.02
            try:
                rec = suite.run(problem, spec["solver"], **kw)
                if rec["dtype"] != spec["dtype"]:
                    raise RuntimeError(f"fit ran in {rec['dtype']}, expected {spec['dtype']}")
                rec["overhead_s"] = rec["wall_s"] - rec["solve_s"] - rec["compile_s"]
                times, rec["repeat_note"] = [rec["solve_s"]], ""
                for _ in range(repeats - 1 if spec["solver"] != "adam" else 0):
                    again = suite.run(problem, spec["solver"], **kw)
                    times.append(again["solve_s"])
                    if (again["steps"], again["param_error"]) != (rec["steps"], rec["param_error"]):
                        rec["repeat_note"] = (f"a repeat took {again['steps']} steps to error "
                                              f"{again['param_error']:.3g}")
                rec["solve_s"] = min(times)
                rec["solve_s_runs"] = " ".join(f"{t:.4f}" for t in times)
                rec["error"] = ""
            except Exception as e:  # one failing fit must not end a long sweep; it is reported
                rec = {"problem": spec["problem"], "solver": spec["solver"], "size": spec["size"],
                       "dtype": spec["dtype"], "status": "error", "ok": False, "param_error": math.nan,
                       "image_rmse": math.nan, **kw, "error": f"{type(e).__name__}: {e}"[:300]}
        rec["part"] = spec["part"]
        rec["make_s"] = make_s
        rec["memory_maps"] = _memory_maps()
        rows.append(rec)
        if csv_path:
            common.write_csv(csv_path, rows)
        log(f"[{i + 1}/{len(specs)} {time.perf_counter() - start:6.0f} s] {rec['problem']:25s} {rec['size']:4d} "
            f"{rec['dtype']} {rec['solver']:12s} tol {rec['rtol']:.0e}/{rec['atol']:.0e}"
            f"{' c2f' if rec['coarse_to_fine'] else '    '}: {rec['status']:9s} {rec.get('steps', '-')!s:>4s} steps "
            f"solve {fmt(rec.get('solve_s'), '.3f')} s compile {fmt(rec.get('compile_s'), '.1f')} s "
            f"err {fmt(rec['param_error'], '.1e')} rmse {fmt(rec['image_rmse'], '.1e')}"
            + (f"  {rec['error']}" if rec.get("error") else ""))
    return rows


# ---------------------------------------------------------------- analysis


def in_plan_order(rows: list[dict]) -> list[dict]:
    """Rows by size, problem (suite order), precision; a resumed sweep appends its rows."""
    order = {n: i for i, n in enumerate(suite.NAMES)}
    return sorted(rows, key=lambda r: (r["size"], order.get(r["problem"], len(order)), r["dtype"]))


def setting(r: dict) -> tuple:
    return (r["solver"], r["dtype"], r["rtol"], r["atol"], bool(r["coarse_to_fine"]))


def setting_label(s: tuple) -> str:
    solver, dtype, rtol, atol, c2f = s
    return f"{solver} {dtype} rtol {rtol:.0e} atol {atol:.0e}" + (" coarse-to-fine" if c2f else "")


def _valid(rows):
    return [r for r in rows if r["status"] != "error"]


def _med(xs):
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return statistics.median(xs) if xs else None


def _good(r) -> bool:
    return r["param_error"] < GOOD


def solver_summary(rows, log) -> None:
    grid = [r for r in _valid(rows) if r["part"] == "grid"]
    sizes = sorted({r["size"] for r in grid})
    out = []
    for s in fitting.SOLVERS:
        rs = [r for r in grid if r["solver"] == s]
        if not rs:
            continue
        out.append([s, len(rs), fmt(_med([r["solve_s"] for r in rs]), ".3f"),
                    fmt(_med([r["compile_s"] for r in rs]), ".1f"), fmt(_med([r["steps"] for r in rs]), ".0f"),
                    fmt(_med([r["param_error"] for r in rs]), ".1e"),
                    f"{sum(r['ok'] for r in rs)}/{len(rs)}", f"{sum(_good(r) for r in rs)}/{len(rs)}"]
                   + [fmt(_med([r["solve_s"] for r in rs if r["size"] == z]), ".3f") for z in sizes])
    log("Per solver, over the float32 grid at the default tolerances (every problem and resolution):")
    log(table(out, ["solver", "runs", "median solve s", "median compile s", "median steps", "median param err",
                    "ok", f"err < {GOOD:g}"] + [f"solve s @{z}" for z in sizes]))


def front_rows(rows, key="param_error"):
    rs = [r for r in _valid(rows) if np.isfinite(r[key])]
    idx = suite.pareto_front([r["solve_s"] for r in rs], [max(r[key], FLOOR) for r in rs])
    return [rs[i] for i in idx]


def print_front(rows, log) -> None:
    log(f"Pareto front of parameter error against solve time, all runs pooled (errors below {FLOOR:g} count as "
        f"{FLOOR:g}):")
    out = [[r["problem"], r["size"], setting_label(setting(r)), r["status"], r["steps"], fmt(r["solve_s"], ".4f"),
            fmt(r["param_error"], ".1e")] for r in front_rows(rows)]
    log(table(out, ["problem", "size", "setting", "status", "steps", "solve s", "param err"]))
    log("Per problem, the settings on that problem's front (fastest first):")
    for p in dict.fromkeys(r["problem"] for r in rows):
        fr = front_rows([r for r in rows if r["problem"] == p])
        log(f"  {p}: " + "; ".join(f"{r['solver']} {r['size']} {r['dtype'][-2:]} {r['rtol']:.0e}"
                                   f"{' c2f' if r['coarse_to_fine'] else ''} ({r['solve_s']:.3f} s, "
                                   f"{r['param_error']:.0e})" for r in fr))


def print_claims(rows, log) -> None:
    v = _valid(rows)
    wrong_ok = [r for r in v if r["ok"] and not _good(r)]
    wrong_conv = [r for r in v if r["status"] == "converged" and not _good(r)]
    missed = [r for r in v if not r["ok"] and _good(r)]
    log(f"Does the result's flag tell the truth? ({len(v)} fits)")
    log(f"  ok but param_error >= {GOOD:g} (a silent wrong answer): {len(wrong_ok)}")
    log(f"  status converged but param_error >= {GOOD:g}: {len(wrong_conv)}")
    for r in wrong_conv[:15]:
        stated = r.get("stated_error")
        log(f"      {r['problem']} {r['size']} {setting_label(setting(r))}: {r['steps']} steps, err {r['param_error']:.2e}"
            + (f" (its own 3-sigma error {float(stated):.1e})" if stated not in (None, "") else "") + f", ok {r['ok']}, "
            f"unidentified [{r['unidentified']}] warnings [{r['warnings'][:90]}]")
    if len(wrong_conv) > 15:
        log(f"      ... and {len(wrong_conv) - 15} more (see the CSV)")
    log(f"  not ok although param_error < {GOOD:g} (a cautious flag): {len(missed)}, of which status: "
        + ", ".join(f"{s} {n}" for s, n in sorted(_count(r["status"] for r in missed).items())))
    errors = [r for r in rows if r["status"] == "error"]
    if errors:
        log(f"  fits that raised: {len(errors)}: " + "; ".join(f"{r['problem']} {r['size']} {r['solver']}: "
                                                                f"{r['error'][:80]}" for r in errors[:5]))


def _count(xs):
    out = {}
    for x in xs:
        out[x] = out.get(x, 0) + 1
    return out


def _pairs(rows, field, a, b):
    """Runs alike in everything but `field`, with `field` == a and == b."""
    def key(r):
        return tuple(r[k] for k in ("problem", "size", "solver", "dtype", "rtol", "atol", "coarse_to_fine")
                     if k != field)
    left = {key(r): r for r in _valid(rows) if r[field] == a}
    return [(left[key(r)], r) for r in _valid(rows) if r[field] == b and key(r) in left]


def print_findings(rows, log) -> list[str]:
    """Precision, tolerance and coarse-to-fine comparisons; returns one-line findings."""
    findings = []
    pairs = _pairs(rows, "dtype", "float32", "float64")
    if pairs:
        ratio = _med([b["solve_s"] / a["solve_s"] for a, b in pairs])
        cratio = _med([b["compile_s"] / a["compile_s"] for a, b in pairs])
        e32, e64 = _med([a["param_error"] for a, _ in pairs]), _med([b["param_error"] for _, b in pairs])
        g32, g64 = sum(_good(a) for a, _ in pairs), sum(_good(b) for _, b in pairs)
        st = _med([b["steps"] - a["steps"] for a, b in pairs])
        line = (f"precision: float64 against float32 on {len(pairs)} matched fits "
                f"(sizes {sorted({a['size'] for a, _ in pairs})}): solve time x{ratio:.2f} (median ratio), compile "
                f"x{cratio:.2f}, steps {st:+.0f} (median difference); median param error {e32:.1e} -> {e64:.1e}; "
                f"error < {GOOD:g} in {g32} -> {g64} of {len(pairs)}")
        log("  " + line)
        out = []
        for solver in dict.fromkeys(a["solver"] for a, _ in pairs):
            ps = [(a, b) for a, b in pairs if a["solver"] == solver]
            for tol in dict.fromkeys((a["rtol"], a["atol"]) for a, _ in ps):
                pt = [(a, b) for a, b in ps if (a["rtol"], a["atol"]) == tol]
                out.append([solver, f"{tol[0]:.0e} / {tol[1]:.0e}", len(pt),
                            fmt(_med([a["solve_s"] for a, _ in pt]), ".3f"), fmt(_med([b["solve_s"] for _, b in pt]), ".3f"),
                            fmt(_med([b["steps"] - a["steps"] for a, b in pt]), "+.0f"),
                            fmt(_med([a["param_error"] for a, _ in pt]), ".1e"),
                            fmt(_med([b["param_error"] for _, b in pt]), ".1e"),
                            f"{sum(_good(a) for a, _ in pt)} -> {sum(_good(b) for _, b in pt)}"])
        log("    " + table(out, ["solver", "rtol / atol", "pairs", "f32 solve s", "f64 solve s", "steps diff",
                                 "f32 err", "f64 err", f"err < {GOOD:g}"]).replace("\n", "\n    "))
        findings.append(line)
    tol = [r for r in _valid(rows) if r["dtype"] == "float32" and not r["coarse_to_fine"]]
    tsizes = {r["size"] for r in rows if r["part"] == "tolerance"}
    tsolvers = {r["solver"] for r in rows if r["part"] == "tolerance"}
    tol = [r for r in tol if r["size"] in tsizes and r["solver"] in tsolvers]
    if tol and len({(r["rtol"], r["atol"]) for r in tol}) > 1:
        out = []
        for t in sorted({(r["rtol"], r["atol"]) for r in tol}, reverse=True):
            rs = [r for r in tol if (r["rtol"], r["atol"]) == t]
            out.append([f"{t[0]:.0e} / {t[1]:.0e}", len(rs), fmt(_med([r["steps"] for r in rs]), ".0f"),
                        fmt(_med([r["solve_s"] for r in rs]), ".3f"), fmt(_med([r["param_error"] for r in rs]), ".1e"),
                        fmt(max(r["param_error"] for r in rs), ".1e"),
                        f"{sum(_good(r) for r in rs)}/{len(rs)}", f"{sum(r['ok'] for r in rs)}/{len(rs)}"])
        log(f"  tolerances (float32, {', '.join(sorted(tsolvers))} at {sorted(tsizes)}):")
        log("    " + table(out, ["rtol / atol", "runs", "median steps", "median solve s", "median err", "worst err",
                                 f"err < {GOOD:g}", "ok"]).replace("\n", "\n    "))
        by = {t: [r for r in tol if (r["rtol"], r["atol"]) == t] for t in {(r["rtol"], r["atol"]) for r in tol}}
        loosest, tightest = max(by), min(by)
        findings.append(
            f"tolerance: rtol/atol {loosest[0]:g}/{loosest[1]:g} reaches err < {GOOD:g} in "
            f"{sum(map(_good, by[loosest]))}/{len(by[loosest])} at median {_med([r['solve_s'] for r in by[loosest]]):.3f} s; "
            f"{tightest[0]:g}/{tightest[1]:g} in {sum(map(_good, by[tightest]))}/{len(by[tightest])} at "
            f"{_med([r['solve_s'] for r in by[tightest]]):.3f} s, median error {_med([r['param_error'] for r in by[loosest]]):.1e}"
            f" -> {_med([r['param_error'] for r in by[tightest]]):.1e}")
    pairs = _pairs(rows, "coarse_to_fine", False, True)
    if pairs:
        log(f"  coarse-to-fine against one full-resolution fit ({len(pairs)} matched fits):")
        out = [[a["problem"], a["size"], a["solver"], f"{a['solve_s']:.3f} -> {b['solve_s']:.3f}",
                f"{a['compile_s']:.1f} -> {b['compile_s']:.1f}", f"{a['wall_s']:.1f} -> {b['wall_s']:.1f}",
                f"{a['steps']} -> {b['steps']}", f"{a['param_error']:.0e} -> {b['param_error']:.0e}"] for a, b in pairs]
        log("    " + table(out, ["problem", "size", "solver", "solve s", "compile s", "wall s", "steps",
                                 "param err"]).replace("\n", "\n    "))
        for size in sorted({a["size"] for a, _ in pairs}):
            ps = [(a, b) for a, b in pairs if a["size"] == size]
            findings.append(
                f"coarse-to-fine at {size}: solve time x{_med([b['solve_s'] / a['solve_s'] for a, b in ps]):.2f}, whole "
                f"fit (wall) x{_med([b['wall_s'] / a['wall_s'] for a, b in ps]):.2f} (median ratios over {len(ps)} "
                f"problems; faster solve in {sum(b['solve_s'] < a['solve_s'] for a, b in ps)}), err < {GOOD:g} in "
                f"{sum(_good(a) for a, _ in ps)} -> {sum(_good(b) for _, b in ps)}")
    adam = [r for r in _valid(rows) if r["solver"] == "adam"]
    if adam:
        findings.append(f"adam ({adam[0]['max_steps']} steps, learning rate {adam[0].get('learning_rate')}): converged in "
                        f"{sum(r['status'] == 'converged' for r in adam)}/{len(adam)}, err < {GOOD:g} in "
                        f"{sum(map(_good, adam))}/{len(adam)}, median error {_med([r['param_error'] for r in adam]):.1e}")
    return findings


def robust_solvers(rows, log) -> None:
    """Which solvers, at the default float32 tolerances, reach GOOD on every problem at
    every resolution of the grid."""
    grid = [r for r in _valid(rows) if r["part"] == "grid"]
    sizes = sorted({r["size"] for r in grid})
    problems = {r["problem"] for r in grid}
    out = []
    for s in dict.fromkeys(r["solver"] for r in grid):
        per = [sum(_good(r) for r in grid if r["solver"] == s and r["size"] == z) for z in sizes]
        out.append((s, per))
    every = [s for s, per in out if all(n == len(problems) for n in per)]
    log(f"Problems (of {len(problems)}) reaching param_error < {GOOD:g} per solver and resolution "
        f"(float32, default tolerances): " + "; ".join(
            f"{s} " + "/".join(str(n) for n in per) for s, per in out) + f" (at {'/'.join(map(str, sizes))})")
    log(f"  reaching it on every problem at every resolution: {', '.join(every) or 'no solver'}")


def recommend(rows, log) -> None:
    """For each resolution, the fastest setting (median solve time over the problems)
    reaching param_error < GOOD in at least 5/6 of the problems."""
    v = _valid(rows)
    problems = list(dict.fromkeys(r["problem"] for r in rows))
    need = math.ceil(5 / 6 * len(problems))
    default = ("lm", "float32", *DEFAULT_TOL, False)
    log(f"Recommendation: for each resolution, the fastest setting (median solve time over the problems) that "
        f"reaches param_error < {GOOD:g} in at least {need} of the {len(problems)} problems; 'one-off' ranks by "
        f"median solve + compile instead (a single fit pays its compilation):")
    for size in sorted({r["size"] for r in v}):
        cands = []
        for s in dict.fromkeys(setting(r) for r in v if r["size"] == size):
            rs = [r for r in v if r["size"] == size and setting(r) == s]
            n_good = sum(map(_good, rs))
            cands.append({"s": s, "good": n_good, "n": len(rs), "ok": sum(r["ok"] for r in rs),
                          "solve": _med([r["solve_s"] for r in rs]),
                          "once": _med([r["solve_s"] + r["compile_s"] for r in rs]),
                          "err": max(r["param_error"] for r in rs), "pass": n_good >= need and len(rs) >= need})
        passing = sorted((c for c in cands if c["pass"]), key=lambda c: c["solve"])
        if not passing:
            log(f"  {size}x{size}: no setting reaches it")
            continue

        def desc(c):
            return (f"{setting_label(c['s'])}: median solve {c['solve']:.3f} s (one-off {c['once']:.1f} s), "
                    f"err < {GOOD:g} in {c['good']}/{c['n']}, ok {c['ok']}/{c['n']}, worst err {c['err']:.1e}")
        best = passing[0]
        log(f"  {size}x{size}: {desc(best)}")
        for c in passing[1:3]:
            log(f"      then {desc(c)}")
        # timing noise on a shared machine is tens of percent: name the near-ties
        close = [c for c in passing[1:] if c["solve"] <= TIE * best["solve"]]
        if close:
            log(f"      within x{TIE:g} of the fastest (a tie on a shared machine): "
                + ", ".join(setting_label(c["s"]) for c in close))
        once = min(passing, key=lambda c: c["once"])
        if once is not best:
            log(f"      one-off fastest: {desc(once)}")
        strict = [c for c in passing if c["good"] == c["n"] == len(problems)]
        if strict and strict[0] is not best:
            log(f"      fastest reaching it in every problem: {desc(strict[0])}")
        d = next((c for c in cands if c["s"] == default), None)
        if d and d is not best:
            rank = next((i + 1 for i, c in enumerate(passing) if c is d), None)
            log(f"      library default ({setting_label(default)}): "
                + (f"rank {rank} of {len(passing)} passing, " if rank else "does not pass, ")
                + f"median solve {d['solve']:.3f} s = x{d['solve'] / best['solve']:.2f} the fastest, "
                  f"err < {GOOD:g} in {d['good']}/{d['n']}")


# ---------------------------------------------------------------- charts

MARKERS = {64: "o", 128: "s", 256: "^", 512: "D"}


def _style(r):
    colour = f"C{fitting.SOLVERS.index(r['solver'])}" if r["solver"] in fitting.SOLVERS else "k"
    return {"marker": MARKERS.get(r["size"], "P"), "s": 34, "edgecolors": "k" if r["coarse_to_fine"] else colour,
            "linewidths": 1.6 if r["coarse_to_fine"] else 0.9,
            "facecolors": "none" if r["dtype"] == "float64" else colour, "alpha": 0.85}


def _scatter(ax, rows, key, front=True):
    rs = [r for r in _valid(rows) if np.isfinite(r[key])]
    for r in rs:
        ax.scatter([r["solve_s"]], [max(r[key], FLOOR)], **_style(r))
    if front and rs:
        fr = front_rows(rs, key)
        t = [r["solve_s"] for r in fr]
        e = [max(r[key], FLOOR) for r in fr]
        # a step line: the best error reachable within a time budget
        ax.step(t + [max(r["solve_s"] for r in rs)], e + [e[-1]], where="post", color="k", lw=1.2, alpha=0.7,
                label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.25)


def _handles(rows):
    from matplotlib.lines import Line2D
    h = [Line2D([], [], ls="", marker="o", color=f"C{i}", label=s) for i, s in enumerate(fitting.SOLVERS)
         if any(r["solver"] == s for r in rows)]
    h += [Line2D([], [], ls="", marker=MARKERS.get(z, "P"), color="0.45", label=f"{z}x{z}")
          for z in sorted({r["size"] for r in rows})]
    h += [Line2D([], [], ls="", marker="o", markerfacecolor="none", color="0.3", label="float64 (hollow)")]
    if any(r["coarse_to_fine"] for r in rows):
        h += [Line2D([], [], ls="", marker="o", color="0.6", markeredgecolor="k", markeredgewidth=1.6,
                     label="coarse-to-fine (ring)")]
    h += [Line2D([], [], color="k", alpha=0.7, label="Pareto front")]
    return h


def charts(rows, out_dir, machine: str) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    caption = (f"one point per fit; errors below {FLOOR:g} (exact zeros included) drawn at {FLOOR:g}; tolerances and precision "
               f"in the CSV\n{machine}")
    for key, label, name in (("param_error", "parameter error (max relative, vs truth)", "speed_accuracy.png"),
                             ("image_rmse", "image RMSE of the fitted render", "speed_accuracy_rmse.png")):
        fig, ax = plt.subplots(figsize=(10, 6))
        _scatter(ax, rows, key)
        if key == "param_error":
            ax.axhline(GOOD, color="r", ls=":", lw=1)
        ax.set_xlabel("solve time, s (after compilation)")
        ax.set_ylabel(label)
        ax.set_title(f"{label} against solve time, {len({r['problem'] for r in rows})} problems pooled\n" + caption,
                     fontsize=8)
        # outside the axes: every corner of the plot holds points
        ax.legend(handles=_handles(rows), fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        fig.tight_layout()
        paths.append(os.path.join(out_dir, name))
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    problems = list(dict.fromkeys(r["problem"] for r in rows))
    ncol = min(3, len(problems))
    nrow = math.ceil(len(problems) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.8 * nrow), squeeze=False, sharey=True)
    for ax, p in zip(axes.flat, problems):
        _scatter(ax, [r for r in rows if r["problem"] == p], "param_error")
        ax.axhline(GOOD, color="r", ls=":", lw=1)
        ax.set_title(p, fontsize=9)
        ax.set_xlabel("solve time, s")
    for ax in axes[:, 0]:
        ax.set_ylabel("parameter error")
    for ax in list(axes.flat)[len(problems):]:
        ax.axis("off")
    handles = _handles(rows)
    fig.legend(handles=handles, fontsize=8, loc="lower center", ncol=len(handles))
    fig.suptitle("Parameter error against solve time per problem, each with its Pareto front; " + caption, fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    paths.append(os.path.join(out_dir, "speed_accuracy_by_problem.png"))
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


# ---------------------------------------------------------------- main


_INT = ("size", "steps", "max_steps", "memory_maps")
_FLOAT = ("solve_s", "compile_s", "wall_s", "param_error", "stated_error", "image_rmse", "rtol", "atol", "overhead_s", "make_s",
          "learning_rate")
_BOOL = ("ok", "coarse_to_fine")


def read_csv(path: str) -> list[dict]:
    """Rows of a speed_accuracy.csv back as the sweep made them (numbers and flags typed)."""
    import csv
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            for k in _INT:
                r[k] = int(r[k]) if r.get(k) not in (None, "") else None
            for k in _FLOAT:
                r[k] = float(r[k]) if r.get(k) not in (None, "") else (math.nan if k in ("param_error", "image_rmse")
                                                                       else None)
            for k in _BOOL:
                r[k] = r.get(k) == "True"
            rows.append(r)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.speed_accuracy", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="two problems at 64 and 128: a few minutes")
    ap.add_argument("--out", default="results", help="output folder (default: results)")
    ap.add_argument("--repeats", type=int, default=REPEATS, help=f"runs per fit, shortest solve kept (default {REPEATS})")
    ap.add_argument("--resume", action="store_true", help="keep the fits already in OUT/speed_accuracy.csv "
                                                         "(an interrupted sweep) and run only the rest")
    ap.add_argument("--replot", metavar="CSV", help="run no fit: redraw the charts and reprint the summary from "
                                                    "a speed_accuracy.csv of an earlier sweep")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    log = common.Tee()
    m = common.machine()
    machine = common.machine_line(m)
    csv_path = os.path.join(args.out, "speed_accuracy.csv")
    if args.replot:
        rows = in_plan_order(read_csv(args.replot))
        log(f"{len(rows)} fits read from {args.replot} (measured by that sweep; replotted on {machine})")
        if os.path.abspath(args.replot) != os.path.abspath(csv_path):
            common.write_csv(csv_path, rows)
        # the sweep's own report starts with the machine it ran on
        report = os.path.join(os.path.dirname(os.path.abspath(args.replot)), "speed_accuracy.txt")
        measured_on = "measured on an unrecorded machine"
        if os.path.exists(report):
            with open(report) as fh:
                first = fh.readline().strip()
            measured_on = first if first.startswith("machine:") else measured_on
        paths = charts(rows, args.out, measured_on)
        log("wrote " + ", ".join(paths))
    else:
        grid = QUICK if args.quick else FULL
        specs = plan(grid)
        log(machine)
        log(f"speed against accuracy ({'quick' if args.quick else 'full'}): {len(specs)} fits, "
            f"{len({(s['dtype'], s['size'], s['problem']) for s in specs})} problem builds")
        done = read_csv(csv_path) if args.resume and os.path.exists(csv_path) else []
        if done:
            log(f"resuming: {len(done)} fits kept from {csv_path}")
        start = time.perf_counter()
        rows = sweep(specs, grid["adam_steps"], log, csv_path, max(args.repeats, 1), done)
        took = time.perf_counter() - start
        rows = in_plan_order(rows)
        common.write_csv(csv_path, rows)
        paths = charts(rows, args.out, machine)
        log("")
        log(f"sweep took {took / 60:.1f} min for {len(rows) - len(done)} fits"
            + (f" (and {len(done)} kept from the interrupted sweep)" if done else "")
            + f"; wrote {csv_path}, " + ", ".join(paths))
    log("")
    solver_summary(rows, log)
    log("")
    print_front(rows, log)
    log("")
    print_claims(rows, log)
    log("")
    log("Findings:")
    findings = print_findings(rows, log)
    for f in findings:
        log(f"  * {f}")
    log("")
    robust_solvers(rows, log)
    recommend(rows, log)
    # a replot keeps the sweep's own report (its per-fit lines) and writes its summary beside it
    with open(os.path.join(args.out, "speed_accuracy_replot.txt" if args.replot else "speed_accuracy.txt"), "w") as fh:
        fh.write("\n".join(log.lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
