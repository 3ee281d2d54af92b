"""Speed figures for the renderer (against Mesa llvmpipe) and for fitting.

    python -m benchmarks.render_and_fit [--quick] [--out results/]

Prints a table and writes results/render_and_fit.csv. Medians of repeated warm runs
(compilation excluded and reported apart). Mesa is timed through the same helper the
conformance tests use (client arrays, a float32 framebuffer, glFinish and glReadPixels),
which is what a user of PyOpenGL pays per image.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import time

import jax
import numpy as np

import fitting
import jaxphong as jp

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))


def median_time(f, repeats):
    f()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bunny_scene(size, shading="gouraud", mesh="meshes/stanford-bunny.obj", loaded=None):
    cam = {"eye": [0.05, 0.15, 0.33], "target": [-0.017, 0.11, 0], "fovy_deg": 40, "near": 0.05, "far": 5}
    return jp.scene_from_dict({"mesh": {"path": mesh}, "image": {"width": size, "height": size}, "camera": cam,
                               "shading": shading, "lights": [{"position": [0.3, 0.5, 0.5, 1], "linear_attenuation": 0.5}],
                               "material": {"specular": [0.4, 0.4, 0.4], "shininess": 30}},
                              base_dir=jp.example_path("."), mesh=loaded)


def sphere_mesh(subdivisions):
    import trimesh
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.08)
    v = np.asarray(s.vertices) + np.array([-0.017, 0.11, 0])
    return jp.Mesh(v, np.asarray(s.faces))


def render_rows(quick):
    import mesa_gl
    have_mesa = mesa_gl.available()
    rows = []
    repeats = 3 if quick else 7
    sizes = [128, 256, 512] if quick else [128, 256, 512, 1024]
    for size in sizes:
        for shading in (["gouraud"] if quick else ["flat", "gouraud", "phong"]):
            s = bunny_scene(size, shading)
            rows.append(measure(s, f"bunny {s.mesh.faces.shape[0]} tris", shading, size, repeats, have_mesa))
    for sub in ([4, 6] if quick else [4, 5, 6, 7]):
        m = sphere_mesh(sub)
        s = bunny_scene(512, "gouraud", loaded=m)
        rows.append(measure(s, f"sphere {m.faces.shape[0]} tris", "gouraud", 512, repeats, have_mesa))
    return rows


def measure(scene, label, shading, size, repeats, have_mesa):
    import mesa_gl
    render = jax.jit(jp.render)
    t = time.perf_counter()
    jax.block_until_ready(render(scene))
    compile_s = time.perf_counter() - t
    ours = median_time(lambda: jax.block_until_ready(render(scene)), repeats)
    raster = jax.jit(jp.rasterize_scene)
    jax.block_until_ready(raster(scene).triangle)
    ours_raster = median_time(lambda: jax.block_until_ready(raster(scene).triangle), repeats)
    mesa = median_time(lambda: mesa_gl.render(scene), repeats) if have_mesa else float("nan")
    return {"case": label, "shading": shading, "pixels": size * size, "triangles": int(scene.mesh.faces.shape[0]),
            "jaxphong_ms": 1e3 * ours, "jaxphong_raster_ms": 1e3 * ours_raster, "compile_s": compile_s,
            "mesa_ms": 1e3 * mesa, "ratio": ours / mesa}


def fit_rows(quick):
    import equinox as eqx
    import jax.numpy as jnp
    rows = []
    truth = jp.load_scene(jp.example_path("spot.json")).replace(shading="gouraud")
    target = np.asarray(jax.jit(jp.render)(truth))
    m = truth.material
    guess = truth.replace(material=eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), m,
                                               (jnp.array([0.3, 0.6, 0.5, 1.0]), jnp.array([0.2, 0.25, 0.3, 1.0]),
                                                jnp.asarray(15.0))))
    for solver in (["lm"] if quick else ["lm", "dogleg", "gauss-newton", "bfgs", "adam"]):
        results = [fitting.fit(guess, target, "kd,ks,shininess", solver=solver, max_steps=500)
                   for _ in range(3 if quick else 5)]
        r = results[-1]
        truth_vals = np.concatenate([np.asarray(truth.material.diffuse[:3]), np.asarray(truth.material.specular[:3]),
                                     [float(truth.material.shininess)]])
        est = np.concatenate([r.params[k] for k in ("material.diffuse", "material.specular", "material.shininess")])
        rows.append({"case": "spot 256x256 gouraud, kd+ks+shininess", "solver": solver, "status": r.status,
                     "steps": r.steps, "solve_s": statistics.median(x.seconds for x in results),
                     "per_step_ms": 1e3 * statistics.median(x.seconds / max(x.steps, 1) for x in results),
                     "compile_s": results[0].compile_seconds,
                     "max_rel_err": float(np.max(np.abs(est - truth_vals) / truth_vals))})
    return rows


def fit_scaling_rows(quick):
    """Per-step cost of a phong-shaded fit against the triangle count (pixels held similar)."""
    import equinox as eqx
    import jax.numpy as jnp
    rows = []
    meshes = [("bunny", None), ("sphere", 5), ("sphere", 7)] if not quick else [("bunny", None), ("sphere", 7)]
    for kind, sub in meshes:
        scene = bunny_scene(256, "phong", loaded=None if sub is None else sphere_mesh(sub))
        target = np.asarray(jax.jit(jp.render)(scene))
        m = scene.material
        guess = scene.replace(material=eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), m,
                                                   (jnp.array([0.3, 0.6, 0.5, 1.0]), jnp.array([0.2, 0.2, 0.2, 1.0]),
                                                    jnp.asarray(12.0))))
        results = [fitting.fit(guess, target, "kd,ks,shininess") for _ in range(3)]
        rows.append({"mesh": kind, "triangles": int(scene.mesh.faces.shape[0]),
                     "covered_pixels": int(np.asarray(target[..., 3] > 0).sum()),
                     "steps": results[-1].steps, "status": results[-1].status,
                     "per_step_ms": 1e3 * statistics.median(r.seconds / max(r.steps, 1) for r in results)})
    return rows


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default="results")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}, {os.cpu_count()} cores")
    render = render_rows(args.quick)
    print(f"\n{'case':24s} {'shading':8s} {'size':>6s} {'jaxphong ms':>12s} {'(raster)':>9s} {'Mesa ms':>9s} {'ratio':>6s} {'compile s':>9s}")
    for r in render:
        print(f"{r['case']:24s} {r['shading']:8s} {int(np.sqrt(r['pixels'])):6d} {r['jaxphong_ms']:12.1f} "
              f"{r['jaxphong_raster_ms']:9.1f} {r['mesa_ms']:9.1f} {r['ratio']:6.2f} {r['compile_s']:9.1f}")
    fits = fit_rows(args.quick)
    print(f"\n{'fit':40s} {'solver':13s} {'status':10s} {'steps':>5s} {'solve s':>8s} {'ms/step':>8s} {'max rel err':>12s}")
    for r in fits:
        print(f"{r['case']:40s} {r['solver']:13s} {r['status']:10s} {r['steps']:5d} {r['solve_s']:8.3f} "
              f"{r['per_step_ms']:8.1f} {r['max_rel_err']:12.2e}")
    scaling = fit_scaling_rows(args.quick)
    print(f"\n{'phong fit, 256x256':20s} {'triangles':>10s} {'covered px':>11s} {'steps':>6s} {'ms/step':>8s}")
    for r in scaling:
        print(f"{r['mesh']:20s} {r['triangles']:10d} {r['covered_pixels']:11d} {r['steps']:6d} {r['per_step_ms']:8.1f}")
    with open(os.path.join(args.out, "fit_scaling.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(scaling[0]))
        w.writeheader()
        w.writerows(scaling)
    with open(os.path.join(args.out, "render_and_fit.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=sorted({k for r in render for k in r}))
        w.writeheader()
        w.writerows(render)
    with open(os.path.join(args.out, "fit.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=sorted({k for r in fits for k in r}))
        w.writeheader()
        w.writerows(fits)


if __name__ == "__main__":
    main()
