"""Writes the notebooks from the cells below (kept as code so diffs stay readable), and
executes them, so that they are committed with their outputs and figures.

    python notebooks/make_notebooks.py [NAME.ipynb ...]     # default: all of them

Each notebook's metadata holds `code_sha256`, the hash of its code cells when its outputs
were made; `tests/test_notebooks.py` fails when the code no longer matches the outputs.
"""

import hashlib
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
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import fitting
import jaxphong as jp

jp.enable_cache()  # keep compiled programs on disk: running the notebook again skips compiling"""),
    ("md", """## The scene and the target

The shipped example scene: a point light with attenuation, a local viewer, Phong
(per-pixel) shading. We render it at 128x128 to keep the notebook quick. Called as it is
here, outside `jax.jit`, `jp.render` runs as two compiled programs that JAX keeps on disk:
which triangle each pixel sees, then the lighting. The fit below reuses the first, and
the renders of the guess and of the fit reuse both."""),
    ("code", """truth = jp.load_scene(jp.example_path("spot.json")).replace(width=128, height=128)
target = np.asarray(jp.render(truth))
print("true k_d", np.asarray(truth.material.diffuse[:3]), "k_s", np.asarray(truth.material.specular[:3]),
      "shininess", float(truth.material.shininess))"""),
    ("md", """## A poor initial guess

Every fitted value at least 50% off: a greenish diffuse colour, a dull specular, a broad
highlight."""),
    ("code", """guess_material = eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), truth.material,
                             (jnp.array([0.3, 0.6, 0.5, 1.0]), jnp.array([0.15, 0.15, 0.15, 1.0]), jnp.asarray(10.0)))
guess = truth.replace(material=guess_material)
initial = np.asarray(jp.render(guess))"""),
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
    ("code", """fitted = np.asarray(jp.render(result.scenes[0]))
fig, axes = plt.subplots(1, 4, figsize=(13, 3.2))
for ax, (title, image) in zip(axes, {"target": target, "initial guess": initial, "fit": fitted}.items()):
    ax.imshow(np.clip(image[..., :3], 0, 1)); ax.set_title(title); ax.axis("off")
error = np.abs(fitted - target)[..., :3].max(axis=-1)  # the largest channel's, per pixel
shown = axes[3].imshow(error, cmap="magma")
axes[3].set_title("|fit - target|, largest channel"); axes[3].axis("off")
fig.colorbar(shown, ax=axes[3], fraction=0.046, pad=0.04, format="%.0e")
plt.tight_layout()"""),
    ("md", """## Several materials: the Cornell box's walls

Real assets come as OBJ + MTL with a material per `usemtl` group. The shipped Cornell box
has eight (floor, ceiling, back wall, red left wall, green right wall, two boxes, the
light); the renderer draws each face with its group's material, as OpenGL does with
glMaterial set between the groups. `materials.NAME.FIELD` frees one material's value:
here the three walls' diffuse colours, from grey."""),
    ("code", """box = jp.load_scene(jp.example_path("cornell-box.json")).replace(width=96, height=96)
walls = ["leftWall", "rightWall", "backWall"]
free = ",".join(f"materials.{w}.diffuse" for w in walls)
box_target = np.asarray(jp.render(box))
box_guess = box
for p in fitting.resolve(free, box):
    box_guess = p.set(box_guess, np.full(3, 0.5, np.float32))
box_result = fitting.fit(box_guess, box_target, free)
print(box_result.status, "in", box_result.steps, "steps; ok:", box_result.ok)
for w in walls:
    i = box.material_names.index(w)
    print(f"{w:10s} true {np.asarray(box.material.diffuse[i, :3])}  fitted {np.round(box_result.params[f'materials.{w}.diffuse'], 5)}")"""),
    ("code", """for w in walls:
    i = box.material_names.index(w)
    np.testing.assert_allclose(box_result.params[f"materials.{w}.diffuse"], np.asarray(box.material.diffuse[i, :3]), atol=1e-4)
fig, axes = plt.subplots(1, 3, figsize=(9, 3.2))
for ax, (title, image) in zip(axes, {"target": box_target, "initial guess (grey walls)": np.asarray(jp.render(box_guess)),
                                     "fit": np.asarray(jp.render(box_result.scenes[0]))}.items()):
    ax.imshow(np.clip(image[..., :3], 0, 1)); ax.set_title(title); ax.axis("off")
plt.tight_layout()"""),
]

FAILURES = [
    ("md", """# Where methods fail

Every solver on stress cases with known answers: a poor initial guess, a highlight sharper
than OpenGL allows, no highlight at all, saturation, noise, 8-bit targets, a model that does
not match the images, a mesh that is slightly wrong, and the attenuation / brightness
degeneracy. What matters is not only whether a fit is accurate but whether it *says* when
it is not: `FitResult.ok` is False when the solver did not converge, when a parameter is
not determined by the images (`unidentified`), or when the residual is well above the noise
level or a parameter sits at a bound (`warnings`).

Outcomes: **ok** (claims success and is accurate: largest relative parameter error under
2%, or within three of the standard errors the fit states, which with noise is honest),
**flagged, accurate** (a doubt reported although the values are good), **flagged** (a real
failure, reported), **silent failure** (claims success, is wrong: must never happen).

This notebook runs a reduced matrix at 64x64 so that the test suite can execute it; the
full one is `python -m benchmarks.stability` (all five solvers, every case; its chart is on
the documentation's fitting page, docs/fitting.md)."""),
    ("code", """import os
import sys

import matplotlib.pyplot as plt
import numpy as np

import jaxphong as jp

# `benchmarks` (the repository's problems with known answers) is not installed: Jupyter runs
# a notebook in its own folder, notebooks/, so the repository root is its parent.
root = os.path.dirname(os.getcwd())
if not os.path.isfile(os.path.join(root, "benchmarks", "suite.py")):
    raise FileNotFoundError(f"benchmarks/suite.py is not in {root}: open this notebook from the repository's notebooks/ folder")
sys.path.insert(0, root)
from benchmarks import suite  # noqa: E402

jp.enable_cache()  # keep compiled programs on disk: running the notebook again skips compiling

for case, what in suite.STRESS.items():
    print(f"{case:28s} {what}")"""),
    ("code", """cases = ["baseline", "guess-x10", "no-highlight", "noise-0.05", "phong-target-gouraud-model"]
rows = suite.stability_matrix(["lm", "dogleg", "bfgs"], cases, size=64, max_steps=200)
for r in rows:
    print(f"{r['case']:28s} {r['solver']:7s} {r['status']:10s} ok={str(r['ok']):5s} error {r['param_error']:8.1e}"
          f"  -> {r['outcome']}")
suite.plot_stability(rows, title="64x64: parameter error, steps, solve time")
plt.show()"""),
    ("md", """## What the matrix shows

- No run is a silent failure: where the values are wrong, the result says so.
- A target without a highlight leaves the shininess undetermined, and the fit reports it
  in `unidentified` instead of returning an arbitrary exponent as an answer.
- A per-pixel (phong-shaded) target fitted with a per-vertex model converges, but its
  residual is several times the noise level: a warning names the likely causes.
- With noise, pass the noise level (`noise=`): the residual is then compared against it."""),
    ("code", """assert not [r for r in rows if r["outcome"] == "silent failure"]
lm = {r["case"]: r for r in rows if r["solver"] == "lm"}
assert lm["baseline"]["outcome"] == "ok" and lm["guess-x10"]["outcome"] == "ok"
assert not lm["no-highlight"]["ok"] and not lm["phong-target-gouraud-model"]["ok"]"""),
]


def code_sha256(nb) -> str:
    """The hash of a notebook's code cells, in order."""
    return hashlib.sha256("\0".join(c.source for c in nb.cells if c.cell_type == "code").encode()).hexdigest()


def write(name, cells):
    """Writes notebook `name` from `cells`, executed as a user's Jupyter runs it: a kernel of
    this environment in `notebooks/` (notebooks 02 and 03 find `benchmarks`, not installed,
    in its parent; the cells write no files)."""
    from nbclient import NotebookClient

    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
                for kind, src in cells]
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": HERE}}).execute()
    nb.metadata["code_sha256"] = code_sha256(nb)
    nbf.write(nb, os.path.join(HERE, name))


def notebooks() -> dict:
    """Each notebook's file name and its cells, as written here."""
    import sys
    sys.path.insert(0, HERE)
    from nb02_cells import SPEED_VS_ACCURACY
    from nb04_cells import RECOVER_TEXTURE
    return {"01_recover_material.ipynb": RECOVER, "02_speed_vs_accuracy.ipynb": SPEED_VS_ACCURACY,
            "03_where_methods_fail.ipynb": FAILURES, "04_recover_texture.ipynb": RECOVER_TEXTURE}


if __name__ == "__main__":
    import sys

    chosen = sys.argv[1:] or list(notebooks())
    unknown = [n for n in chosen if n not in notebooks()]
    if unknown:
        from jaxphong.exit_codes import EXIT_BAD_INPUT

        print(f"make_notebooks.py: no notebook {', '.join(unknown)}; the notebooks: {', '.join(notebooks())}",
              file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    for name in chosen:
        write(name, notebooks()[name])
