"""The Mitsuba 3 peer of the benchmark (issue 5): render and fit the diffuse colour of an exported scene.

Run it with the peer's own interpreter (built by `benchmarks/peers/setup_mitsuba.sh`), never
with jaxphong's: this file imports only numpy, mitsuba, drjit and the standard library.

    .peers/mitsuba/bin/python benchmarks/peers/mitsuba_peer.py fit SCENE.npz --out OUT.json \\
        [--repeats 3] [--max-iters 500] [--spp 4] [--target-spp 64] [--lr 0.05] \\
        [--extra-lr 0.1 ...] [--extra-spp 16 ...] [--cold-cache] [--compare JAXPHONG.npy] \\
        [--save-render MI.npy]

SCENE.npz is written by `benchmarks/scenes.py:export_npz` (its docstring lists the keys). The
scene is rebuilt in Mitsuba (variant llvm_ad_rgb, `direct` integrator):
  - the mesh from the arrays (mi.Mesh: vertex positions, faces, and vertex normals unless the
    shading is "flat"), with a `diffuse` BSDF of reflectance material_diffuse;
  - a `perspective` sensor at gluLookAt(camera_eye, camera_target, camera_up), vertical field
    of view camera_fovy_deg (fov_axis "y"), near/far clip from the npz, a width x height
    `hdrfilm` with a box reconstruction filter (each sample counts only in its own pixel);
  - a `directional` emitter shining along -light_position.xyz with irradiance
    pi * light_diffuse: Mitsuba's diffuse BSDF is reflectance / pi, so the rendered radiance
    is kd * light_diffuse * max(n . l, 0), OpenGL's colour for these scenes.
Only the diffuse-only, one-directional-light scenes can be expressed exactly (no OpenGL
ambient term, no attenuation, no Phong specular); others are refused.

What is timed (time.perf_counter, all after warm-up, medians):
  forward_ms    mi.render at --spp with the true colour plus the conversion of the image to
                NumPy (which waits for Dr.Jit's kernels): median of --timing-reps renders
                after 3 warm-up renders.
  iteration_ms  one step of the fit loop below (render, loss, dr.backward, mi.ad.Adam step,
                clamp to [0, 1], params.update, and reading the colour back to NumPy to test
                convergence): median over all iterations of the timed fits.
  fit           from fit_diffuse_init, loss = mean squared pixel error (RGB) against a target
                that is Mitsuba's own render at the true colour with --target-spp samples
                (rendered once, outside the timing; the fit renders at --spp with a new seed
                each iteration). Iterations and wall time until the max-abs error of the colour
                against the true value first drops below 1e-2 and below 1e-3; the loop stops
                at 1e-3 or --max-iters. One warm-up fit runs first (Dr.Jit compiles, or loads
                from its disk cache ~/.drjit, its kernels on first use) and is excluded; its
                time is reported as compile_s / first_fit_s. Medians over --repeats fits.
                The forward warm-up and the target render come before it, so the first fit
                reuses their kernels; with --cold-cache nothing comes from an earlier process.
Excluded: building the scene, rendering the target, Python start-up and imports.

--compare REF.npy takes jaxphong's render of the same scene ((H, W, 4) linear RGBA, row 0 at
the top), made with the default python, e.g.
    python -c "import jax, numpy as np, jaxphong as jp; from benchmarks import scenes as S; \\
        np.save('/tmp/jp.npy', np.asarray(jax.jit(jp.render)(S.diffuse_scene())))"
and records the coverage IoU (alpha > 0.5) and the colour differences on pixels both cover.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import shutil
import statistics
import sys
import tempfile
import time

# --cold-cache: Dr.Jit keeps compiled kernels in $HOME/.drjit across processes, so a second run
# of this script loads them instead of compiling. To time real compilation, point HOME at a
# fresh, empty folder for this process (before drjit is imported, which reads it) and delete it
# at exit.
if "--cold-cache" in sys.argv:
    _COLD_HOME = tempfile.mkdtemp(prefix="mitsuba_peer_home_")
    os.environ["HOME"] = _COLD_HOME
    atexit.register(shutil.rmtree, _COLD_HOME, True)

# Dr.Jit's LLVM backend aborts ("Cannot select ... fminimum") with Debian 12's default LLVM 15;
# setup_mitsuba.sh installs LLVM 19. This must be set before drjit is imported.
os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")

import numpy as np  # noqa: E402
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

VARIANT = "llvm_ad_rgb"
mi.set_variant(VARIANT)

KEY = "mesh.bsdf.reflectance.value"  # the fitted parameter in mi.traverse(scene)
THRESHOLDS = (1e-2, 1e-3)
TARGET_SEED = 1 << 20  # the target's samples are independent of every fit iteration's


def load_npz(path: str) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def check_expressible(d: dict) -> list[str]:
    """Refuse what Mitsuba cannot match exactly; return notes on what it matches loosely."""
    zero = lambda k: k not in d or not np.any(np.asarray(d[k]) != 0)
    problems = [f"{k} is not zero" for k in ("global_ambient", "light_ambient", "material_ambient",
                                             "material_specular") if not zero(k)]
    if float(d["light_position"][3]) != 0.0:
        problems.append("the light is not directional (w != 0)")
    if problems:
        sys.exit("mitsuba_peer: this scene has no exact Mitsuba equivalent: " + "; ".join(problems))
    if str(d["shading"]) == "gouraud":
        return ["scene asks for Gouraud shading; Mitsuba shades per pixel with interpolated normals (Phong)"]
    return []


def build_mesh(d: dict, diffuse) -> mi.Mesh:
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": list(map(float, diffuse))}})
    v, f, n = d["vertices"], d["faces"], d["normals"]
    smooth = str(d["shading"]) != "flat"
    mesh = mi.Mesh("mesh", len(v), len(f), props=props, has_vertex_normals=smooth)
    p = mi.traverse(mesh)
    p["vertex_positions"] = dr.ravel(mi.Point3f(np.ascontiguousarray(v.T, np.float32)))
    p["faces"] = dr.ravel(mi.Vector3u(np.ascontiguousarray(f.T, np.uint32)))
    if smooth:
        p["vertex_normals"] = dr.ravel(mi.Normal3f(np.ascontiguousarray(n.T, np.float32)))
    p.update()  # rebuilds the bounding box and the ray-tracing acceleration structure
    return mesh


def build_scene(d: dict, spp: int, pixel_format: str = "rgb", diffuse=None) -> mi.Scene:
    diffuse = d["material_diffuse"] if diffuse is None else diffuse
    lookat = mi.ScalarTransform4f().look_at(origin=d["camera_eye"].tolist(), target=d["camera_target"].tolist(),
                                            up=d["camera_up"].tolist())
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "direct"},
        "sensor": {
            "type": "perspective", "fov": float(d["camera_fovy_deg"]), "fov_axis": "y",
            "near_clip": float(d["camera_near"]), "far_clip": float(d["camera_far"]), "to_world": lookat,
            "film": {"type": "hdrfilm", "width": int(d["width"]), "height": int(d["height"]),
                     "rfilter": {"type": "box"}, "pixel_format": pixel_format},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        # Mitsuba's directional emitter takes the direction light travels: from the light, -l.
        "light": {"type": "directional", "direction": (-np.asarray(d["light_position"][:3], float)).tolist(),
                  "irradiance": {"type": "rgb", "value": (np.pi * np.asarray(d["light_diffuse"], float)).tolist()}},
        "mesh": build_mesh(d, diffuse),
    })


def kernel_stats(hist: list) -> dict:
    """How many JIT kernels were compiled, loaded from the disk cache, or reused in memory."""
    jit = [k for k in hist if k["type"] == dr.KernelType.JIT]
    compiled = [k for k in jit if not k.get("cache_hit")]
    disk = [k for k in jit if k.get("cache_hit") and k.get("cache_disk")]
    return {"launches": len(jit), "compiled": len(compiled), "from_disk_cache": len(disk),
            "compile_s": sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in compiled) / 1e3}


def time_forward(scene: mi.Scene, spp: int, reps: int) -> tuple[float, dict]:
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        for i in range(3):  # warm-up: kernel compilation or disk-cache load
            np.asarray(mi.render(scene, spp=spp, seed=i))
        stats = kernel_stats(dr.kernel_history())
    times = []
    for i in range(reps):
        t = time.perf_counter()
        np.asarray(mi.render(scene, spp=spp, seed=100 + i))  # the conversion waits for the kernels
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3, stats


def fit_once(scene: mi.Scene, target, init, true, lr: float, spp: int, max_iters: int, seed0: int) -> dict:
    """One Adam fit of the diffuse colour; the loop stops once the error is below the last threshold."""
    params = mi.traverse(scene)
    params.keep([KEY])
    params[KEY] = mi.Color3f(*map(float, init))
    params.update()
    opt = mi.ad.Adam(lr=lr)
    opt[KEY] = params[KEY]
    params.update(opt)
    crossed = {th: None for th in THRESHOLDS}
    step_times, err = [], float(np.abs(np.asarray(init) - true).max())
    t0 = time.perf_counter()
    it = 0
    while it < max_iters and crossed[THRESHOLDS[-1]] is None:
        ts = time.perf_counter()
        img = mi.render(scene, params, spp=spp, seed=seed0 + it)
        loss = dr.mean(dr.square(img - target), axis=None)
        dr.backward(loss)
        opt.step()
        opt[KEY] = dr.clip(opt[KEY], 0.0, 1.0)  # keep the reflectance physical, as Mitsuba's tutorials do
        params.update(opt)
        kd = np.asarray(opt[KEY], np.float64).ravel()  # also waits for this iteration's kernels
        it += 1
        now = time.perf_counter()
        step_times.append(now - ts)
        err = float(np.abs(kd - true).max())
        for th in THRESHOLDS:
            if crossed[th] is None and err < th:
                crossed[th] = (it, now - t0)
    return {"crossed": crossed, "iterations": it, "seconds": time.perf_counter() - t0, "final_error": err,
            "final_diffuse": kd.tolist(), "step_times": step_times}


def fit_series(scene, target, init, true, lr, spp, max_iters, repeats, warm_max_iters=None) -> dict:
    """A warm-up fit (timed separately, with kernel statistics), then `repeats` timed fits."""
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        warm = fit_once(scene, target, init, true, lr, spp, warm_max_iters or max_iters, seed0=0)
        stats = kernel_stats(dr.kernel_history())
    runs = [fit_once(scene, target, init, true, lr, spp, max_iters, seed0=10_000 * (r + 1)) for r in range(repeats)]

    def med(values):
        values = [v for v in values if v is not None]
        return statistics.median(values) if len(values) == len(runs) else None  # None if a run never got there

    out = {"optimiser": "adam", "learning_rate": lr, "spp": spp, "repeats": repeats}
    for th in THRESHOLDS:
        tag = f"{th:.0e}".replace("e-0", "e-")
        out[f"iters_to_{tag}"] = med([r["crossed"][th] and r["crossed"][th][0] for r in runs])
        out[f"seconds_to_{tag}"] = med([r["crossed"][th] and r["crossed"][th][1] for r in runs])
        out[f"runs_reaching_{tag}"] = sum(r["crossed"][th] is not None for r in runs)
    out["final_error"] = statistics.median(r["final_error"] for r in runs)
    out["final_errors"] = [r["final_error"] for r in runs]
    out["final_diffuse"] = runs[len(runs) // 2]["final_diffuse"]
    out["iterations"] = statistics.median(r["iterations"] for r in runs)
    out["iteration_ms"] = statistics.median(t for r in runs for t in r["step_times"]) * 1e3
    c = warm["crossed"][THRESHOLDS[0]]
    out["first_fit_s_to_1e-2"] = c[1] if c else None
    out["first_fit_iterations"] = warm["iterations"]
    out["first_fit_s"] = warm["seconds"]
    out["first_iteration_ms"] = warm["step_times"][0] * 1e3
    out["first_fit_kernels"] = stats
    return out


def compare(mine: np.ndarray, ref_path: str) -> dict:
    """Coverage IoU and colour differences against jaxphong's (H, W, 4) render."""
    ref = np.load(ref_path)
    if ref.shape != mine.shape:
        return {"error": f"shape {ref.shape} != {mine.shape}"}
    ca, cb = mine[..., 3] > 0.5, ref[..., 3] > 0.5
    both = ca & cb
    diff = np.abs(mine[..., :3] - ref[..., :3])
    # "Interior": covered by both and fully covered in Mitsuba's render, i.e. away from the
    # silhouette, where Mitsuba's box filter averages partly covered pixels while jaxphong
    # samples each pixel's centre once.
    inner = both & (mine[..., 3] > 0.999)
    return {"reference": ref_path, "coverage_iou": float((ca & cb).sum() / max((ca | cb).sum(), 1)),
            "covered_pixels_mitsuba": int(ca.sum()), "covered_pixels_reference": int(cb.sum()),
            "mean_abs_diff_rgb": diff[both].mean(0).tolist(), "max_abs_diff_rgb": diff[both].max(0).tolist(),
            "interior_mean_abs_diff_rgb": diff[inner].mean(0).tolist(),
            "interior_max_abs_diff_rgb": diff[inner].max(0).tolist(),
            "interior_p99_abs_diff": float(np.percentile(diff[inner].max(-1), 99)),
            "brightest_pixel_mitsuba": list(map(int, np.unravel_index(np.argmax(mine[..., :3].sum(-1)), ca.shape))),
            "brightest_pixel_reference": list(map(int, np.unravel_index(np.argmax(ref[..., :3].sum(-1)), cb.shape)))}


def cmd_fit(a) -> None:
    d = load_npz(a.scene)
    notes = check_expressible(d)
    true = np.asarray(d["material_diffuse"], np.float64)
    init = np.asarray(d["fit_diffuse_init"], np.float64)
    out = {"peer": "mitsuba", "version": mi.__version__, "drjit_version": dr.__version__, "variant": VARIANT,
           "integrator": "direct", "spp": a.spp, "target_spp": a.target_spp,
           "libllvm": os.environ["DRJIT_LIBLLVM_PATH"], "threads": dr.thread_count(),
           "scene": {"path": a.scene, "faces": int(len(d["faces"])), "vertices": int(len(d["vertices"])),
                     "width": int(d["width"]), "height": int(d["height"]), "shading": str(d["shading"]),
                     "diffuse_true": true.tolist(), "diffuse_init": init.tolist()}}

    if a.compare or a.save_render:  # RGBA render at the target's spp, for checking against jaxphong
        img = np.asarray(mi.render(build_scene(d, a.target_spp, "rgba"), spp=a.target_spp, seed=TARGET_SEED))
        if a.save_render:
            np.save(a.save_render, img)
            mi.util.write_bitmap(os.path.splitext(a.save_render)[0] + ".png", img)
        if a.compare:
            out["verification"] = dict(compare(img, a.compare), spp=a.target_spp)

    scene = build_scene(d, a.spp)
    out["forward_ms"], out["forward_warmup_kernels"] = time_forward(scene, a.spp, a.timing_reps)
    out["cold_kernel_cache"] = a.cold_cache

    target = mi.render(scene, spp=a.target_spp, seed=TARGET_SEED)  # at the true colour
    dr.eval(target)
    fit = fit_series(scene, target, init, true, a.lr, a.spp, a.max_iters, a.repeats)
    out["iteration_ms"] = fit["iteration_ms"]
    out["compile_s"] = fit["first_fit_s_to_1e-2"]  # the first fit's time, compilation included
    if out["compile_s"] is not None and fit["seconds_to_1e-2"] is not None:
        out["compile_overhead_s"] = out["compile_s"] - fit["seconds_to_1e-2"]
    out["fit"] = fit

    # Variants (one timed fit each after a short warm-up): other learning rates, other spp.
    variants = [(lr, a.spp) for lr in a.extra_lr] + [(a.lr, s) for s in a.extra_spp]
    out["fit_variants"] = [fit_series(scene, target, init, true, lr, s, a.max_iters, 1, warm_max_iters=3)
                           for lr, s in variants]

    notes.append(
        f"target = Mitsuba's own render at the true colour with {a.target_spp} spp; fits render at their spp "
        "with a new seed per iteration; loss = mean squared RGB pixel error; Adam with clamping to [0, 1]; "
        "thresholds are first crossings of max|kd - kd_true| (Adam may oscillate back above them); "
        "each iteration reads kd back to NumPy (a sync) to test convergence; compile_s = first (warm-up) "
        "fit's wall time to 1e-2 (kernels compiled or loaded from Dr.Jit's disk cache ~/.drjit: see "
        "cold_kernel_cache, forward_warmup_kernels and fit.first_fit_kernels); Dr.Jit uses all CPU cores.")
    out["notes"] = " ".join(notes)

    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=2)
    f = out["fit"]
    fmt = lambda x, p: "n/a" if x is None else f"{x:{p}}"
    print(f"mitsuba {out['version']} {VARIANT} {out['scene']['faces']} faces {out['scene']['width']}x"
          f"{out['scene']['height']} {a.spp} spp: forward {out['forward_ms']:.1f} ms, iteration "
          f"{out['iteration_ms']:.1f} ms, fit lr {a.lr}: 1e-2 in {fmt(f['iters_to_1e-2'], 'g')} it / "
          f"{fmt(f['seconds_to_1e-2'], '.3f')} s, 1e-3 in {fmt(f['iters_to_1e-3'], 'g')} it / "
          f"{fmt(f['seconds_to_1e-3'], '.3f')} s, final error {f['final_error']:.2e}, first fit "
          f"{fmt(out['compile_s'], '.2f')} s" + (f", IoU {out['verification']['coverage_iou']:.4f}"
                                                   if "verification" in out else "") + f" -> {a.out}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fit", help="time forward, one Adam iteration and the diffuse-colour fit")
    f.add_argument("scene")
    f.add_argument("--out", required=True)
    f.add_argument("--repeats", type=int, default=3, help="timed fits (after one warm-up fit)")
    f.add_argument("--max-iters", type=int, default=500)
    f.add_argument("--spp", type=int, default=4)
    f.add_argument("--target-spp", type=int, default=64)
    f.add_argument("--lr", type=float, default=0.05)
    f.add_argument("--timing-reps", type=int, default=20, help="forward renders timed (after 3 warm-up)")
    f.add_argument("--extra-lr", type=float, nargs="*", default=[], help="also fit with these learning rates")
    f.add_argument("--extra-spp", type=int, nargs="*", default=[], help="also fit at these spp")
    f.add_argument("--compare", help="jaxphong's (H, W, 4) render of the same scene, .npy")
    f.add_argument("--cold-cache", action="store_true",
                   help="start from an empty Dr.Jit kernel cache, so that compile_s includes compilation")
    f.add_argument("--save-render", help="write Mitsuba's RGBA render (target spp) here, .npy (+ .png)")
    a = ap.parse_args(argv)
    cmd_fit(a)


if __name__ == "__main__":
    main()
