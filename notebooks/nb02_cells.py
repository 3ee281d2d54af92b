"""Cells of notebooks/02_speed_vs_accuracy.ipynb, in the style of make_notebooks.py
(which registers `SPEED_VS_ACCURACY` and writes the notebook).

The notebook runs a reduced version of `python -m benchmarks.speed_accuracy` (its problem
from `benchmarks.suite`, which is not installed: its first cell puts the repository root,
the parent of the folder Jupyter runs it in, on `sys.path`), so that
the test suite can execute it in well under two minutes on two cores.
"""

SPEED_VS_ACCURACY = [
    ("md", """# Speed against accuracy (reduced sweep)

How fast, and how accurately, does each solver of `fitting.fit` recover a material? This
notebook fits a problem with a known truth (`benchmarks.suite`: targets rendered by jaxphong
from known parameters, the fit started from a guess far from them) with three solvers at
two resolutions, and draws the parameter error against the solve time, log-log, one point
per fit, with the Pareto front: the runs no other run beats in both time and error.

It is a small slice of the full sweep, which crosses all five solvers (Levenberg-Marquardt,
Gauss-Newton, Dogleg, BFGS, Adam), 64 to 512 pixels, float32 and float64, three tolerance
settings and coarse-to-fine, on all six problems of the suite:

    python -m benchmarks.speed_accuracy            # about half an hour on 2 cores
    python -m benchmarks.speed_accuracy --quick    # a few minutes

It writes `results/speed_accuracy.csv` (one row per fit), the charts
`speed_accuracy.png`, `speed_accuracy_rmse.png` and `speed_accuracy_by_problem.png`, and
prints a recommendation of defaults per resolution. The documentation's fitting page
(docs/fitting.md, "Speed against accuracy") shows its chart and the defaults chosen from it."""),
    ("code", """import os
import sys
import time

import jax
import matplotlib.pyplot as plt
import numpy as np

import fitting
import jaxphong as jp

# `benchmarks` (the repository's problems with known answers) is not installed: Jupyter runs
# a notebook in its own folder, notebooks/, so the repository root is its parent.
root = os.path.dirname(os.getcwd())
if not os.path.isfile(os.path.join(root, "benchmarks", "suite.py")):
    raise FileNotFoundError(f"benchmarks/suite.py is not in {root}: open this notebook from the repository's notebooks/ folder")
sys.path.insert(0, root)
from benchmarks import suite  # noqa: E402

jp.enable_cache()  # keep compiled programs on disk: running the notebook again skips compiling
print("jax", jax.__version__, jax.default_backend(), "| jaxphong", getattr(jp, "__version__", ""))"""),
    ("md", """## The sweep

One problem of the suite: *spot* with gouraud shading under a point light with
attenuation, k_d, k_s and the shininess free (the full sweep has six, the *teapot* under
a spot light among them). Three solvers (LM, the library's default; Dogleg; BFGS), 64x64 and
128x128, float32, the default tolerances (rtol 1e-4, atol 1e-6).

`suite.run` returns one record per fit. What is timed: `solve_s` is the solver loop
alone, after compilation; `compile_s` is compiling the solver's step (a few seconds, paid
once per problem shape and solver, and apart). The parameter error is the largest
relative error over the free components, |estimate - truth| / max(|truth|, 0.05)."""),
    ("code", """PROBLEMS = ("spot-gouraud-point",)
SOLVERS = ("lm", "dogleg", "bfgs")
SIZES = (64, 128)

rows, start = [], time.perf_counter()
for size in SIZES:
    for name in PROBLEMS:
        problem = suite.make(name, size)          # renders the targets from the truth
        for solver in SOLVERS:
            r = suite.run(problem, solver)
            rows.append(r)
            print(f"{name:20s} {size:4d} {solver:7s} {r['status']:9s} {r['steps']:3d} steps  "
                  f"solve {r['solve_s']:.3f} s  compile {r['compile_s']:.1f} s  "
                  f"param error {r['param_error']:.1e}  image RMSE {r['image_rmse']:.1e}  ok {r['ok']}")
print(f"{len(rows)} fits in {time.perf_counter() - start:.0f} s (compilation included)")"""),
    ("md", """## Accuracy against time

Colour: solver; marker: resolution. The black step line is the Pareto front (the best
error reachable within a given solve time). Errors of exactly 0 would be drawn at 1e-9 so
that the log axis shows them; the red dotted line is the 1e-3 accuracy bar used below."""),
    ("code", """FLOOR = 1e-9
times = np.array([r["solve_s"] for r in rows])
errors = np.maximum([r["param_error"] for r in rows], FLOOR)
front = suite.pareto_front(times, errors)

fig, ax = plt.subplots(figsize=(7, 4.5))
markers = {64: "o", 128: "s"}
for i, solver in enumerate(SOLVERS):
    for size in SIZES:
        pick = [k for k, r in enumerate(rows) if r["solver"] == solver and r["size"] == size]
        ax.scatter(times[pick], errors[pick], color=f"C{i}", marker=markers[size], label=f"{solver} {size}x{size}")
ax.step(list(times[front]) + [times.max()], list(errors[front]) + [errors[front][-1]], where="post",
        color="k", lw=1.2, label="Pareto front")
ax.axhline(1e-3, color="r", ls=":", lw=1)
ax.set_xscale("log"); ax.set_yscale("log")
ax.set_xlabel("solve time, s (after compilation)"); ax.set_ylabel("parameter error (max relative)")
ax.set_title("Parameter error against solve time (errors of 0 drawn at 1e-9)", fontsize=9)
ax.grid(True, which="both", alpha=0.25); ax.legend(fontsize=7, ncol=2)
plt.tight_layout()

print("Pareto front (fastest first):")
for k in front:
    r = rows[k]
    print(f"  {r['problem']:20s} {r['size']:4d} {r['solver']:7s} solve {r['solve_s']:.3f} s  error {r['param_error']:.1e}")"""),
    ("md", "## Per solver"),
    ("code", """print(f"{'solver':8s} {'median solve s':>15s} {'median compile s':>17s} {'median error':>13s} {'ok':>5s}")
for solver in SOLVERS:
    rs = [r for r in rows if r["solver"] == solver]
    print(f"{solver:8s} {np.median([r['solve_s'] for r in rs]):15.3f} {np.median([r['compile_s'] for r in rs]):17.1f} "
          f"{np.median([r['param_error'] for r in rs]):13.1e} {sum(r['ok'] for r in rs):2d}/{len(rs)}")"""),
    ("md", """## What must hold

The default solver recovers every parameter to 1e-3 at both
resolutions and says so; no fit claims success (`ok`) with a wrong answer; and the front
is not empty, starts at the fastest run and only improves in error."""),
    ("code", """lm = [r for r in rows if r["solver"] == "lm"]
assert len(lm) == len(PROBLEMS) * len(SIZES)
for r in lm:
    assert r["ok"] and r["param_error"] < 1e-3, r
for r in rows:
    assert not (r["ok"] and r["param_error"] >= 1e-3), f"silent wrong answer: {r}"
assert len(front) >= 1 and front[0] == int(np.argmin(times))
assert np.all(np.diff(errors[front]) < 0) and np.all(np.diff(times[front]) >= 0)
print("checks passed")"""),
]
