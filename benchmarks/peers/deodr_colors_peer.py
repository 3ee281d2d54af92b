"""The DEODR peer of the vertex-colour benchmark: fit spot's per-vertex colours to four views with Adam.

Run with the peer's own venv (made by `benchmarks/peers/setup_deodr.sh`), never with
jaxphong's python: this file imports only numpy, deodr, the standard library and
`deodr_peer.py` beside it (its camera conversion, given-normals mesh and Adam).

    .peers/deodr/bin/python benchmarks/peers/deodr_colors_peer.py PROBLEM.npz --out OUT.json \\
        [--lr 0.02] [--repeats 3] [--cap-s 120] [--no-warmup] [--save FITTED.npy]

PROBLEM.npz is written by `benchmarks/peer_problems.py:export_colours` (its docstring lists the
keys). DEODR's model: colour = vertex colour * (max(0, n . l) + ambient), lit at the vertices
and interpolated (Gouraud), hard edges (sigma 0: the colours do not need silhouette
gradients), background black, jaxphong's camera (`deodr_peer.make_camera`) and normals. The
benchmark fits the same colours with jaxphong twice, lit per pixel (phong) and per vertex
(gouraud, this model); each system fits its own renders of the true colours, so the truth
is an exact minimiser of every problem. Loss: the sum of squared pixel differences over the views (DEODR's
convention); plain Adam (`deodr_peer.Adam`), colours clamped to [0, 1] after each step.

Timed (time.perf_counter): the solve, from the optimiser's creation until the median
absolute colour error over the `seen` vertices (RGB) first drops to the threshold, or --cap-s;
the error's own evaluation is not counted. One warm-up fit first (excluded; with --no-warmup,
the whole-process run, the one fit is timed). Excluded: imports, the mesh's adjacency
tables, the cameras, the targets.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # why: deodr_peer.py's note on OpenBLAS threads

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import deodr
from deodr import Scene3D
from deodr_peer import Adam, _GivenNormalsMesh, make_camera
from timed_loop import median_error, run_to_threshold


class ColourViews:
    """The problem's mesh in DEODR, one camera per view; loss and gradient in the vertex colours."""

    def __init__(self, d: dict):
        self.mesh = _GivenNormalsMesh(d["faces"], d["vertices"], d["normals"], np.array(d["start"]),
                                      check_orientation=False)
        self.scene = Scene3D(sigma=0.0, integer_pixel_centers=False)
        self.scene.set_mesh(self.mesh)
        to_light = np.asarray(d["light_dir"], np.float64)
        self.scene.set_light(light_directional=-to_light / np.linalg.norm(to_light), light_ambient=float(d["ambient"]))
        self.scene.set_background_color(np.zeros(3))
        self.cameras = []
        for eye in d["eyes"]:
            view = {"camera_eye": eye, "camera_target": d["target"], "camera_up": d["up"],
                    "camera_fovy_deg": d["fovy_deg"], "width": d["width"], "height": d["height"]}
            self.cameras.append(make_camera(view))

    def render(self, colours) -> list:
        self.mesh.set_vertices_colors(np.asarray(colours, np.float64))
        return [self.scene.render(c).copy() for c in self.cameras]

    def grad(self, colours, targets) -> np.ndarray:
        self.mesh.set_vertices_colors(np.asarray(colours, np.float64))
        g = np.zeros_like(np.asarray(colours, np.float64))
        for camera, target in zip(self.cameras, targets):
            diff = self.scene.render(camera) - target
            diff *= 2.0
            self.scene.render_backward(diff)
            g += self.mesh.vertices_colors_b
        return g


def fit_once(views: ColourViews, targets, d: dict, lr: float, cap_s: float) -> dict:
    t0 = time.perf_counter()
    opt = Adam(d["start"], lr)

    def iterate():
        x = opt.step(views.grad(opt.x, targets))
        np.clip(x, 0.0, 1.0, out=x)
        return x

    return run_to_threshold(iterate, lambda x: median_error(x, d["truth"], d["seen"]), float(d["threshold"]), cap_s, t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("problem")
    ap.add_argument("--out", required=True)
    ap.add_argument("--lr", type=float, default=0.02)
    ap.add_argument("--repeats", type=int, default=3, help="timed fits after the warm-up")
    ap.add_argument("--cap-s", type=float, default=120.0)
    ap.add_argument("--no-warmup", action="store_true", help="one fit only (the whole-process run)")
    ap.add_argument("--save", help="write the fitted colours (V, 3) here, .npy")
    a = ap.parse_args(argv)
    with np.load(a.problem) as z:
        d = {k: z[k] for k in z.files}
    views = ColourViews(d)
    targets = views.render(d["truth"])
    first = fit_once(views, targets, d, a.lr, a.cap_s)
    runs = []
    if not a.no_warmup and first["seconds_to_threshold"] is not None:
        runs = [fit_once(views, targets, d, a.lr, a.cap_s) for _ in range(a.repeats)]
    if a.save:
        np.save(a.save, (runs or [first])[-1]["fitted"])
    med = lambda key: statistics.median(r[key] for r in runs) if runs else None
    out = {"peer": "deodr", "version": deodr.__version__, "learning_rate": a.lr, "threshold": float(d["threshold"]),
           "cap_s": a.cap_s, "views": len(targets), "width": int(d["width"]), "height": int(d["height"]),
           "vertices": len(d["vertices"]), "seen_vertices": int(d["seen"].sum()),
           "first": {k: v for k, v in first.items() if k != "fitted"}, "repeats": len(runs),
           "iterations": med("iterations"), "seconds_to_threshold": med("seconds_to_threshold"),
           "final_error": med("final_error"),
           "iteration_ms": med("seconds") and 1e3 * med("seconds") / med("iterations")}
    with open(a.out + ".tmp", "w") as fh:
        json.dump(out, fh, indent=2)
    os.replace(a.out + ".tmp", a.out)
    f = out["first"]
    print(f"deodr {deodr.__version__} vertex colours lr {a.lr}: first fit {f['iterations']} it {f['seconds']:.2f} s "
          f"error {f['final_error']:.2e}; timed {out['seconds_to_threshold']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
