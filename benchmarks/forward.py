"""Forward render and gradient grid: jaxphong against Mesa llvmpipe and jaxrenderer.

Each jaxphong case runs in a fresh process (`benchmarks.forward_case`, see there for
exactly what is timed and how peak memory is read). Mesa draws the same scene in
`tests/mesa_gl.py`'s worker process (`benchmarks.mesa_timing`): fixed-function OpenGL
for flat and gouraud, the GLSL per-fragment path for phong. jaxrenderer runs in its own
venv on the phong cases (`benchmarks/peers/jaxrenderer_peer.py`, scene exported with
`scenes.export_npz`), capped in time by the peer; once a case is over the cap, every
larger case (no fewer triangles and no fewer pixels) is marked skipped without running.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time

from . import peer_runner
from .common import REPO, fmt, ratio, run_command, table, write_csv

SHADINGS = ("flat", "gouraud", "phong")
MESH_NAMES = ("suzanne", "spot", "teapot", "bunny", "sphere5k", "sphere20k", "sphere82k", "sphere328k")
SIZES = (128, 256, 512, 1024)


def grid(quick: bool) -> list[dict]:
    """The cases: dicts of mesh, size, shading, grad (also measure the gradient)."""
    if not quick:
        return [{"mesh": m, "size": s, "shading": sh, "grad": True}
                for sh in SHADINGS for m in MESH_NAMES for s in SIZES]
    # Quick: enough to check every bar and see both growth rates, in a few minutes. The
    # gradient only where it answers something: the bar case's size, and one case small
    # enough for jaxrenderer's backward pass.
    grad = {("bunny", 512), ("suzanne", 128)}
    cases = [{"mesh": m, "size": s, "shading": "gouraud", "grad": (m, s) == ("bunny", 512)}
             for m in ("suzanne", "bunny", "sphere5k", "sphere328k") for s in (128, 512)]
    cases.append({"mesh": "bunny", "size": 1024, "shading": "gouraud", "grad": False})
    cases += [{"mesh": m, "size": s, "shading": "phong", "grad": (m, s) in grad}
              for m in ("suzanne", "bunny") for s in (128, 512)]
    return cases


def run_case(case: dict, repeats: int, timeout_s: float, save_image: str | None = None,
             min_seconds: float = 1.0) -> dict:
    """One jaxphong case in a fresh interpreter; its JSON, or an error row."""
    cmd = [sys.executable, "-m", "benchmarks.forward_case", case["mesh"], str(case["size"]), case["shading"],
           "--repeats", str(repeats), "--min-seconds", str(min_seconds)] + (["--grad"] if case["grad"] else [])
    if save_image:
        cmd += ["--save-image", save_image]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [REPO, os.environ.get("PYTHONPATH")])))
    base = {"mesh": case["mesh"], "size": case["size"], "pixels": case["size"] ** 2, "shading": case["shading"],
            "grad": case["grad"]}
    done = run_command(cmd, timeout_s, cwd=REPO, env=env)
    if done is None:
        return {**base, "error": f"timed out after {timeout_s:.0f} s"}
    code, stdout, stderr = done
    if code != 0:
        tail = (stderr or "").strip().splitlines()[-1:] or ["no output"]
        return {**base, "error": f"exit {code}: {tail[0][:200]}"}
    return {**json.loads(stdout.strip().splitlines()[-1]), "grad": case["grad"]}


def run(quick: bool, out_dir: str, log=print) -> list[dict]:
    """Measure the grid; returns one row per case (jaxphong, Mesa and jaxrenderer columns)."""
    with tempfile.TemporaryDirectory(prefix="jaxphong-bench-") as tmp:
        return _run(quick, out_dir, tmp, log)


def image_path(tmp: str, row: dict) -> str:
    return os.path.join(tmp, f"jaxphong_{row['mesh']}_{row['size']}_{row['shading']}.npy")


def _run(quick: bool, out_dir: str, tmp: str, log) -> list[dict]:
    from . import mesa_timing, scenes

    repeats = 3 if quick else 5
    # Fast cases are timed for at least this long (the median of many calls): jaxphong's
    # and Mesa's alike. jaxrenderer's calls take 0.4 s and more, so its repeats suffice.
    min_seconds = 0.3 if quick else 1.0
    cap_s = 20 if quick else 60
    cases = grid(quick)
    rows = []
    t0 = time.perf_counter()
    for i, case in enumerate(cases):
        # jaxphong's phong image goes to jaxrenderer's peer, which reports the silhouettes' IoU.
        image = image_path(tmp, case) if case["shading"] == "phong" else None
        row = run_case(case, repeats, 600 if quick else 1800, image, min_seconds)
        rows.append(row)
        # Kept as they come, so that a long run stopped part-way leaves its figures.
        write_csv(os.path.join(out_dir, "forward_partial.csv"), rows)
        log(f"  [{i + 1}/{len(cases)}] {case['mesh']} {case['size']} {case['shading']}: "
            + (row.get("error") or f"{fmt(row['forward_ms'])} ms warm, {fmt(row['compile_s'])} s compile, "
               f"peak {fmt(row['forward_peak_mib'], '.0f')} MiB") + f"  ({time.perf_counter() - t0:.0f} s)")

    # Mesa, in its worker process, on the same scenes.
    ok, why, renderer = mesa_timing.available()
    meshes = {}
    mesh = lambda name: meshes.setdefault(name, scenes.load_mesh(name))
    for row in rows:
        row["mesa_renderer"] = renderer if ok else None
        if not ok:
            row["mesa_skipped"] = f"Mesa unavailable: {why}"
            continue
        scene = scenes.render_scene(row["mesh"], row["size"], row["shading"], mesh=mesh(row["mesh"]))
        try:
            row.update(mesa_timing.time_scene(scene, repeats, min_seconds))
            row["mesa_skipped"] = None
        except Exception as e:  # a GL error on one case must not end the run
            row["mesa_skipped"] = f"{type(e).__name__}: {e}"
        row["jaxphong_over_mesa"] = ratio(row.get("forward_ms"), row.get("mesa_ms"))
    log(f"  Mesa ({renderer or why}) done  ({time.perf_counter() - t0:.0f} s)")

    # jaxrenderer on the phong cases, smallest first, within its time cap.
    over_cap = []  # (triangles, pixels) of cases already over the cap
    peer_dir = os.path.join(out_dir, "peers")
    for row in rows:
        if row["shading"] != "phong":
            row["jaxrenderer_skipped"] = "not run: jaxrenderer is compared on phong shading"
    phong = sorted((r for r in rows if r["shading"] == "phong"),
                   key=lambda r: (r.get("triangles") or 0) * r["pixels"])
    for row in phong:
        tris = row.get("triangles") or int(mesh(row["mesh"]).faces.shape[0])
        bigger = [c for c in over_cap if tris >= c[0] and row["pixels"] >= c[1]]
        if bigger:
            row["jaxrenderer_skipped"] = (f"not run: a smaller case ({bigger[0][0]} triangles, "
                                          f"{bigger[0][1]} pixels) was already over the {cap_s} s cap")
            continue
        res = jaxrenderer_row(row, tmp, cap_s, repeats, peer_dir, mesh=mesh(row["mesh"]))
        if res.get("skipped") and peer_runner.SETUP_HINT not in res["skipped"] and res.get("forward_ms") is None:
            over_cap.append((tris, row["pixels"]))
        log(f"  jaxrenderer {row['mesh']} {row['size']}: "
            + (res.get("skipped") or f"{fmt(res.get('forward_ms'))} ms") + f"  ({time.perf_counter() - t0:.0f} s)")
    return rows


def jaxrenderer_row(row: dict, tmp: str, cap_s: float, repeats: int, peer_dir: str | None, mesh=None) -> dict:
    """Run jaxrenderer's peer on `row`'s phong scene and put its figures in `row`.

    The scene is exported from the same `scenes.render_scene` jaxphong rendered; with the
    gradient when `row` has jaxphong's, and jaxphong's image (`image_path`, if saved) as
    the reference for the silhouettes' IoU. Returns the peer's raw result."""
    from . import scenes

    scene = scenes.render_scene(row["mesh"], row["size"], "phong", mesh=mesh)
    npz = os.path.join(tmp, f"{row['mesh']}_{row['size']}.npz")
    scenes.export_npz(scene, npz)
    args = ["render", npz, "--cap-s", str(cap_s), "--repeats", str(repeats)]
    if row.get("grad_ms") is not None:
        args.append("--grad")
    if os.path.exists(image_path(tmp, row)):
        args += ["--reference", image_path(tmp, row)]
    label = f"jaxrenderer_{row['mesh']}_{row['size']}_phong"
    res = peer_runner.run_peer("jaxrenderer", args, os.path.join(tmp, label + ".json"),
                               timeout_s=4 * cap_s + 180, copy_dir=peer_dir, label=label)
    row["jaxrenderer_skipped"] = res.get("skipped")
    row["jaxrenderer_version"] = res.get("version")
    row["jaxrenderer_cap_s"] = res.get("cap_s", cap_s)
    for k in ("compile_s", "forward_ms", "backward_ms", "grad_finite", "coverage_iou"):
        row[f"jaxrenderer_{k}"] = res.get(k)
    row["jaxrenderer_over_jaxphong"] = ratio(res.get("forward_ms"), row.get("forward_ms"))
    row["jaxrenderer_grad_over_jaxphong"] = ratio(res.get("backward_ms"), row.get("grad_ms"))
    return res


FORWARD_FIELDS = ("mesh", "triangles", "size", "pixels", "shading", "covered_pixels", "repeats",
                  "compile_s", "forward_ms", "forward_n", "forward_iqr_ms", "baseline_rss_mib", "baseline_peak_mib",
                  "forward_peak_mib", "mesa_renderer", "mesa_first_ms", "mesa_ms", "mesa_n", "mesa_iqr_ms",
                  "jaxphong_over_mesa", "mesa_skipped", "jaxrenderer_version", "jaxrenderer_cap_s",
                  "jaxrenderer_compile_s", "jaxrenderer_forward_ms", "jaxrenderer_over_jaxphong",
                  "jaxrenderer_coverage_iou", "jaxrenderer_skipped", "terms", "error")
GRADIENT_FIELDS = ("mesh", "triangles", "size", "pixels", "shading", "repeats", "grad_compile_s", "grad_ms", "grad_n", "grad_iqr_ms",
                   "grad_finite", "grad_peak_mib", "surface_compile_s", "surface_ms", "cached_grad_compile_s",
                   "cached_grad_ms", "shade_ms", "total_peak_mib", "forward_ms", "jaxrenderer_backward_ms",
                   "jaxrenderer_grad_finite", "jaxrenderer_grad_over_jaxphong", "jaxrenderer_skipped", "error")


def csv_rows(rows: list[dict], fields) -> list[dict]:
    out = []
    for r in rows:
        d = {}
        for k in fields:
            v = r.get(k)
            d[k] = " ".join(f"{x:.2f}" for x in v) if isinstance(v, list) else v
        out.append(d)
    return out


def report(rows: list[dict]) -> str:
    fw = []
    for r in rows:
        jr_cell = fmt(r.get("jaxrenderer_forward_ms")) if r["shading"] == "phong" else "-"
        why = r.get("jaxrenderer_skipped")
        if r["shading"] == "phong" and r.get("jaxrenderer_forward_ms") is None and why:
            jr_cell = ("not installed" if peer_runner.SETUP_HINT in why else "over cap" if "cap" in why
                       else "timed out" if "timed out" in why else "failed")
        fw.append([r["mesh"], fmt(r.get("triangles"), "d"), r["size"], r["shading"],
                   fmt(r.get("compile_s")), r.get("error") or fmt(r.get("forward_ms")),
                   fmt(r.get("baseline_peak_mib"), ".0f"), fmt(r.get("forward_peak_mib"), ".0f"),
                   fmt(r.get("mesa_ms")), fmt(r.get("jaxphong_over_mesa"), ".2f"),
                   jr_cell, fmt(r.get("jaxrenderer_over_jaxphong"), ".0f")])
    text = ["Forward render (warm median; compile = first call of jp.jit(jp.render); peak = ru_maxrss of the "
            "case's own process, base = same after import + mesh load)",
            table(fw, ["mesh", "tris", "size", "shading", "compile s", "jaxphong ms", "base MiB", "peak MiB",
                       "Mesa ms", "jp/Mesa", "jaxrenderer ms", "jr/jp"])]
    mesa_why = sorted({r["mesa_skipped"] for r in rows if r.get("mesa_skipped")})
    jr_why = sorted({f"{r['mesh']} {r['size']}: {r['jaxrenderer_skipped']}" for r in rows
                     if r["shading"] == "phong" and r.get("jaxrenderer_skipped")})
    text += [f"  Mesa not measured: {w}" for w in mesa_why]
    text += [f"  jaxrenderer {w}" for w in jr_why]
    gr = [[r["mesh"], fmt(r.get("triangles"), "d"), r["size"], r["shading"], fmt(r.get("grad_compile_s")),
           r.get("error") or fmt(r.get("grad_ms")), fmt(r.get("surface_ms")), fmt(r.get("cached_grad_ms")),
           fmt(r.get("grad_peak_mib"), ".0f"), fmt(r.get("jaxrenderer_backward_ms")),
           fmt(r.get("jaxrenderer_grad_over_jaxphong"), ".0f")]
          for r in rows if r.get("grad_ms") is not None or (r.get("error") and r.get("grad"))]
    if gr:
        text += ["", "Gradient of a sum-of-squares image loss w.r.t. (kd, ks, shininess): full = jax.grad through "
                 "jp.render; cached = visibility once (jp.scene_surface, 'surface ms'), grad of jp.shade_scene",
                 table(gr, ["mesh", "tris", "size", "shading", "compile s", "full grad ms", "surface ms",
                            "cached grad ms", "peak MiB", "jaxrenderer bwd ms", "jr/jp"])]
    return "\n".join(text)
