"""The jaxrenderer peer: render a benchmark scene (.npz) with jaxrenderer and time it.

Run with the peer's own venv (see `setup_jaxrenderer.sh`), never with jaxphong's JAX:

    .peers/jaxrenderer/bin/python benchmarks/peers/jaxrenderer_peer.py render SCENE.npz \
        --out OUT.json [--cap-s 60] [--repeats 3] [--grad] [--reference REF.npy] \
        [--save-image IMG.npy] [--mem-gb 8]

SCENE.npz is written by `benchmarks/scenes.py:export_npz`. REF.npy is jaxphong's
(H, W, 4) RGBA render of the same scene (row 0 = image top), made with the default
python, e.g.

    python -c "import jax, numpy as np, jaxphong as jp; from benchmarks import scenes as S; \
        sc = S.render_scene('suzanne', 128, 'phong'); S.export_npz(sc, '/tmp/s.npz'); \
        np.save('/tmp/s_ref.npy', np.asarray(jax.jit(jp.render)(sc)))"

This file never imports jaxphong; it only reads that image, to report the coverage IoU
of the two silhouettes (and the mean RGB difference where both cover a pixel).

Installed as: jaxrenderer 0.3.2 on JAX/jaxlib 0.4.13 (the last JAX that still accepts
the `jax_array` option jaxrenderer sets at import, jaxrenderer issue 18), so no shim.

How the scene is expressed in jaxrenderer (`Renderer.render`, its Phong-reflection
texture shader, which is per-pixel Phong shading):
  - mesh: vertices, faces, per-vertex normals as given; a 1x1 white texture so the
    texture factor is 1; the 1x1 specular map holds the material shininess.
  - camera: the library's own gluLookAt view and gluPerspective projection
    (vertical fov, aspect W/H, near/far). Its viewport samples pixel i at NDC
    (i - W/2)/(W/2), a pixel *corner*; the viewport's lower bound is set to -0.5 so it
    samples pixel centres as OpenGL (and jaxphong) do. The canvas is (W, H) with
    y = 0 at the bottom; it is flipped to (H, W), row 0 = top, for comparison.
  - light: jaxrenderer has only one directional light ("parallel light"). The scene's
    point light (w = 1) becomes the direction from the mesh's bounding-box centre to
    the light; OpenGL's attenuation 1/(k0 + k1 d + k2 d^2) is applied once, at that
    centre's distance d, to the light's ambient, diffuse and specular (jaxrenderer
    has no attenuation). Its colour = ambient + (diffuse * max(n.l, 0) +
    specular * max(r.e, 0)^shininess) * light colour, with e = (0, 0, 1) in eye space
    (an infinite viewer, as GL_LIGHT_MODEL_LOCAL_VIEWER = false). We pass
      ambient  = material_ambient * (global_ambient + att * light_ambient)
      diffuse  = att * material_diffuse * light_diffuse   (the fitted parameter)
      specular = att * material_specular * light_specular,  light colour = 1.
    Differences left: Phong's reflection vector r.e, not OpenGL's Blinn half vector
    n.h (a wider highlight at the same exponent); specular not gated by n.l > 0;
    attenuation constant over the mesh; back faces culled (jaxphong does not cull).
  - the image is clipped to [0, 1] as OpenGL clamps colours.

What is timed (float32, jax.jit of one function that builds the buffers, merges the
model and calls `Renderer.render`; the scene arrays are arguments, built once):
  - compile_s: lower + compile of that function (jit's ahead-of-time path), apart;
  - first_call_s: the first execution after compiling (not in forward_ms);
  - forward_ms: median of --repeats further executions (block_until_ready);
  - with --grad: jit(grad(sum(image**2))) w.r.t. material_diffuse (RGB): its
    compile apart (grad_compile_s), then one execution (backward_ms; it includes the
    forward pass it differentiates), and whether the gradient is finite.
Excluded: process start, imports, reading the .npz, building the scene arrays.

Cap: the forward cost is predicted as pixels * triangles * 41 ns (jaxrenderer tests
every triangle at every pixel; 12-41 ns per pair measured on this machine). If that
exceeds --cap-s nothing runs; if compile + first call exceeds it, no more is run.
The work runs in a child process: before each further step the child checks that the
step's estimate still fits 2 x cap, and the parent kills it at 2 x cap (or when its
resident memory passes --mem-gb), keeping whatever figures it had written.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

NS_PER_PAIR = 41.0  # the slowest cost per pixel-triangle pair measured here
# One grad call costs 1.0-1.6 forward calls here (the gradient w.r.t. the diffuse colour
# needs no per-pair residuals); 2 leaves a margin when checking that it fits the budget.
BACKWARD_OVER_FORWARD = 2.0


# ----------------------------------------------------------------------------- parent

def _rss_bytes(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _read_json(path: str) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def _coverage_compare(image_path: str, reference_path: str) -> dict:
    """Coverage IoU (and mean |RGB| difference where both cover) against jaxphong's image."""
    ours = np.load(image_path)  # (H, W, 4): rgb + coverage, row 0 = top
    ref = np.load(reference_path)  # (H, W, 4) RGBA from jaxphong
    if ours.shape[:2] != ref.shape[:2]:
        return {"coverage_iou": None, "compare_error": f"shape {ours.shape} vs reference {ref.shape}"}
    a, b = ours[..., 3] > 0.5, ref[..., 3] > 0
    both = a & b
    union = int((a | b).sum())
    return {
        "coverage_iou": (int(both.sum()) / union) if union else None,
        "coverage_pixels": int(a.sum()), "reference_coverage_pixels": int(b.sum()),
        "mean_abs_rgb_diff_on_overlap": float(np.abs(ours[..., :3] - ref[..., :3])[both].mean()) if both.any() else None,
    }


def render_command(args: argparse.Namespace) -> int:
    scene = np.load(args.scene)
    width, height, faces = int(scene["width"]), int(scene["height"]), int(scene["faces"].shape[0])
    pairs = width * height * faces
    predicted_s = pairs * NS_PER_PAIR * 1e-9
    out = {
        # read from the installed metadata so a skipped run still names them (the child,
        # which imports them, overwrites them with what it imported)
        "peer": "jaxrenderer", "version": md.version("jaxrenderer"), "jax_version": md.version("jax"),
        "shim": "none: jax==0.4.13 still accepts the jax_array option",
        "scene": {"file": os.path.abspath(args.scene), "faces": faces, "width": width, "height": height,
                  "shading": str(scene["shading"])},
        "compile_s": None, "first_call_s": None, "forward_ms": None, "forward_ms_all": [],
        "grad_compile_s": None, "backward_ms": None, "grad_finite": None, "grad": None,
        "cap_s": args.cap_s, "predicted_forward_s": predicted_s, "skipped": None, "notes": [],
    }
    start = time.perf_counter()
    if predicted_s > args.cap_s:
        out["skipped"] = f"predicted {predicted_s:.1f} s > cap {args.cap_s:g} s"
    else:
        with tempfile.TemporaryDirectory() as tmp:
            partial_path, image_path = os.path.join(tmp, "partial.json"), os.path.join(tmp, "image.npy")
            cmd = [sys.executable, os.path.abspath(__file__), "_child", args.scene, "--partial", partial_path,
                   "--image", image_path, "--cap-s", str(args.cap_s), "--repeats", str(args.repeats)]
            if args.grad:
                cmd.append("--grad")
            child = subprocess.Popen(cmd)
            limit_s, mem_limit = 2.0 * args.cap_s, args.mem_gb * 2**30
            killed = None
            peak_rss = 0
            while child.poll() is None:
                time.sleep(0.1)
                rss = _rss_bytes(child.pid)
                peak_rss = max(peak_rss, rss)
                if time.perf_counter() - start > limit_s:
                    killed = f"killed at {limit_s:g} s (2 x cap)"
                elif rss > mem_limit:
                    killed = f"killed at {rss / 2**30:.1f} GiB resident > --mem-gb {args.mem_gb:g}"
                if killed:
                    child.kill()
                    child.wait()
                    break
            out.update(_read_json(partial_path))
            out["peak_rss_mb"] = round(peak_rss / 2**20)
            if killed:
                out["skipped"] = f"{killed}; figures so far are kept"
            elif child.returncode != 0 and not out.get("skipped"):
                out["skipped"] = f"child exited with status {child.returncode}"
            if os.path.exists(image_path):
                if args.reference:
                    out.update(_coverage_compare(image_path, args.reference))
                if args.save_image:
                    np.save(args.save_image, np.load(image_path))
    out["wall_s"] = time.perf_counter() - start
    if out["forward_ms"] is not None:
        out["ns_per_pixel_triangle"] = out["forward_ms"] * 1e6 / pairs
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    fmt = lambda x, spec: "-" if x is None else format(x, spec)
    print(f"jaxrenderer {out['version']} (jax {out['jax_version']}) F={faces} {width}x{height}: "
          f"compile {fmt(out['compile_s'], '.2f')} s, forward {fmt(out['forward_ms'], '.1f')} ms, "
          f"backward {fmt(out['backward_ms'], '.1f')} ms, grad finite {out['grad_finite']}, "
          f"IoU {fmt(out.get('coverage_iou'), '.4f')}, skipped: {out['skipped']}")
    return 0


# ----------------------------------------------------------------------------- child

def child_command(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    budget_s = 2.0 * args.cap_s
    rec: dict = {"notes": []}

    def save():  # written after every step, so a kill keeps what was measured
        tmp = args.partial + ".tmp"
        with open(tmp, "w") as f:
            json.dump(rec, f)
        os.replace(tmp, args.partial)

    def fits(estimate_s: float) -> bool:
        return time.perf_counter() - t_start + estimate_s <= budget_s

    import jax
    import jax.numpy as jnp
    import renderer as jr  # jaxrenderer
    from renderer.geometry import Camera

    rec.update(version=md.version("jaxrenderer"), jax_version=jax.__version__,
               jaxlib_version=md.version("jaxlib"), device=str(jax.devices()[0]))
    save()

    s = np.load(args.scene)
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float64), jnp.float32)
    width, height = int(s["width"]), int(s["height"])
    if str(s["shading"]) != "phong":
        rec["notes"].append(f"scene shading is {s['shading']!s}; jaxrenderer's shader is per-pixel Phong regardless")

    verts = np.asarray(s["vertices"], np.float64)
    centre = (verts.min(0) + verts.max(0)) / 2
    pos = np.asarray(s["light_position"], np.float64)
    if pos[3] == 0:
        direction, att = pos[:3], 1.0  # already directional: no attenuation in OpenGL either
    else:
        to_light = pos[:3] / pos[3] - centre
        d = float(np.linalg.norm(to_light))
        k0 = float(s["light_constant_attenuation"]) if "light_constant_attenuation" in s else 1.0
        k1 = float(s["light_linear_attenuation"]) if "light_linear_attenuation" in s else 0.0
        k2 = float(s["light_quadratic_attenuation"]) if "light_quadratic_attenuation" in s else 0.0
        direction, att = to_light, 1.0 / (k0 + k1 * d + k2 * d * d)
        rec["notes"].append(f"point light -> directional light from the mesh centre, attenuation "
                            f"{att:.4f} at distance {d:.3f} applied uniformly")
    rec["notes"].append("specular: Phong reflection vector r.e (jaxphong's scene uses OpenGL's Blinn half vector n.h)")
    rec["notes"].append("jaxrenderer culls back faces; jaxphong does not")

    model = jr.Model.create(
        verts=f32(verts), norms=f32(s["normals"]), uvs=jnp.zeros((verts.shape[0], 2), jnp.float32),
        faces=jnp.asarray(s["faces"], jnp.int32), diffuse_map=jnp.ones((1, 1, 3), jnp.float32),
        specular_map=jnp.full((1, 1), float(s["material_shininess"]), jnp.float32))
    obj = jr.ModelObject(model=model)

    eye, target, up = f32(s["camera_eye"]), f32(s["camera_target"]), f32(s["camera_up"])
    camera = Camera.create(
        view=Camera.view_matrix(eye=eye, centre=target, up=up),
        projection=Camera.perspective_projection_matrix(
            fovy=float(s["camera_fovy_deg"]), aspect=width / height,
            z_near=float(s["camera_near"]), z_far=float(s["camera_far"])),
        # -0.5: sample pixel centres (OpenGL), not the library's default pixel corners
        viewport=Camera.viewport_matrix(lowerbound=jnp.array([-0.5, -0.5], jnp.float32),
                                        dimension=jnp.array([width, height]), depth=1.0),
        view_inv=Camera.view_matrix_inv(eye=eye, centre=target, up=up))

    rec["notes"].append("image clipped to [0, 1] (OpenGL's colour clamp) inside the timed function")
    ka, ks = np.asarray(s["material_ambient"]), np.asarray(s["material_specular"])
    ambient = f32(ka * (np.asarray(s["global_ambient"]) + att * np.asarray(s["light_ambient"])))
    specular = f32(att * ks * np.asarray(s["light_specular"]))
    diffuse_light = f32(att * np.asarray(s["light_diffuse"]))
    kd = f32(s["material_diffuse"])

    def render(kd, obj, camera, direction, ambient, diffuse_light, specular):
        light = jr.LightParameters(direction=direction, colour=jnp.ones(3, jnp.float32), ambient=ambient,
                                   diffuse=kd * diffuse_light, specular=specular)
        buffers = jr.Renderer.create_buffers(width=width, height=height,
                                             colour_default=jnp.zeros(3, jnp.float32),
                                             zbuffer_default=jnp.array(1.0, jnp.float32))
        zbuffer, (canvas,) = jr.Renderer.render(model=jr.merge_objects([obj]), light=light,
                                                camera=camera, buffers=buffers)
        # (W, H) with y up -> (H, W), row 0 = top; colours clamped as OpenGL does
        image = jnp.clip(canvas, 0.0, 1.0).transpose(1, 0, 2)[::-1]
        covered = (zbuffer < 1.0).T[::-1]
        return image, covered

    scene_args = (obj, camera, f32(direction), ambient, diffuse_light, specular)

    t = time.perf_counter()
    forward = jax.jit(render).lower(kd, *scene_args).compile()
    rec["compile_s"] = time.perf_counter() - t
    save()
    t = time.perf_counter()
    image, covered = jax.block_until_ready(forward(kd, *scene_args))
    first = time.perf_counter() - t
    rec["first_call_s"] = first
    np.save(args.image, np.concatenate([np.asarray(image), np.asarray(covered, np.float32)[..., None]], -1))
    save()
    if rec["compile_s"] + first > args.cap_s:
        rec["skipped"] = (f"compile + first call {rec['compile_s'] + first:.1f} s > cap {args.cap_s:g} s; "
                          "no further runs")
        save()
        return 0

    # One untimed warm-up call where it fits the cap (jaxphong and Mesa get two, but their
    # calls take milliseconds; jaxrenderer's take seconds and vary little).
    if fits(2 * first):
        jax.block_until_ready(forward(kd, *scene_args))
        rec["notes"].append("one untimed warm-up call")
    times = []
    for _ in range(args.repeats):
        if not fits(first):
            rec["notes"].append(f"only {len(times)} of {args.repeats} repeats fit 2 x cap")
            break
        t = time.perf_counter()
        jax.block_until_ready(forward(kd, *scene_args))
        times.append(time.perf_counter() - t)
        rec["forward_ms_all"] = [1e3 * x for x in times]
        rec["forward_ms"] = 1e3 * float(np.median(times))
        save()
    per_forward = float(np.median(times)) if times else first

    if args.grad:
        loss = lambda kd, *a: jnp.sum(render(kd, *a)[0] ** 2)
        if not fits(BACKWARD_OVER_FORWARD * per_forward + rec["compile_s"]):
            rec["notes"].append(f"grad skipped: ~{BACKWARD_OVER_FORWARD:g} forward times would pass 2 x cap")
        else:
            t = time.perf_counter()
            grad = jax.jit(jax.grad(loss)).lower(kd, *scene_args).compile()
            rec["grad_compile_s"] = time.perf_counter() - t
            save()
            if not fits(BACKWARD_OVER_FORWARD * per_forward):
                rec["notes"].append("grad compiled but its run would pass 2 x cap")
            else:
                t = time.perf_counter()
                g = np.asarray(jax.block_until_ready(grad(kd, *scene_args)))
                rec["backward_ms"] = 1e3 * (time.perf_counter() - t)
                rec["grad"] = g.tolist()  # NaN is written as NaN (json allows it in Python)
                rec["grad_finite"] = bool(np.isfinite(g).all())
                save()
    rec["child_peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    save()
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render and time a scene")
    r.add_argument("scene")
    r.add_argument("--out", required=True)
    r.add_argument("--cap-s", type=float, default=60.0)
    r.add_argument("--repeats", type=int, default=3)
    r.add_argument("--grad", action="store_true")
    r.add_argument("--reference", help="jaxphong's (H, W, 4) render of the scene, .npy, for the coverage IoU")
    r.add_argument("--save-image", help="write our (H, W, 4) image (rgb + coverage) here, .npy")
    r.add_argument("--mem-gb", type=float, default=8.0, help="kill the run past this resident memory")
    c = sub.add_parser("_child")  # internal: the guarded worker
    c.add_argument("scene")
    c.add_argument("--partial", required=True)
    c.add_argument("--image", required=True)
    c.add_argument("--cap-s", type=float, required=True)
    c.add_argument("--repeats", type=int, required=True)
    c.add_argument("--grad", action="store_true")
    args = p.parse_args(argv)
    return render_command(args) if args.command == "render" else child_command(args)


if __name__ == "__main__":
    sys.exit(main())
