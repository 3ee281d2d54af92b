"""What `jp.simplify` saves: the same work with every lighting term compiled against only
the terms the scene uses (`jp.Terms`).

    python -m benchmarks --sections terms

Per scene: the gradient of an image loss w.r.t. the material through the cached-
visibility shading path (what a fit step pays), and a whole `fitting.fit`'s per-step time,
each with the full equation (`terms=jp.Terms()`) and simplified. Warm medians; the scenes
are from benchmarks/scenes.py (a diffuse sphere under a directional light: no distance,
attenuation, cone or specular) and the shipped spot example (a point light with
attenuation and a highlight: only the cone is dropped).
"""

from __future__ import annotations

import statistics

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import fitting
import jaxphong as jp

from . import common, scenes


def _cases():
    yield "diffuse sphere 5k, directional, kd", scenes.diffuse_scene(256, 4), "kd"
    yield "spot example, point light, kd,ks,shininess", jp.load_scene(jp.example_path("spot.json")), "kd,ks,shininess"


def run(quick: bool, log) -> list[dict]:
    repeats = 5 if quick else 15
    rows = []
    for label, scene, free in _cases():
        surf = jp.jit(jp.scene_surface)(scene)
        target = np.asarray(jp.jit(jp.render)(scene))
        m = scene.material
        guess = scene.replace(material=eqx.tree_at(lambda m: m.diffuse, m, m.diffuse.at[:3].set(0.4)))
        for variant, s in (("full", scene.replace(terms=jp.Terms())), ("simplified", jp.simplify(scene))):
            grad = jp.jit(lambda s: jax.grad(lambda mat: jnp.sum(jp.shade_scene(s.replace(material=mat), surf) ** 2))(s.material))
            _, g, _ = common.median_time(lambda: jax.block_until_ready(grad(s)), repeats)
            n_eqns = len(jax.make_jaxpr(lambda s: jp.shade_scene(s, surf))(s).jaxpr.eqns)
            results = [fitting.fit(guess, target, free, simplify=variant == "simplified") for _ in range(3)]
            step_ms = 1e3 * statistics.median(r.seconds / max(r.steps, 1) for r in results)
            rows.append({"case": label, "terms": variant, "flags": str(s.terms), "shade_grad_ms": 1e3 * g,
                         "fit_ms_per_step": step_ms, "fit_steps": results[-1].steps, "jaxpr_eqns": n_eqns})
            log(f"  {label:44s} {variant:10s} shade gradient {1e3 * g:7.2f} ms   fit {step_ms:6.2f} ms/step "
                f"({results[-1].steps} steps)   {n_eqns} ops")
    return rows
