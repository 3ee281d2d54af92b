"""Recovering a texture map from images: four noise-free Phong views of the shipped
textured spot (a point light and a fill light), a map fitted from flat grey.

    python benchmarks/texture_fit.py [--size 160] [--map 64] [--repeats 5]

prints the texel errors on texels that at least three pixels sample (median, 95th
percentile), the texels no pixel samples, and the solve's wall time (median of warm
repeats, compilation excluded)."""

from __future__ import annotations

import argparse
import time

import equinox as eqx
import jax
import numpy as np

import jaxphong as jp


def block_mean(texels: np.ndarray, side: int) -> np.ndarray:
    h, w = texels.shape[:2]
    f = h // side
    return texels.reshape(side, f, side, f, 4).mean(axis=(1, 3))


def views(size: int, n: int = 4, example: str = "spot-textured.json"):
    """The spot scene at `size` x `size` with its map, from `n` cameras around it."""
    scene = jp.load_scene(jp.example_path(example)).replace(width=size, height=size)
    target = np.asarray(scene.camera.target, np.float64)
    offset = np.asarray(scene.camera.eye, np.float64) - target
    radius, elevation = np.linalg.norm(offset), np.arcsin(offset[1] / np.linalg.norm(offset))
    out = []
    for k in range(n):
        az = np.arctan2(offset[0], offset[2]) + 2 * np.pi * k / n
        eye = target + radius * np.array([np.cos(elevation) * np.sin(az), np.sin(elevation),
                                          np.cos(elevation) * np.cos(az)])
        out.append(eqx.tree_at(lambda s: s.camera.eye, scene, jax.device_put(eye.astype(np.float32))))
    return out


def problem(size: int, map_side: int, n_views: int = 4):
    """(scenes holding the true map, their targets, scenes holding flat grey, the truth (h, w, 4))."""
    scenes = views(size, n_views)
    shipped = np.asarray(scenes[0].material.diffuse_map[0].texels, np.float64)
    truth = block_mean(shipped, map_side).astype(np.float32)
    true_scenes = [eqx.tree_at(lambda s: s.material.diffuse_map[0].texels, s, jax.device_put(truth)) for s in scenes]
    targets = [np.asarray(jp.render(s), np.float64) for s in true_scenes]
    grey = np.full_like(truth, 0.5)
    grey[..., 3] = 1.0
    starts = [eqx.tree_at(lambda s: s.material.diffuse_map[0].texels, s, jax.device_put(grey)) for s in scenes]
    return true_scenes, targets, starts, truth


def errors(result, truth, name="materials.spot.diffuse_map"):
    m = result.maps[name]
    err = np.abs(np.asarray(m["values"])[..., :3] - truth[..., :3])
    seen = np.asarray(m["coverage"]) >= 3
    e = err[seen]
    return float(np.median(e)), float(np.percentile(e, 95)), m["undetermined"], int(seen.sum())


def main():
    import fitting

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=160)
    ap.add_argument("--map", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    _, targets, starts, truth = problem(a.size, a.map)
    t0 = time.perf_counter()
    result = fitting.fit(starts, targets, "materials.spot.diffuse_map")
    first = time.perf_counter() - t0
    med, p95, undetermined, seen = errors(result, truth)
    solves = []
    for _ in range(a.repeats):
        r = fitting.fit(starts, targets, "materials.spot.diffuse_map")
        solves.append(r.seconds)
    m = result.maps["materials.spot.diffuse_map"]
    print(f"spot, {len(targets)} views of {a.size}x{a.size}, a {a.map}x{a.map} map from flat grey: "
          f"{result.status} in {result.steps} steps, RMSE {result.initial_rmse:.3g} -> {result.rmse:.3g}")
    print(f"texel error on the {seen} texels >= 3 pixels sample: median {med:.3g}, 95th percentile {p95:.3g}")
    print(f"texels no pixel samples: {undetermined} of {a.map * a.map}")
    print(f"texel standard errors: median {m['stderr_median']:.3g}, 95th percentile {m['stderr_p95']:.3g}")
    print(f"solve, warm: median {np.median(solves):.3f} s of {a.repeats} ({', '.join(f'{s:.3f}' for s in solves)}); "
          f"first call {first:.1f} s in all (compile {result.compile_seconds:.1f} s, trace {result.trace_seconds:.1f} s)")


if __name__ == "__main__":
    main()
