"""Cells of notebooks/04_recover_texture.ipynb, in the style of make_notebooks.py
(which registers `RECOVER_TEXTURE` and writes the notebook).

The notebook recovers the shipped textured spot's map from four views, through the public
API only (`fitting.fit` with a free map): four 96x96 views, a 32x32 map, small enough for
the test suite to execute it in seconds (`benchmarks/texture_fit.py` measures the same
problem at four 160x160 views and a 64x64 map).
"""

RECOVER_TEXTURE = [
    ("md", """# Recovering a texture map from four views

A texture map is a material too: `fitting.fit(..., free="materials.NAME.diffuse_map")`
(or `kd_map` for every material that has one) fits the RGB of every texel. This notebook
renders four noise-free 96x96 Phong views of the shipped textured *spot*
(`spot-textured.json`: a point light with attenuation and a directional fill light),
starts from a flat grey 32x32 map, and recovers the map from the images (kept small so
that it runs in seconds; `python benchmarks/texture_fit.py` fits four 160x160 views and a
64x64 map). The images
determine only the texels some pixel samples: the fit reports how many pixels sample each
texel (`coverage`), keeps the texels no pixel samples at their start (never invented) and
counts them (`undetermined`)."""),
    ("code", """import equinox as eqx
import jax
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm

import fitting
import jaxphong as jp

jp.enable_cache()  # keep compiled programs on disk: running the notebook again skips compiling"""),
    ("md", """## The truth and four views of it

The shipped map is 128x128; its 4x4 block means make the 32x32 map the images are rendered
with, so that the truth is a map of the size fitted. The four cameras are the scene's own,
turned about the vertical axis through its target by 0, 90, 180 and 270 degrees (the
lights stay put). Only the camera differs between the views, and it is data, not a
compile key: the four renders run one compiled program."""),
    ("code", """MAP = "materials.spot.diffuse_map"
SIZE, SIDE = 96, 32  # image width and height, map side (pixels, texels)
scene = jp.load_scene(jp.example_path("spot-textured.json")).replace(width=SIZE, height=SIZE)
shipped = np.asarray(scene.material.diffuse_map[0].texels, np.float64)  # (128, 128, 4), row 0 the bottom (t = 0)
f = shipped.shape[0] // SIDE
truth = shipped.reshape(SIDE, f, SIDE, f, 4).mean(axis=(1, 3)).astype(np.float32)
grey = np.full_like(truth, 0.5)
grey[..., 3] = 1.0  # alpha is not fitted (the images' colour says nothing of it)


def with_map(s, texels):
    return eqx.tree_at(lambda s: s.material.diffuse_map[0].texels, s, jax.device_put(texels))


centre = np.asarray(scene.camera.target, np.float64)
offset = np.asarray(scene.camera.eye, np.float64) - centre
views = []
for k in range(4):
    a = np.pi / 2 * k
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    eye = (centre + turn @ offset).astype(np.float32)
    views.append(eqx.tree_at(lambda s: s.camera.eye, scene, jax.device_put(eye)))
targets = [np.asarray(jp.render(with_map(v, truth))) for v in views]

fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
for k, (ax, image) in enumerate(zip(axes, targets)):
    ax.imshow(np.clip(image[..., :3], 0, 1)); ax.set_title(f"target {k + 1}: turned {90 * k} deg"); ax.axis("off")
plt.tight_layout()"""),
    ("md", """## Fit from flat grey

The image is linear in the texels once the lighting is fixed, so the fit is
Gauss-Newton whose steps are matrix-free conjugate gradients: the Jacobian (a row
per colour channel of every pixel the object covers in the four views, a column per texel
channel) is never formed. `result.seconds` is the solve alone; compiling is reported apart
(`compile_seconds`), and a second fit of the same sizes reuses the compiled programs."""),
    ("code", """result = fitting.fit([with_map(v, grey) for v in views], targets, MAP)
m = result.maps[MAP]
print(result.status, "in", result.steps, "steps:", f"{result.seconds:.2f} s solve, {result.compile_seconds:.1f} s compile;",
      f"RMSE {result.initial_rmse:.3g} -> {result.rmse:.3g}")
print(f"{result.n_residuals} residuals (pixel channels), {3 * truth.shape[0] * truth.shape[1]} texel values fitted")
print("not determined by the images:", result.unidentified)
print("ok:", result.ok, "(a fit with undetermined values is not ok; no warnings:", result.warnings, ")")"""),
    ("md", """## How well the map is recovered

The texel errors |recovered - true|, in texel values (0 to 1), are counted on the texels at
least three pixels sample (a texel fewer pixels see is partly an interpolation between
pixels, not a measurement): the median and 95th percentile over their R, G and B, as
`benchmarks/texture_fit.py` reports them."""),
    ("code", """values, coverage = np.asarray(m["values"]), np.asarray(m["coverage"])
error = np.abs(values - truth)[..., :3]  # (32, 32, 3)
well_seen, unseen = coverage >= 3, coverage == 0
median, p95 = np.median(error[well_seen]), np.percentile(error[well_seen], 95)
print(f"{m['size'][0]}x{m['size'][1]} map: {well_seen.sum()} texels sampled by >= 3 pixels, "
      f"{int(((coverage > 0) & ~well_seen).sum())} by 1 or 2, {m['undetermined']} by none")
print(f"texel error where >= 3 pixels sample: median {median:.2g}, 95th percentile {p95:.2g}")
print(f"texel standard errors (seen texels): median {m['stderr_median']:.2g}, 95th percentile {m['stderr_p95']:.2g}")"""),
    ("code", """shown = {"origin": "lower", "interpolation": "nearest"}  # row 0 is the map's bottom (t = 0), as in the file
fig, axes = plt.subplots(1, 5, figsize=(17, 3.6))
for ax, (title, texels) in zip(axes, {f"truth ({SIDE}x{SIDE})": truth, "start: flat grey": grey, "recovered": values}.items()):
    ax.imshow(np.clip(texels[..., :3], 0, 1), **shown); ax.set_title(title)
unsampled = plt.get_cmap("magma").copy(); unsampled.set_bad("0.75")  # grey: no pixel samples the texel
largest = np.maximum(error.max(axis=-1), 1e-9)  # the largest channel's; 0 drawn as 1e-9
e = axes[3].imshow(np.ma.masked_where(unseen, largest), cmap=unsampled, norm=LogNorm(1e-9, 1), **shown)
axes[3].set_title("|recovered - true|\\n(grey: no pixel samples it)")
fig.colorbar(e, ax=axes[3], fraction=0.046, pad=0.04, label="largest channel, texel value (0-1)")
counts = plt.get_cmap("viridis").copy(); counts.set_bad("0.75")
c = axes[4].imshow(np.ma.masked_where(unseen, coverage), cmap=counts, norm=LogNorm(1, coverage.max()), **shown)
axes[4].set_title("coverage\\n(grey: 0, undetermined)")
fig.colorbar(c, ax=axes[4], fraction=0.046, pad=0.04, label="pixels sampling the texel (4 views)")
for ax in axes:
    ax.set_xticks([]); ax.set_yticks([])
plt.tight_layout()"""),
    ("md", """The texels no pixel samples (those no triangle uses, between the map's charts, and
those of surface no camera sees) keep the flat grey they started from; the texels one or
two pixels sample, at silhouettes and on surface seen edge-on, carry the largest errors and
standard errors. The recovery is held to the
figures below, so that this notebook fails if it regresses: median texel error at most
2e-3 and 95th percentile at most 2e-2 on the texels at least three pixels sample, which
are more than a quarter of the map, every texel no pixel samples reported and kept at
its start. (The solve's time is not asserted
here, where it depends on the machine and its load: `python benchmarks/texture_fit.py`
measures it, the median of warm repeats.)"""),
    ("code", """assert result.converged and not result.warnings and not result.ok, (result.message, result.warnings)
assert well_seen.sum() > well_seen.size / 4, well_seen.sum()
assert median <= 2e-3 and p95 <= 2e-2, (median, p95)
assert m["undetermined"] == int(unseen.sum()) > 0
assert any(MAP in u and "no pixel samples" in u for u in result.unidentified), result.unidentified
assert np.array_equal(values[unseen], grey[unseen])  # undetermined texels: never invented
assert np.all(np.isinf(np.asarray(m["stderr"])[unseen])) and np.all(np.isfinite(np.asarray(m["stderr"])[~unseen]))"""),
]
