"""One forward (and gradient) benchmark case of jaxphong, in a fresh process.

    python -m benchmarks.forward_case MESH SIZE SHADING [--repeats 5] [--min-seconds 1] [--grad]
        [--save-image IMG.npy]

Prints one JSON object on its last stdout line. The driver (`benchmarks.forward`) runs
every case in its own process so that `ru_maxrss` (the process's peak resident set, which
only ever grows) is the peak of that case alone: the figure includes the Python
interpreter, JAX and XLA, the mesh and XLA's compilation, and nothing from other cases.

The scene is `scenes.render_scene` passed through `jp.simplify` (as `jaxphong render`
does), which drops the spot-cone term these scenes do not use.

Measured, in this order (the peaks are read after each step, so each includes all before):
  baseline: after importing JAX and jaxphong, loading the mesh and building the scene
      (baseline_peak_mib = ru_maxrss then, baseline_rss_mib = resident set then);
  forward: `jp.jit(jp.render)` (equinox.filter_jit with jaxphong's XLA options, as the
      README shows): the first call (compile + one run) apart, two untimed warm-up calls,
      then the median of at least `repeats` warm calls, and of as many as fill
      `min_seconds` (forward_n of them; forward_iqr_ms their quartiles), each ended by
      `block_until_ready`; forward_peak_mib after;
  with --grad:
    full gradient: `jp.jit(jax.grad(loss))`, loss = sum of squares of
        render(scene with material (kd, ks, shininess)) - target, w.r.t. (kd, ks,
        shininess), evaluated at a perturbed material against the true image; rasterises
        and shades each call (what `jax.grad` of `jp.render` costs); grad_peak_mib after;
    cached visibility: `jp.scene_surface` once (its warm median reported as surface_ms;
        this is the rasterisation + interpolation share), then `jp.jit(jax.grad)` of the
        same loss through `jp.shade_scene` only (`jp.jit` throughout) (what `fitting.fit` pays per evaluation),
        and the warm forward `shade_ms` of `jp.shade_scene` on the cached surface.
"""

from __future__ import annotations

import argparse
import functools
import json
import resource
import sys
import time


def rss_mib() -> float:
    """Current resident set size (MiB), from /proc/self/statm."""
    import os
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def run(mesh_name: str, size: int, shading: str, repeats: int, grad: bool, save_image: str | None = None,
        min_seconds: float = 1.0) -> dict:
    t_start = time.perf_counter()
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxphong as jp
    from benchmarks import scenes
    from benchmarks.common import median_time, spread

    median_time = functools.partial(median_time, min_seconds=min_seconds)  # one rule for every figure

    # jp.simplify, as `jaxphong render` does: the compiled renderer keeps only the terms
    # the scene's values use (here: no spot cone; attenuation and specular stay).
    scene = jp.simplify(scenes.render_scene(mesh_name, size, shading))
    jax.block_until_ready(scene)
    out = {"mesh": mesh_name, "triangles": int(scene.mesh.faces.shape[0]),
           "vertices": int(scene.mesh.vertices.shape[0]), "size": size, "pixels": size * size,
           "shading": shading, "repeats": repeats, "terms": str(scene.terms),
           "setup_s": time.perf_counter() - t_start,
           "baseline_rss_mib": rss_mib(), "baseline_peak_mib": peak_mib()}

    render = jp.jit(jp.render)
    image = None

    def forward():
        nonlocal image
        image = jax.block_until_ready(render(scene))

    out["compile_s"], fwd, times = median_time(forward, repeats)
    out["forward_ms"] = 1e3 * fwd
    out["forward_n"], out["forward_iqr_ms"] = len(times), spread(times)
    out["forward_peak_mib"] = peak_mib()
    out["covered_pixels"] = int(np.asarray(image[..., 3] > 0).sum())
    if save_image:  # after the forward figures, so the peak above does not include it
        np.save(save_image, np.asarray(image))
    if not grad:
        return out

    # d loss / d (kd, ks, shininess) at a guess away from the truth, against the true image.
    target = image
    where = lambda m: (m.diffuse, m.specular, m.shininess)
    m = scene.material
    guess = (m.diffuse * jnp.array([0.6, 1.2, 0.9, 1.0]), m.specular * 0.5, m.shininess * 0.6)

    def full_loss(p, scene, target):
        img = jp.render(scene.replace(material=eqx.tree_at(where, scene.material, p)))
        return jnp.sum((img - target) ** 2)

    g_full = jp.jit(jax.grad(full_loss))
    grads = None

    def backward_full():
        nonlocal grads
        grads = jax.block_until_ready(g_full(guess, scene, target))

    out["grad_compile_s"], g, times = median_time(backward_full, repeats)
    out["grad_ms"] = 1e3 * g
    out["grad_n"], out["grad_iqr_ms"] = len(times), spread(times)
    out["grad_finite"] = bool(all(np.all(np.isfinite(np.asarray(x))) for x in grads))
    out["grad_peak_mib"] = peak_mib()

    surface_fn = jp.jit(jp.scene_surface)
    surf = None

    def surface():
        nonlocal surf
        surf = jax.block_until_ready(surface_fn(scene))

    out["surface_compile_s"], s, _ = median_time(surface, repeats)
    out["surface_ms"] = 1e3 * s

    def cached_loss(p, scene, surf, target):
        img = jp.shade_scene(scene.replace(material=eqx.tree_at(where, scene.material, p)), surf)
        return jnp.sum((img - target) ** 2)

    g_cached = jp.jit(jax.grad(cached_loss))
    out["cached_grad_compile_s"], g, _ = median_time(
        lambda: jax.block_until_ready(g_cached(guess, scene, surf, target)), repeats)
    out["cached_grad_ms"] = 1e3 * g
    shade = jp.jit(jp.shade_scene)
    _, s, _ = median_time(lambda: jax.block_until_ready(shade(scene, surf)), repeats)
    out["shade_ms"] = 1e3 * s
    out["total_peak_mib"] = peak_mib()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("mesh")
    p.add_argument("size", type=int)
    p.add_argument("shading")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--min-seconds", type=float, default=1.0,
                   help="time further warm calls until they add up to this (median of all)")
    p.add_argument("--grad", action="store_true")
    p.add_argument("--save-image", help="also write the rendered (H, W, 4) image here, .npy")
    a = p.parse_args(argv)
    result = run(a.mesh, a.size, a.shading, a.repeats, a.grad, a.save_image, a.min_seconds)
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
