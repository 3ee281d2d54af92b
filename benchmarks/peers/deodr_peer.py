"""The DEODR peer: the benchmark scenes rendered and fitted with DEODR (C++ core, CPU).

Run with the peer's own venv (made by `benchmarks/peers/setup_deodr.sh`), never with
jaxphong's python: this file imports only numpy, deodr and the standard library.

    .peers/deodr/bin/python benchmarks/peers/deodr_peer.py fit SCENE.npz --out OUT.json \
        [--repeats 3] [--max-iters 500] [--samples 30] [--sigma 1] [--lr-sweep] [--save-image PREFIX]
    .peers/deodr/bin/python benchmarks/peers/deodr_peer.py render SCENE.npz --out OUT.json

SCENE.npz is written by `benchmarks/scenes.py:export_npz` (its docstring lists the keys).

How the scene is translated
  - Mesh: the npz vertices and faces, and its per-vertex normals. DEODR's `Scene3D.render`
    recomputes vertex normals from the geometry; `_GivenNormalsMesh` keeps the npz normals
    instead (so no gradient flows from the normals back to the vertices: they are data).
  - Camera: gluLookAt(eye, target, up) becomes DEODR's OpenCV-style extrinsic (rows s, -u, f:
    x right, y down, z forward) and gluPerspective's vertical fov the focal length
    (H/2)/tan(fovy/2), square pixels, principal point (W/2, H/2) with DEODR's
    `integer_pixel_centers=False` (pixel centres at half-integers, as in OpenGL). Row 0 of
    DEODR's image is the top, as in jaxphong. Near/far are not used: DEODR does not clip.
  - Light: DEODR has one white directional light, luminosity = max(0, -n . d) + ambient,
    multiplied by the vertex colour. d = -light_position.xyz (the npz xyz points towards the
    light); light_diffuse (RGB) is folded into the vertex colour, colour = kd * light_diffuse,
    which is exact for a white light and OpenGL's kd * ld * max(n . l, 0).
  - Shading: DEODR interpolates per-vertex colours (Gouraud) whatever the npz `shading` says;
    for the diffuse sphere Gouraud and per-pixel Lambert differ by well under 1% in colour.
  - sigma: DEODR's edge-overdraw antialiasing width (its differentiable-silhouette feature,
    default 1 pixel, as in DEODR's own examples). --sigma 0 gives a hard-edged rasteriser.
    With sigma > 0 the JSON also holds forward_ms_sigma0 (and iteration_ms_sigma0 in fit mode):
    the same timings with sigma 0, the like-for-like figure against a hard-edged rasteriser.

What is timed (time.perf_counter, after warm-up calls that are excluded)
  - forward_ms: one `Scene3D.render(camera)` (projection, silhouette edges, shading of the
    vertices, C++ rasterisation into an (H, W, 3) float64 image); median of --samples calls.
  - iteration_ms: one Adam iteration on the RGB diffuse colour: render, loss, the C++
    backward pass `render_backward`, the reduction of the per-vertex colour gradient to the
    RGB gradient, the Adam update; median of --samples iterations.
  - fit: whole-fit wall time from the start of the loop until the max-abs error of the diffuse
    colour (against material_diffuse) first drops below 1e-2 and below 1e-3; one warm-up fit
    excluded, median over --repeats fits. The target image is DEODR's own render at the true
    colour (rendered once, outside the timed loop); start fit_diffuse_init; plain Adam
    (beta1 0.9, beta2 0.999, eps 1e-8), lr 0.05; loss = SUM of squared pixel differences over
    all pixels and the 3 channels (DEODR's own convention in render_compare_and_backward;
    Adam is invariant to the scale of the loss up to eps). The loop stops at 1e-3 or at
    --max-iters. Excluded from all timings: loading the npz, building the mesh (adjacency
    matrices), the camera, the target image.
  - --lr-sweep: one fit (not timed as a median) for a few other learning rates, to show
    whether lr 0.05 is far from the fastest way to 1e-3.

`render` mode: forward_ms only, of a Lambert render of a render scene: ambient + one
directional light. Those scenes have a point light (w = 1); it becomes a directional light
from the mesh's bounding-box centre towards the light (no attenuation, no specular), and the
ambient term the scalar mean(ka * (global_ambient + light_ambient)) / mean(kd * ld), which
DEODR multiplies by the vertex colour kd * ld. sigma falls back to 0 for meshes that DEODR
finds non-manifold (its silhouette-edge code needs a manifold mesh).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import struct
import sys
import time
import zlib

# One BLAS thread (before NumPy loads OpenBLAS). DEODR's C++ core is single-threaded and its
# NumPy glue makes tiny BLAS calls (a (V, 3) x (3, 3) product, a vdot) between the C++ calls;
# with OpenBLAS's default two threads on this loaded 2-core machine every such call waited
# for the sleeping second thread: 10 ms for a 0.1 ms vdot, 12 ms instead of 3 ms per render.
# Set OPENBLAS_NUM_THREADS yourself to override.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402  (after the thread settings)

import deodr  # noqa: E402
from deodr import Camera, ColoredTriMesh, Scene3D


class _GivenNormalsMesh(ColoredTriMesh):
    """A ColoredTriMesh whose vertex normals are the given ones, not recomputed from geometry."""

    def __init__(self, faces, vertices, normals, colors, check_orientation=True):
        # compute_adjacencies=True builds the sparse edge tables that the silhouette (sigma > 0)
        # needs; for closed meshes it also checks that faces are counter-clockwise outward.
        super().__init__(faces, vertices=vertices, colors=colors, compute_adjacencies=check_orientation)
        self._given_normals = np.ascontiguousarray(normals, dtype=np.float64)
        self._vertex_normals = self._given_normals

    def set_vertices(self, vertices):
        super().set_vertices(vertices)
        if hasattr(self, "_given_normals"):
            self._vertex_normals = self._given_normals

    def compute_vertex_normals(self):
        self._vertex_normals = self._given_normals

    def compute_vertex_normals_backward(self, vertex_normals_b):
        # The normals are inputs here, not functions of the vertices: nothing to propagate.
        pass


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def make_camera(sc) -> Camera:
    """gluLookAt + gluPerspective (vertical fov) as a DEODR (OpenCV-convention) camera."""
    eye, target, up = (np.asarray(sc[k], np.float64) for k in ("camera_eye", "camera_target", "camera_up"))
    width, height = int(sc["width"]), int(sc["height"])
    f = _unit(target - eye)
    s = _unit(np.cross(f, up))
    u = np.cross(s, f)
    # OpenGL eye space rows (s, u, -f), y up, looking down -z; OpenCV flips y and z.
    rot = np.stack([s, -u, f])
    extrinsic = np.column_stack([rot, -rot @ eye])
    focal = 0.5 * height / np.tan(0.5 * np.radians(float(sc["camera_fovy_deg"])))
    intrinsic = np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])
    return Camera(extrinsic=extrinsic, intrinsic=intrinsic, width=width, height=height)


class DeodrScene:
    """The npz scene in DEODR: mesh, camera, light, background; `render(kd)` and its gradient."""

    def __init__(self, sc, sigma: float, point_light_as_directional: bool = False):
        self.notes = []
        v = np.asarray(sc["vertices"], np.float64)
        faces = np.asarray(sc["faces"], np.int64)
        normals = np.asarray(sc["normals"], np.float64)
        self.nb_vertices = v.shape[0]
        self.light_colour = np.asarray(sc["light_diffuse"], np.float64)
        kd = np.asarray(sc["material_diffuse"], np.float64)

        lp = np.asarray(sc["light_position"], np.float64)
        if lp[3] == 0:
            to_light = _unit(lp[:3])
        elif point_light_as_directional:
            centre = (v.min(0) + v.max(0)) / 2
            to_light = _unit(lp[:3] / lp[3] - centre)
            self.notes.append("point light replaced by a directional light from the mesh's bounding-box "
                              "centre towards it (no attenuation, no specular)")
        else:
            raise SystemExit("deodr_peer: DEODR has directional lights only; this scene has a point light")

        ka = np.asarray(sc["material_ambient"], np.float64)
        ambient_rgb = ka * (np.asarray(sc["global_ambient"], np.float64) + np.asarray(sc["light_ambient"], np.float64))
        # DEODR's ambient is a scalar times the vertex colour (kd * ld); exact when zero.
        self.ambient = float(ambient_rgb.mean() / max((kd * self.light_colour).mean(), 1e-12))
        if np.any(ambient_rgb != 0):
            self.notes.append(f"ambient approximated by the scalar {self.ambient:.4g} times kd * light_diffuse")

        try:
            self.mesh = _GivenNormalsMesh(faces, v, normals, np.tile(kd * self.light_colour, (self.nb_vertices, 1)))
            manifold = self.mesh.adjacencies.is_manifold
        except BaseException as e:  # DEODR raises BaseException for badly oriented closed meshes
            self.notes.append(f"DEODR rejected the mesh's orientation check ({e}); built without it")
            self.mesh = _GivenNormalsMesh(faces, v, normals, np.tile(kd * self.light_colour, (self.nb_vertices, 1)),
                                          check_orientation=False)
            manifold = False
        if sigma > 0 and not manifold:
            self.notes.append(f"mesh not manifold for DEODR: sigma {sigma} -> 0 (no edge antialiasing)")
            sigma = 0.0
        self.sigma = sigma

        self.scene = Scene3D(sigma=sigma, integer_pixel_centers=False)
        self.scene.set_mesh(self.mesh)
        # DEODR's directional vector points from the light (luminosity = max(0, -n . d)).
        self.scene.set_light(light_directional=-to_light, light_ambient=self.ambient)
        self.scene.set_background_color(np.zeros(3))  # jaxphong's default background is black
        self.camera = make_camera(sc)

    def render(self, kd) -> np.ndarray:
        """(H, W, 3) float64 image, row 0 at the top, for the diffuse colour kd."""
        self.mesh.set_vertices_colors(np.tile(np.asarray(kd) * self.light_colour, (self.nb_vertices, 1)))
        return self.scene.render(self.camera)

    def loss_and_grad(self, kd, target):
        """Sum of squared pixel differences and its gradient with respect to kd (RGB)."""
        diff = self.render(kd) - target
        loss = float(np.vdot(diff, diff))  # no temporaries: keep the glue cheap next to DEODR's work
        diff *= 2.0  # d loss / d image
        self.scene.render_backward(diff)
        # vertices_colors_b: d loss / d (per-vertex colour); every vertex colour is kd * ld.
        grad = self.mesh.vertices_colors_b.sum(axis=0) * self.light_colour
        return loss, grad


class Adam:
    """Plain Adam (Kingma & Ba), the same constants as optax.adam / torch.optim.Adam."""

    def __init__(self, x0, lr, b1=0.9, b2=0.999, eps=1e-8):
        self.x = np.array(x0, np.float64)
        self.lr, self.b1, self.b2, self.eps = lr, b1, b2, eps
        self.m = np.zeros_like(self.x)
        self.v = np.zeros_like(self.x)
        self.t = 0

    def step(self, grad):
        self.t += 1
        self.m = self.b1 * self.m + (1 - self.b1) * grad
        self.v = self.b2 * self.v + (1 - self.b2) * grad * grad
        mhat = self.m / (1 - self.b1 ** self.t)
        vhat = self.v / (1 - self.b2 ** self.t)
        self.x = self.x - self.lr * mhat / (np.sqrt(vhat) + self.eps)
        return self.x


def median_ms(f, samples: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        f()
    times = []
    for _ in range(samples):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def run_fit(ds: DeodrScene, target, init, true, lr, max_iters):
    """One fit from init. Returns {iters_to_*, seconds_to_*, final_error, iterations}."""
    opt = Adam(init, lr)
    out = {"iters_to_1e-2": None, "seconds_to_1e-2": None, "iters_to_1e-3": None, "seconds_to_1e-3": None}
    t0 = time.perf_counter()
    it = 0
    for it in range(1, max_iters + 1):
        _, grad = ds.loss_and_grad(opt.x, target)
        x = opt.step(grad)
        err = float(np.max(np.abs(x - true)))
        for thr, key in ((1e-2, "1e-2"), (1e-3, "1e-3")):
            if err < thr and out["iters_to_" + key] is None:
                out["iters_to_" + key] = it
                out["seconds_to_" + key] = time.perf_counter() - t0
        if out["iters_to_1e-3"] is not None:
            break
    out["final_error"] = float(np.max(np.abs(opt.x - true)))
    out["iterations"] = it
    out["final_diffuse"] = opt.x.tolist()
    return out


def _median_or_none(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def write_png(path: str, rgb: np.ndarray) -> None:
    """8-bit RGB PNG with the standard library only (zlib + struct)."""
    a = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
    h, w, _ = a.shape
    raw = b"".join(b"\x00" + a[y].tobytes() for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    with open(path, "wb") as fh:
        fh.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                 + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("mode", choices=["fit", "render"])
    p.add_argument("scene", help="an .npz written by benchmarks/scenes.py:export_npz")
    p.add_argument("--out", required=True, help="JSON file for the results")
    p.add_argument("--repeats", type=int, default=3, help="timed whole fits (median)")
    p.add_argument("--max-iters", type=int, default=500)
    p.add_argument("--samples", type=int, default=30, help="timed calls for forward_ms / iteration_ms (median)")
    p.add_argument("--sigma", type=float, default=1.0, help="DEODR edge-overdraw width in pixels (0: none)")
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--lr-sweep", action="store_true", help="also one fit at a few other learning rates")
    p.add_argument("--save-image", metavar="PREFIX",
                   help="write DEODR's render at the scene's diffuse colour to PREFIX.png and PREFIX.npy, "
                        "and its coverage mask (z-buffer finite) to PREFIX_coverage.npy")
    a = p.parse_args(argv)

    sc = dict(np.load(a.scene))
    ds = DeodrScene(sc, a.sigma, point_light_as_directional=(a.mode == "render"))
    true = np.asarray(sc["material_diffuse"], np.float64)
    init = np.asarray(sc["fit_diffuse_init"], np.float64)
    W, H, F = int(sc["width"]), int(sc["height"]), int(np.asarray(sc["faces"]).shape[0])

    target = ds.render(true).copy()
    if a.save_image:
        np.save(a.save_image + ".npy", target)
        write_png(a.save_image + ".png", target)
        # Coverage from the z-buffer (inf where no triangle): unlit surface is black like the background.
        np.save(a.save_image + "_coverage.npy", np.isfinite(ds.scene.store_backward_current["render_2d"][1]))

    forward_ms = median_ms(lambda: ds.render(true), a.samples)
    res = {"peer": "deodr", "version": deodr.__version__, "mode": a.mode, "scene_file": a.scene,
           "scene": {"faces": F, "width": W, "height": H}, "sigma": ds.sigma, "forward_ms": forward_ms}
    notes = list(ds.notes)
    notes.append("DEODR shades per vertex (Gouraud) and its C++ core is single-threaded; timings include "
                 "DEODR's Python/NumPy glue (projection, silhouette edges, vertex colours); "
                 f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")

    def iteration_ms(scene, target_image):
        opt = Adam(init, a.lr)

        def one_iteration():
            _, grad = scene.loss_and_grad(opt.x, target_image)
            opt.step(grad)

        return median_ms(one_iteration, a.samples)

    if ds.sigma > 0:
        # The same timings without the edge overdraw, for a like-for-like comparison with
        # hard-edged rasterisers (the colour fit does not need silhouette gradients).
        hard = DeodrScene(sc, 0.0, point_light_as_directional=(a.mode == "render"))
        hard_target = hard.render(true).copy()
        res["forward_ms_sigma0"] = median_ms(lambda: hard.render(true), a.samples)
        if a.mode == "fit":
            res["iteration_ms_sigma0"] = iteration_ms(hard, hard_target)

    if a.mode == "fit":
        res["iteration_ms"] = iteration_ms(ds, target)
        run_fit(ds, target, init, true, a.lr, a.max_iters)  # warm-up fit, excluded
        fits = [run_fit(ds, target, init, true, a.lr, a.max_iters) for _ in range(a.repeats)]
        fit = {"optimiser": "adam", "learning_rate": a.lr, "loss": "sum of squared pixel differences (H*W*3)",
               "init": init.tolist(), "true": true.tolist(), "repeats": a.repeats, "max_iters": a.max_iters}
        for k in ("iters_to_1e-2", "iters_to_1e-3", "iterations"):
            fit[k] = fits[0][k]  # deterministic (single-threaded C++, NumPy): the same in every repeat
            if any(f[k] != fit[k] for f in fits):
                notes.append(f"{k} differed between repeats: {[f[k] for f in fits]}")
        for k in ("seconds_to_1e-2", "seconds_to_1e-3"):
            fit[k] = _median_or_none([f[k] for f in fits])
        fit["final_error"] = fits[0]["final_error"]
        fit["final_diffuse"] = fits[0]["final_diffuse"]
        res["fit"] = fit
        if fit["iters_to_1e-3"] is None:
            notes.append(f"max-abs error 1e-3 not reached in {a.max_iters} iterations at lr {a.lr}; "
                         f"final error {fit['final_error']:.3g}")
        if a.lr_sweep:
            res["lr_sweep"] = []
            for lr in (0.01, 0.02, 0.1, 0.2):
                r = run_fit(ds, target, init, true, lr, a.max_iters)
                r.pop("final_diffuse")
                res["lr_sweep"].append({"learning_rate": lr, **r})
    res["notes"] = "; ".join(notes)

    with open(a.out, "w") as fh:
        json.dump(res, fh, indent=2)
    line = f"deodr {deodr.__version__} {a.mode} {W}x{H} {F} faces sigma {ds.sigma:g}: forward {forward_ms:.2f} ms"
    if a.mode == "fit":
        f = res["fit"]
        fmt = lambda s: "never" if s is None else f"{s:.3f} s"
        line += (f", Adam iteration {res['iteration_ms']:.2f} ms, lr {a.lr}: 1e-2 after {f['iters_to_1e-2']} it "
                 f"({fmt(f['seconds_to_1e-2'])}), 1e-3 after {f['iters_to_1e-3']} it ({fmt(f['seconds_to_1e-3'])}), "
                 f"final error {f['final_error']:.2e}")
    if "forward_ms_sigma0" in res:
        line += f"; sigma 0: forward {res['forward_ms_sigma0']:.2f} ms"
        if "iteration_ms_sigma0" in res:
            line += f", iteration {res['iteration_ms_sigma0']:.2f} ms"
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
