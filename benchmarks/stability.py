"""Where fitting methods fail: every solver on every stress case, and the fixes.

    python -m benchmarks.stability [--quick] [--out results] [--size 96]

Writes stability.csv (one row per solver x case: status, ok, steps, times, parameter
error, image RMSE, what the result reported) and stability.png (the matrix, coloured by
outcome: ok / flagged but accurate / flagged / silent failure). Then reruns the cases a
reformulation fixed with the old formulation, for the before/after chart
stability_fixes.png.

Columns: every solver from the case's one guess, then `benchmarks.suite.MULTISTART`: a
solver from 4 spread starts (`fit(..., starts=4)`), the guess among them.
Cases: `benchmarks.suite.STRESS`. Outcome: `benchmarks.suite.outcome` (accurate = largest
relative parameter error below 2%).
"""

from __future__ import annotations

import argparse
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import fitting  # noqa: E402
from fitting import _params  # noqa: E402

from . import suite  # noqa: E402
from .common import write_csv  # noqa: E402


def show(rec):
    print(f"  {rec['case']:28s} {rec['solver']:13s} {rec['status']:10s} ok={str(rec['ok']):5s} "
          f"steps={rec['steps']:4d} solve={rec['solve_s']:7.3f}s err={rec['param_error']:9.2e} "
          f"-> {rec['outcome']}", flush=True)


def before_after(size, solvers):
    """The guess-at-the-bound fix: softplus parameters used to start at 1e-6 (slope 1e-6,
    no gradient); now at SOFTPLUS_START."""
    rows = []
    fixed = _params.SOFTPLUS_START
    for label, start in (("before: start at 1e-6", 1e-6), (f"after: start at {fixed:g}", fixed)):
        _params.SOFTPLUS_START = start
        try:
            for rec in suite.stability_matrix(solvers, ["guess-zero-specular"], size):
                rec["case"] = f"guess-zero-specular, {label}"
                rows.append(rec)
                show(rec)
        finally:
            _params.SOFTPLUS_START = fixed
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="lm, dogleg and gauss-newton x4 starts on a few cases")
    p.add_argument("--out", default="results")
    p.add_argument("--size", type=int, default=96)
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    solvers = ("lm", "dogleg") if args.quick else fitting.SOLVERS
    cases = ("baseline", "guess-x10", "noise-0.05", "phong-target-gouraud-model") if args.quick else suite.STRESS_NAMES
    start = time.perf_counter()
    multistart = (("gauss-newton", 4),) if args.quick else suite.MULTISTART
    rows = suite.stability_matrix(solvers, cases, args.size, progress=show, multistart=multistart)
    write_csv(os.path.join(args.out, "stability.csv"), rows)
    ax = suite.plot_stability(rows, title=f"{args.size}x{args.size}, max 200 steps: error, steps, solve time")
    ax.figure.savefig(os.path.join(args.out, "stability.png"), dpi=130, bbox_inches="tight")
    plt.close(ax.figure)
    fixes = before_after(args.size, solvers)
    write_csv(os.path.join(args.out, "stability_fixes.csv"), fixes)
    ax = suite.plot_stability(fixes, title="a guess at the bound: softplus start before and after the fix")
    ax.figure.savefig(os.path.join(args.out, "stability_fixes.png"), dpi=130, bbox_inches="tight")
    counts = {o: sum(r["outcome"] == o for r in rows) for o in suite.OUTCOMES}
    print(f"\n{len(rows)} runs in {time.perf_counter() - start:.0f} s: "
          + ", ".join(f"{n} {o}" for o, n in counts.items()))
    for solver in dict.fromkeys(r["solver"] for r in rows):
        mine = [r for r in rows if r["solver"] == solver]
        print(f"  {solver:13s} ok {sum(r['outcome'] == 'ok' for r in mine):2d}/{len(mine)}  "
              f"silent failures: {[r['case'] for r in mine if r['outcome'] == 'silent failure']}")
    print(f"wrote {args.out}/stability.csv, stability.png, stability_fixes.csv, stability_fixes.png")


if __name__ == "__main__":
    main()
