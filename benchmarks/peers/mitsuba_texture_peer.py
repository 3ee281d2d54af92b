"""The Mitsuba 3 peer of the texture benchmark: fit a bitmap texture to views of spot with Adam.

Run it with the peer's own interpreter (built by `benchmarks/peers/setup_mitsuba.sh`), never
with jaxphong's: this file imports only numpy, mitsuba, drjit and the standard library.

    .peers/mitsuba/bin/python benchmarks/peers/mitsuba_texture_peer.py PROBLEM.npz --out OUT.json \\
        [--lr 0.02] [--repeats 3] [--cap-s 120] [--spp 1] [--no-warmup] [--save FITTED.npy] \\
        [--save-render VIEW0.npy]

PROBLEM.npz is written by `benchmarks/texture_peers.py:export_texture` (its docstring lists the
keys): the mesh split at texture seams (one vertex per position, normal and (s, t)), the
cameras, the directional lights, the true texture and the flat-grey start, and `seen`, the
texels that at least three of jaxphong's pixels sample: the texels every system is judged on.

The scene in Mitsuba (variant llvm_ad_rgb, `direct` integrator), one `perspective` sensor per
view: a `diffuse` BSDF whose reflectance is a `bitmap` texture (bilinear, wrap "repeat", raw,
i.e. linear values, as OpenGL's GL_LINEAR samples them), `directional` emitters with
irradiance pi * light_diffuse (Mitsuba's diffuse BSDF is reflectance / pi), so the radiance is
texel * sum_l ld_l max(n . l_l, 0): OpenGL's GL_MODULATE colour of a white diffuse material
without ambient and specular terms. What differs from jaxphong: Mitsuba casts shadows (the
cow's ears and legs shade its body), and each of its samples lands at a random point of its
pixel (box filter), where jaxphong samples the pixel's centre.

The target of view k is Mitsuba's own render of the true texture with --spp samples and seed
k, the seed every fit iteration uses for that view: the fit's images are the same function of
the texture as the target's, so the truth is an exact minimiser (the consistent, noise-free
problem, as jaxphong's targets are for jaxphong). Loss: mean squared RGB pixel error of one
view; Adam (mi.ad.Adam) steps once per view with the reflectance clamped to [0, 1] after each
step, as Mitsuba's multi-view tutorial does; an iteration is one pass over the views.

What is timed (time.perf_counter):
  solve         from the optimiser's creation until the median absolute texel error over the
                `seen` texels (RGB) first drops to the threshold (1e-3), or --cap-s; each
                iteration renders every view, backpropagates, steps, and reads the texture
                back to NumPy (which waits for Dr.Jit's kernels); the error's evaluation
                itself (a NumPy median) is not counted.
  warm-up       one fit before the timed ones (Dr.Jit compiles its kernels, or loads them from
                its disk cache ~/.drjit), reported apart; with --no-warmup (the whole-process
                run) the one fit is that first one.
Excluded from the solve: imports, building the scene, rendering the targets.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

# Dr.Jit's LLVM backend aborts ("Cannot select ... fminimum") with Debian 12's default LLVM 15;
# setup_mitsuba.sh installs LLVM 19. This must be set before drjit is imported.
os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")

import drjit as dr
import mitsuba as mi
import numpy as np
from timed_loop import (  # (this folder: see timed_loop.py)
    median_error,
    run_to_threshold,
)

VARIANT = "llvm_ad_rgb"
mi.set_variant(VARIANT)
KEY = "mesh.bsdf.reflectance.data"


def build_scene(d: dict, texels: np.ndarray, spp: int) -> mi.Scene:
    """The problem's mesh, views and lights; `texels` (h, w, 3), row 0 at t = 0."""
    bsdf = {"type": "diffuse", "reflectance": {
        "type": "bitmap", "data": mi.TensorXf(np.ascontiguousarray(texels, np.float32)), "raw": True,
        "filter_type": "bilinear", "wrap_mode": "repeat"}}
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    v, f, n, uv = d["positions"], d["faces"], d["normals"], d["uvs"]
    mesh = mi.Mesh("mesh", len(v), len(f), props=props, has_vertex_normals=True, has_vertex_texcoords=True)
    p = mi.traverse(mesh)
    p["vertex_positions"] = dr.ravel(mi.Point3f(np.ascontiguousarray(v.T, np.float32)))
    p["faces"] = dr.ravel(mi.Vector3u(np.ascontiguousarray(f.T, np.uint32)))
    p["vertex_normals"] = dr.ravel(mi.Normal3f(np.ascontiguousarray(n.T, np.float32)))
    # Mitsuba's bitmap reads row 0 at uv.y = 0, as OpenGL reads row 0 at t = 0.
    p["vertex_texcoords"] = dr.ravel(mi.Point2f(np.ascontiguousarray(uv.T, np.float32)))
    p.update()
    scene = {"type": "scene", "integrator": {"type": "direct"}, "mesh": mesh}
    w, h = int(d["width"]), int(d["height"])
    for k, eye in enumerate(d["eyes"]):
        scene[f"sensor{k}"] = {
            "type": "perspective", "fov": float(d["fovy_deg"]), "fov_axis": "y",
            "near_clip": float(d["near"]), "far_clip": float(d["far"]),
            "to_world": mi.ScalarTransform4f().look_at(origin=eye.tolist(), target=d["target"].tolist(),
                                                      up=d["up"].tolist()),
            "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": spp}}
    for k, (to_light, ld) in enumerate(zip(d["light_dirs"], d["light_diffuse"])):
        # Mitsuba's directional emitter takes the direction light travels: -to_light.
        scene[f"light{k}"] = {"type": "directional", "direction": (-np.asarray(to_light, float)).tolist(),
                              "irradiance": {"type": "rgb", "value": (np.pi * np.asarray(ld, float)).tolist()}}
    return mi.load_dict(scene)


def fit_once(scene, targets, d, lr: float, spp: int, cap_s: float, threshold: float) -> dict:
    truth, seen = d["truth"], d["seen"]
    params = mi.traverse(scene)
    params.keep([KEY])
    params[KEY] = mi.TensorXf(np.ascontiguousarray(d["start"], np.float32))
    params.update()
    t0 = time.perf_counter()
    opt = mi.ad.Adam(lr=lr)
    opt[KEY] = params[KEY]
    params.update(opt)

    def iterate():
        for k, target in enumerate(targets):
            # One Adam step per view, as Mitsuba's multi-view tutorial does. (Summing the views'
            # losses, or their backward passes, before one step did not work here: with Mitsuba
            # 3.9.1 only the first mi.render after a params.update passes gradients to the
            # texture, so the other views' texels got none.)
            img = mi.render(scene, params, sensor=k, spp=spp, seed=k)
            dr.backward(dr.mean(dr.square(img - target), axis=None))
            opt.step()
            opt[KEY] = dr.clip(opt[KEY], 0.0, 1.0)
            params.update(opt)
        return np.asarray(opt[KEY])  # waits for this iteration's kernels

    return run_to_threshold(iterate, lambda x: median_error(x, truth, seen), threshold, cap_s, t0)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("problem")
    ap.add_argument("--out", required=True)
    ap.add_argument("--lr", type=float, default=0.02)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3, help="timed fits after the warm-up")
    ap.add_argument("--cap-s", type=float, default=120.0, help="stop a fit after this many seconds")
    ap.add_argument("--no-warmup", action="store_true", help="one fit only (the whole-process run)")
    ap.add_argument("--save", help="write the fitted texture (h, w, 3) here, .npy")
    ap.add_argument("--save-render", help="write view 0 of the true texture here, .npy (H, W, 3)")
    a = ap.parse_args(argv)
    with np.load(a.problem) as z:
        d = {k: z[k] for k in z.files}
    threshold = float(d["threshold"])
    scene = build_scene(d, d["truth"], a.spp)
    targets = []
    for k in range(len(d["eyes"])):
        t = mi.render(scene, sensor=k, spp=a.spp, seed=k)
        dr.eval(t)
        targets.append(t)
    if a.save_render:
        np.save(a.save_render, np.asarray(targets[0]))
    first = fit_once(scene, targets, d, a.lr, a.spp, a.cap_s, threshold)
    runs = []
    if not a.no_warmup and first["seconds_to_threshold"] is not None:
        runs = [fit_once(scene, targets, d, a.lr, a.spp, a.cap_s, threshold) for _ in range(a.repeats)]
    last = (runs or [first])[-1]
    if a.save:
        np.save(a.save, last["fitted"])
    med = lambda key: statistics.median(r[key] for r in runs) if runs else None
    out = {"peer": "mitsuba", "version": mi.__version__, "drjit_version": dr.__version__, "variant": VARIANT,
           "integrator": "direct", "spp": a.spp, "learning_rate": a.lr, "threshold": threshold, "cap_s": a.cap_s,
           "views": len(targets), "width": int(d["width"]), "height": int(d["height"]),
           "texture": list(d["truth"].shape[:2]), "seen_texels": int(d["seen"].sum()),
           "first": {k: v for k, v in first.items() if k != "fitted"},
           "repeats": len(runs), "iterations": med("iterations"),
           "seconds_to_threshold": med("seconds_to_threshold"), "final_error": med("final_error"),
           "iteration_ms": med("seconds") and 1e3 * med("seconds") / med("iterations"),
           "threads": dr.thread_count()}
    with open(a.out + ".tmp", "w") as fh:
        json.dump(out, fh, indent=2)
    os.replace(a.out + ".tmp", a.out)
    f = out["first"]
    print(f"mitsuba {mi.__version__} texture {out['texture']} lr {a.lr}: first fit {f['iterations']} it "
          f"{f['seconds']:.1f} s error {f['final_error']:.2e}; timed {out['seconds_to_threshold']} s")


if __name__ == "__main__":
    main()
