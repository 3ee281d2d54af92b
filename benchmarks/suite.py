"""Fitting problems with known answers: the speed-against-accuracy sweep and the
stability matrix are built on them (benchmarks/, notebooks 02 and 03).

Each problem is a truth (scenes with known parameters), the free parameters, and an
initial guess; `make(name, size, dtype)` returns it ready to fit. Targets are rendered
by jaxphong itself from the truth (noise-free float images unless a stress case says
otherwise), so the parameter error against the truth is exact.

    from benchmarks import suite
    problem = suite.make("spot-gouraud-point", size=128)
    record = suite.run(problem, solver="lm")      # one row: time, steps, errors

"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import fitting
import jaxphong as jp

_MESHES = {"spot": "meshes/spot.obj", "bunny": "meshes/stanford-bunny.obj",
           "teapot": "meshes/teapot.obj", "suzanne": "meshes/suzanne.obj"}
_CAMERAS = {
    "spot": {"eye": [2.4, 1.1, 3.4], "target": [0, 0.1, 0.15], "fovy_deg": 35, "near": 0.1, "far": 20},
    "bunny": {"eye": [0.05, 0.15, 0.33], "target": [-0.017, 0.11, 0], "fovy_deg": 40, "near": 0.05, "far": 5},
    "teapot": {"eye": [0.5, 7.0, 3.0], "target": [0.2, 1.2, 0], "fovy_deg": 40, "near": 1, "far": 40},
    "suzanne": {"eye": [-2.5, 1.4, 10.0], "target": [-2.5, 1.25, 4.1], "fovy_deg": 30, "near": 1, "far": 40},
}
# A point light placed relative to each mesh's size: offset (in units of the camera
# distance) from the camera target.
_LIGHT_OFFSET = {"spot": [0.35, 0.45, 0.5], "bunny": [0.4, 0.5, 0.5], "teapot": [0.4, 0.6, 0.4],
                 "suzanne": [0.4, 0.4, 0.6]}

TRUE_MATERIAL = {"ambient": [0.6, 0.3, 0.2, 1], "diffuse": [0.6, 0.3, 0.2, 1],
                 "specular": [0.5, 0.5, 0.5, 1], "emission": [0, 0, 0, 1], "shininess": 40}
GUESS = {"diffuse": [0.3, 0.5, 0.5], "specular": [0.2, 0.25, 0.3], "shininess": 15.0,
         "linear_attenuation": 0.4, "quadratic_attenuation": 0.01}


@dataclasses.dataclass
class Case:
    """A fit with a known answer.

    name: short label. free: the free-parameter names (for `fitting.fit`).
    truth, guess: lists of scenes (one per target). targets: list of (H, W, 4) arrays.
    compare: the free parameters the error is measured on (default all); a parameter
        whose meaning differs between the target's model and the fitted one is left out.
    """

    name: str
    free: str
    truth: list
    guess: list
    targets: list
    compare: tuple | None = None

    def truth_values(self) -> dict:
        params = fitting.resolve(self.free, self.truth[0])
        return {p.name: np.asarray(p.get(self.truth[0]), np.float64) for p in params
                if self.compare is None or p.name in self.compare}

    def error(self, result) -> float:
        """Largest relative parameter error of a fit, max over components of
        |est - true| / max(|true|, 0.05)."""
        worst = 0.0
        for name, true in self.truth_values().items():
            est = np.asarray(result.params[name], np.float64)
            worst = max(worst, float(np.max(np.abs(est - true) / np.maximum(np.abs(true), 0.05))))
        return worst

    def stated_error(self, result) -> float:
        """The error the fit itself admits to: three of its standard errors, relative as in
        `error`, largest over the compared components."""
        worst = 0.0
        for name, true in self.truth_values().items():
            se = np.asarray(result.stderr[name], np.float64)
            worst = max(worst, float(np.max(3 * se / np.maximum(np.abs(true), 0.05))))
        return worst

    def image_rmse(self, result) -> float:
        """RMSE of the fitted render against the target over covered pixels (all targets)."""
        sq, n = 0.0, 0
        for scene, target in zip(result.scenes, self.targets):
            img = np.asarray(jp.render(scene.replace(terms=jp.Terms())))
            cov = (np.asarray(target)[..., 3] > 0) & (img[..., 3] > 0)
            d = (img[..., :3] - np.asarray(target)[..., :3])[cov]
            sq += float(np.sum(d ** 2))
            n += d.size
        return float(np.sqrt(sq / max(n, 1)))


def _scene(mesh, size, shading, light, *, specular_model="blinn", two_side=False, material=None, dtype=None):
    cam = _CAMERAS[mesh]
    return jp.scene_from_dict({
        "mesh": {"path": _MESHES[mesh]}, "image": {"width": size, "height": size}, "camera": cam,
        "shading": shading, "specular_model": specular_model,
        "light_model": {"ambient": [0.1, 0.1, 0.1, 1], "local_viewer": True, "two_side": two_side},
        "lights": [light], "material": material or TRUE_MATERIAL}, base_dir=jp.example_path("."), dtype=dtype)


def _light(mesh, kind):
    cam = _CAMERAS[mesh]
    target, eye = np.asarray(cam["target"]), np.asarray(cam["eye"])
    dist = np.linalg.norm(eye - target)
    pos = (target + dist * np.asarray(_LIGHT_OFFSET[mesh])).tolist()
    if kind == "directional":
        d = np.asarray(_LIGHT_OFFSET[mesh])
        return {"position": (d / np.linalg.norm(d)).tolist() + [0.0]}
    if kind == "point":
        return {"position": pos + [1.0], "linear_attenuation": 0.3 / dist, "quadratic_attenuation": 0.2 / dist ** 2}
    # a spot light aimed at the target, wide enough to light the whole object
    return {"position": pos + [1.0], "spot_direction": (target - np.asarray(pos)).tolist(), "spot_cutoff": 45,
            "spot_exponent": 2, "diffuse": [1.3, 1.3, 1.3, 1], "specular": [1.3, 1.3, 1.3, 1]}


def guessed(scene: jp.Scene, free: str) -> jp.Scene:
    """`scene` with every free parameter set to the suite's initial guess."""
    m = scene.material
    m = eqx.tree_at(lambda m: (m.diffuse, m.specular, m.shininess), m,
                    (m.diffuse.at[:3].set(jnp.asarray(GUESS["diffuse"], m.diffuse.dtype)),
                     m.specular.at[:3].set(jnp.asarray(GUESS["specular"], m.diffuse.dtype)),
                     jnp.asarray(GUESS["shininess"], m.diffuse.dtype)))
    scene = scene.replace(material=m)
    if "attenuation" in free:
        l = scene.lights
        positional = l.position[:, 3] != 0
        scene = scene.replace(lights=eqx.tree_at(
            lambda l: (l.linear_attenuation, l.quadratic_attenuation), l,
            (jnp.where(positional, GUESS["linear_attenuation"], l.linear_attenuation).astype(l.position.dtype),
             jnp.where(positional, GUESS["quadratic_attenuation"], l.quadratic_attenuation).astype(l.position.dtype))))
    return scene


def _moved(scene: jp.Scene, factor: float) -> jp.Scene:
    """The scene with its positional light `factor` times as far from the camera target."""
    l = scene.lights
    target = scene.camera.target
    pos = l.position.at[:, :3].set(target + factor * (l.position[:, :3] - target))
    return scene.replace(lights=eqx.tree_at(lambda l: l.position, l, pos))


# name -> (mesh, shading, light kind, free, number of views (lamp distances))
SPECS = {
    "spot-gouraud-point": ("spot", "gouraud", "point", "kd,ks,shininess", 1),
    "spot-phong-point-att2": ("spot", "phong", "point", "kd,ks,shininess,attenuation", 2),
    "bunny-phong-directional": ("bunny", "phong", "directional", "kd,ks,shininess", 1),
    "teapot-flat-spot": ("teapot", "flat", "spot", "kd,ks,shininess", 1),
    "suzanne-gouraud-point": ("suzanne", "gouraud", "point", "kd,ks,shininess", 1),
    "bunny-gouraud-point-att2": ("bunny", "gouraud", "point", "kd,ks,shininess,attenuation", 2),
}
NAMES = tuple(SPECS)


def make(name: str, size: int = 128, dtype=None) -> Case:
    """Case `name` at `size` x `size` pixels; dtype jnp.float64 needs jax x64 enabled."""
    mesh, shading, kind, free, views = SPECS[name]
    base = _scene(mesh, size, shading, _light(mesh, kind), dtype=dtype)
    truth = [base] if views == 1 else [base, _moved(base, 2.2)]
    targets = [np.asarray(jp.render(s)) for s in truth]
    return Case(name, free, truth, [guessed(s, free) for s in truth], targets)


def run(problem: Case, solver: str = "lm", **fit_kwargs) -> dict:
    """Fit `problem` once and return one record: the settings, status, steps, solve and
    compile seconds, the largest relative parameter error against the truth, the image
    RMSE of the fitted render, and whether the result claims success (`FitResult.ok`)."""
    import time
    start = time.perf_counter()
    result = fitting.fit(problem.guess, problem.targets, problem.free, solver=solver, **fit_kwargs)
    wall = time.perf_counter() - start
    return {"problem": problem.name, "solver": solver, "size": problem.truth[0].width,
            "dtype": str(problem.truth[0].mesh.vertices.dtype), "status": result.status,
            "ok": result.ok, "steps": result.steps, "solve_s": result.seconds,
            "compile_s": result.compile_seconds, "wall_s": wall, "param_error": problem.error(result),
            "stated_error": problem.stated_error(result),
            "image_rmse": problem.image_rmse(result), "unidentified": "; ".join(result.unidentified),
            "warnings": "; ".join(result.warnings),
            **{k: v for k, v in fit_kwargs.items() if isinstance(v, (int, float, str, bool))}}


def pareto_front(times, errors) -> np.ndarray:
    """Indices of the runs no other run beats in both time and error, by increasing time."""
    order = np.argsort(np.asarray(times), kind="stable")
    front, best = [], np.inf
    for i in order:
        if errors[i] < best:
            front.append(int(i))
            best = errors[i]
    return np.asarray(front, int)


# ----------------------------------------------------------------------------- stress cases

STRESS_BASE = ("spot", "phong", "point", "kd,ks,shininess")

# name -> what it does; see `stress`.
STRESS = {
    "baseline": "the base problem: spot, phong shading, one point light, kd ks shininess free",
    "guess-x10": "every free value guessed 10x too large (shininess capped at 120)",
    "guess-x0.1": "every free value guessed 10x too small",
    "guess-zero-specular": "the specular colour guessed 0, at the bound of its range",
    "shininess-200": "true shininess 200, beyond OpenGL's 128",
    "no-highlight": "true specular colour 0: no highlight to fit shininess from",
    "saturated": "the light 3x brighter: much of the image clips at 1",
    "grazing": "a directional light at 80 degrees to the view: most of the surface lit at a grazing angle",
    "noise-0.01": "Gaussian noise sigma 0.01 on the target (noise=0.01 given to the fit)",
    "noise-0.05": "Gaussian noise sigma 0.05 on the target (noise=0.05 given to the fit)",
    "8bit": "the target quantised to 8 bits",
    "phong-target-gouraud-model": "per-pixel target fitted with a per-vertex (gouraud) model",
    "blinn-target-phong-model": "Blinn-Phong target fitted with the reflection-vector specular model "
                                "(error on kd and ks: the exponents differ by about 4x by definition)",
    "smoothed-mesh": "the fit's mesh is a Laplacian-smoothed copy of the target's",
    "attenuation-one-image": "kd ks shininess and attenuation free, one image: attenuation trades against brightness",
}
STRESS_NAMES = tuple(STRESS)


def stress(name: str, size: int = 96, seed: int = 0) -> tuple[Case, dict]:
    """Stress case `name` (see `STRESS`) at `size` x `size`: the problem and the extra
    keyword arguments its fit needs (the noise level where the case states one)."""
    mesh, shading, kind, free = STRESS_BASE
    light = _light(mesh, kind)
    material = dict(TRUE_MATERIAL)
    target_kw, fit_kw = {}, {}
    if name == "shininess-200":
        material["shininess"] = 128  # the file format stops at 128; 200 is set below
    if name == "no-highlight":
        material["specular"] = [0, 0, 0, 1]
    if name == "saturated":
        light = dict(light, diffuse=[3, 3, 3, 1], specular=[3, 3, 3, 1])
    if name == "grazing":
        view = np.asarray(_CAMERAS[mesh]["eye"]) - np.asarray(_CAMERAS[mesh]["target"])
        view /= np.linalg.norm(view)
        side = np.cross(view, [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        d = np.cos(np.radians(80)) * view + np.sin(np.radians(80)) * side
        light = {"position": d.tolist() + [0.0]}
    if name == "phong-target-gouraud-model":
        target_kw["shading"] = "phong"
        shading = "gouraud"
    if name == "blinn-target-phong-model":
        target_kw["specular_model"] = "blinn"
    fit_scene = _scene(mesh, size, shading, light, material=material,
                       specular_model="phong" if name == "blinn-target-phong-model" else "blinn")
    true_scene = fit_scene.replace(**target_kw)
    if name == "shininess-200":
        true_scene = true_scene.replace(material=eqx.tree_at(lambda m: m.shininess, true_scene.material,
                                                             jnp.asarray(200.0, true_scene.material.shininess.dtype)))
    if name == "smoothed-mesh":
        import trimesh
        m = true_scene.mesh
        tm = trimesh.Trimesh(np.asarray(m.vertices, np.float64), np.asarray(m.faces), process=False)
        trimesh.smoothing.filter_laplacian(tm, lamb=0.5, iterations=3)
        smooth = jp.Mesh(np.asarray(tm.vertices), np.asarray(m.faces))
        fit_scene = fit_scene.replace(mesh=jp.Mesh(jnp.asarray(smooth.vertices, m.vertices.dtype), m.faces,
                                                   jnp.asarray(smooth.normals, m.vertices.dtype)))
    if name == "attenuation-one-image":
        free = free + ",attenuation"
    target = np.asarray(jp.render(true_scene))
    rng = np.random.default_rng(seed)
    if name.startswith("noise-"):
        sigma = float(name.split("-")[1])
        alpha = target[..., 3:]
        target = np.concatenate([np.clip(target[..., :3] + rng.normal(0, sigma, target[..., :3].shape), 0, 1),
                                 alpha], axis=-1).astype(target.dtype)
        fit_kw["noise"] = sigma
    if name == "8bit":
        target = np.round(target * 255) / 255
    guess = guessed(fit_scene, free)
    if name in ("guess-x10", "guess-x0.1"):
        f = 10.0 if name == "guess-x10" else 0.1
        m = fit_scene.material
        guess = guess.replace(material=eqx.tree_at(
            lambda m: (m.diffuse, m.specular, m.shininess), m,
            (m.diffuse.at[:3].multiply(f), m.specular.at[:3].multiply(f), jnp.minimum(m.shininess * f, 120.0))))
    if name == "guess-zero-specular":
        m = guess.material
        guess = guess.replace(material=eqx.tree_at(lambda m: m.specular, m, m.specular.at[:3].set(0.0)))
    compare = ("material.diffuse", "material.specular") if name == "blinn-target-phong-model" else None
    problem = Case(name, free, [true_scene], [guess], [target], compare)
    return problem, fit_kw


# A fit is "accurate" when its largest relative parameter error is below this, or within
# the error it states (three standard errors: with noise, a few percent is honest).
ACCURATE = 0.02
OUTCOMES = ("ok", "flagged, accurate", "flagged", "silent failure")


def outcome(record: dict) -> str:
    """How a run of `run` ended, as seen by a user who trusts `FitResult.ok`:
    "ok" (claims success and is accurate), "flagged, accurate" (reports a doubt though
    the values are accurate: conservative), "flagged" (a real failure, reported) or
    "silent failure" (claims success and is not accurate: what must never happen).
    Accurate: the largest relative parameter error is below ACCURATE, or, for a result
    that claims success, within its own stated error (three standard errors)."""
    if record["ok"]:
        accurate = record["param_error"] < max(ACCURATE, record.get("stated_error", 0.0))
        return "ok" if accurate else "silent failure"
    return "flagged, accurate" if record["param_error"] < ACCURATE else "flagged"


# The matrix's multi-start columns: (solver, starts). Gauss-Newton fails from a guess 10x
# off alone; do spread starts (`fit(..., starts=K)`) rescue it, and do they cost LM anything?
MULTISTART = (("lm", 4), ("gauss-newton", 4))


def column(solver: str, starts: int = 1) -> str:
    """The matrix column of `solver` fitted from `starts` points: "lm", "gauss-newton x4"."""
    return solver if starts == 1 else f"{solver} x{starts}"


def stability_matrix(solvers=fitting.SOLVERS, cases=STRESS_NAMES, size: int = 96, max_steps: int = 200,
                     progress=None, multistart=()) -> list[dict]:
    """Run every solver on every stress case, then each (solver, starts) of `multistart`
    (e.g. `MULTISTART`) with `fit(..., starts=K)`; one `run` record per pair, with its
    "case", "outcome", "starts" and its column's name as "solver"."""
    rows = []
    for case in cases:
        problem, kw = stress(case, size)
        for solver, starts in [(s, 1) for s in solvers] + list(multistart):
            rec = run(problem, solver, max_steps=max_steps, **kw, **({"starts": starts} if starts > 1 else {}))
            rec.update(case=case, outcome=outcome(rec), solver=column(solver, starts), starts=starts)
            rows.append(rec)
            if progress:
                progress(rec)
    return rows


_OUTCOME_COLOURS = {"ok": "#4caf50", "flagged, accurate": "#a5d6a7", "flagged": "#ffb74d",
                    "silent failure": "#e53935"}


def plot_stability(rows: list[dict], ax=None, title: str | None = None):
    """The stability matrix as a grid (case x solver), coloured by `outcome`, each cell
    labelled with its parameter error and steps. Needs matplotlib."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    cases = list(dict.fromkeys(r["case"] for r in rows))
    solvers = list(dict.fromkeys(r["solver"] for r in rows))
    if ax is None:
        _, ax = plt.subplots(figsize=(1.6 * len(solvers) + 3, 0.42 * len(cases) + 1.5))
    for r in rows:
        i, j = cases.index(r["case"]), solvers.index(r["solver"])
        ax.add_patch(plt.Rectangle((j, i), 1, 1, color=_OUTCOME_COLOURS[r["outcome"]], ec="white"))
        ax.text(j + 0.5, i + 0.5, f"{r['param_error']:.0e}\n{r['steps']} st, {r['solve_s']:.2f}s",
                ha="center", va="center", fontsize=6.5)
    ax.set_xlim(0, len(solvers))
    ax.set_ylim(len(cases), 0)
    ax.set_xticks(np.arange(len(solvers)) + 0.5, solvers)
    ax.set_yticks(np.arange(len(cases)) + 0.5, cases, fontsize=8)
    ax.xaxis.tick_top()
    ax.legend(handles=[Patch(color=c, label=o) for o, c in _OUTCOME_COLOURS.items()],
              loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8,
              title=f"outcome (accurate: error < {ACCURATE:g}\nor within 3 stated std. errors)", title_fontsize=8)
    if title:
        ax.set_title(title, fontsize=9, pad=24)
    return ax
