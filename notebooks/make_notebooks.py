"""Writes the notebooks from the cells below (kept as code so diffs stay readable).

    python notebooks/make_notebooks.py
"""

import os

import nbformat as nbf

HERE = os.path.dirname(os.path.abspath(__file__))

RECOVER = [
    ("md", """# Recovering a material from an image

This notebook walks through what `jaxphong demo` does, in code: render a target image of
Keenan Crane's *spot* with a known material, start from a guess far from the truth, and
recover the diffuse colour k_d, the specular colour k_s and the shininess with
Levenberg-Marquardt (optimistix). The renderer reproduces OpenGL's fixed-function lighting,
so a target rendered by OpenGL itself could be fitted the same way."""),
    ("code", """import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import fitting
import jaxphong as jp"""),
    ("md", """## The scene and the target

The shipped example scene: a point light with attenuation, a local viewer, Phong
(per-pixel) shading. We render it at 128x128 to keep the notebook quick."""),
    ("code", """truth = jp.load_scene(jp.example_path("spot.json")).replace(width=128, height=128)
target = np.asarray(jax.jit(jp.render)(truth))
print("true k_d", np.asarray(truth.material.diffuse[:3]), "k_s", np.asarray(truth.material.specular[:3]),
      "shininess", float(truth.material.shininess))"""),
    ("md", """## A poor initial guess

Every fitted value at least 50% off: a greenish diffuse colour, a dull specular, a broad
highlight."""),
    ("code", """guess_material = eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), truth.material,
                             (jnp.array([0.3, 0.6, 0.5, 1.0]), jnp.array([0.15, 0.15, 0.15, 1.0]), jnp.asarray(10.0)))
guess = truth.replace(material=guess_material)
initial = np.asarray(jax.jit(jp.render)(guess))"""),
    ("md", """## Fit

`fitting.fit` rasterises once per target and only re-shades at every step. Parameters are
optimised in an unconstrained form (softplus for colours, a scaled logit for shininess)
and reported in the scene's units, with Gauss-Newton standard errors."""),
    ("code", """result = fitting.fit(guess, target, "kd,ks,shininess")
print(result.status, "in", result.steps, "steps:", f"{result.seconds:.3f} s solve, {result.compile_seconds:.1f} s compile")
for name, value in result.params.items():
    print(f"{name:22s} {np.round(value, 5)}  +- {np.max(result.stderr[name]):.1e}")
print("not determined by the image:", result.unidentified or "nothing")"""),
    ("code", """assert result.status == "converged"
np.testing.assert_allclose(result.params["material.diffuse"], np.asarray(truth.material.diffuse[:3]), rtol=1e-3)
np.testing.assert_allclose(result.params["material.shininess"], [float(truth.material.shininess)], rtol=1e-3)"""),
    ("md", "## Compare"),
    ("code", """fitted = np.asarray(jax.jit(jp.render)(result.scenes[0]))
panels = {"target": target, "initial guess": initial, "fit": fitted,
          "|fit - target| x 1000": np.clip(np.abs(fitted - target) * 1000, 0, 1)}
fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
for ax, (title, image) in zip(axes, panels.items()):
    ax.imshow(image[..., :3]); ax.set_title(title); ax.axis("off")
plt.tight_layout()"""),
]

SPEED = [
    ("md", """# Speed against accuracy (reduced sweep)

The full sweep is `python -m benchmarks.speed_accuracy`; this notebook runs a small
version of it so that it is executed by the test suite."""),
]


def write(name, cells):
    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
                for kind, src in cells]
    nbf.write(nb, os.path.join(HERE, name))


if __name__ == "__main__":
    write("01_recover_material.ipynb", RECOVER)
