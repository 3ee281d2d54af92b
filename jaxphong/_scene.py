"""Scenes: everything one image needs, and the JSON scene-file format that mirrors OpenGL.

A scene file's keys are glLight / glMaterial / glLightModel's names in lower case; every
key but `mesh` is optional and defaults to OpenGL's value, except that a light's diffuse
and specular default to white for every light (OpenGL makes lights 1..7 black).
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._arrays import as_float, float_dtype
from ._camera import Camera
from ._lighting import SPECULAR_MODELS, Terms, needed_terms
from ._lights import Light, LightModel, Material
from ._mesh import Mesh, MeshError, load_obj
from ._shading import SHADINGS


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file, the key and the problem."""


class Scene(eqx.Module):
    """One image's worth of state.

    Fields:
        mesh, camera, lights, light_model: see their classes.
        material: front material (also the back one unless `back_material` is set).
        back_material: back material for two-sided lighting, or None.
        background: (4,) RGBA where nothing is drawn.
        width, height: static image size in pixels.
        shading: static "flat" | "gouraud" | "phong".
        specular_model: static "blinn" | "phong".
        mesh_path: static path the mesh came from (for saving), or None.
        terms: static `Terms`, the parts of the lighting equation the renderer compiles;
            the default is all of them. `simplify` sets them from the scene's values.
    """

    mesh: Mesh
    camera: Camera
    lights: Light
    light_model: LightModel
    material: Material
    back_material: Material | None
    background: Float[Array, "4"]
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    shading: str = eqx.field(static=True, default="gouraud")
    specular_model: str = eqx.field(static=True, default="blinn")
    mesh_path: str | None = eqx.field(static=True, default=None)
    terms: Terms = eqx.field(static=True, default=Terms())

    def replace(self, **changes) -> "Scene":
        """A copy with some fields changed (static ones too, unlike `eqx.tree_at`)."""
        import dataclasses
        return dataclasses.replace(self, **changes)

    def __check_init__(self):
        if not (isinstance(self.width, int) and isinstance(self.height, int)
                and self.width > 0 and self.height > 0):
            raise ValueError(f"image size must be positive integers, got {self.width}x{self.height}")
        if self.shading not in SHADINGS:
            raise ValueError(f"shading must be one of {SHADINGS}, got {self.shading!r}")
        if self.specular_model not in SPECULAR_MODELS:
            raise ValueError(f"specular_model must be one of {SPECULAR_MODELS}, got {self.specular_model!r}")


# ----------------------------------------------------------------------------- reading

_KEYS = {
    "top": {"image", "background", "camera", "mesh", "shading", "specular_model",
            "light_model", "lights", "material"},
    "image": {"width", "height"},
    "camera": {"eye", "target", "up", "fovy_deg", "near", "far"},
    "mesh": {"path"},
    "light_model": {"ambient", "local_viewer", "two_side"},
    "light": {"ambient", "diffuse", "specular", "position", "spot_direction", "spot_exponent",
              "spot_cutoff", "constant_attenuation", "linear_attenuation",
              "quadratic_attenuation"},
    "material": {"ambient", "diffuse", "specular", "emission", "shininess"},
}

LIGHT_DEFAULTS = dict(ambient=[0, 0, 0, 1], diffuse=[1, 1, 1, 1], specular=[1, 1, 1, 1],
                      position=[0, 0, 1, 0], spot_direction=[0, 0, -1], spot_exponent=0.0,
                      spot_cutoff=180.0, constant_attenuation=1.0, linear_attenuation=0.0,
                      quadratic_attenuation=0.0)
MATERIAL_DEFAULTS = dict(ambient=[0.2, 0.2, 0.2, 1], diffuse=[0.8, 0.8, 0.8, 1],
                         specular=[0, 0, 0, 1], emission=[0, 0, 0, 1], shininess=0.0)
CAMERA_DEFAULTS = dict(eye=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0], fovy_deg=45.0,
                       near=0.1, far=100.0)
LIGHT_MODEL_DEFAULTS = dict(ambient=[0.2, 0.2, 0.2, 1], local_viewer=False, two_side=False)
IMAGE_DEFAULTS = dict(width=256, height=256)


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, problem: str):
        raise SceneError(f"{self.source}: {key}: {problem}")

    def table(self, value, key: str, kind: str) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"expected an object, got {type(value).__name__}")
        unknown = sorted(set(value) - _KEYS[kind])
        if unknown:
            self.fail(f"{key}.{unknown[0]}" if key else unknown[0],
                      f"unknown key (expected one of {sorted(_KEYS[kind])})")
        return value

    def number(self, value, key: str, lo=-math.inf, hi=math.inf, lo_open=False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"expected a number, got {json.dumps(value)}")
        value = float(value)
        if not math.isfinite(value):
            self.fail(key, f"expected a finite number, got {value}")
        if value < lo or value > hi or (lo_open and value == lo):
            self.fail(key, f"{value:g} is out of range ({'(' if lo_open else '['}{lo:g}, {hi:g}])")
        return value

    def vector(self, value, key: str, lengths: tuple[int, ...]) -> list[float]:
        if not isinstance(value, list) or len(value) not in lengths:
            want = " or ".join(str(n) for n in lengths)
            self.fail(key, f"expected a list of {want} numbers, got {json.dumps(value)}")
        return [self.number(v, f"{key}[{i}]") for i, v in enumerate(value)]

    def colour(self, value, key: str) -> list[float]:
        c = self.vector(value, key, (3, 4))
        return c + [1.0] if len(c) == 3 else c

    def flag(self, value, key: str) -> bool:
        if not isinstance(value, bool):
            self.fail(key, f"expected true or false, got {json.dumps(value)}")
        return value

    def choice(self, value, key: str, options) -> str:
        if value not in options:
            self.fail(key, f"expected one of {list(options)}, got {json.dumps(value)}")
        return value

    def integer(self, value, key: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            self.fail(key, f"expected a positive integer, got {json.dumps(value)}")
        return value

    def material(self, value, key: str) -> dict:
        m = {**MATERIAL_DEFAULTS, **self.table(value, key, "material")}
        out = {k: self.colour(m[k], f"{key}.{k}") for k in ("ambient", "diffuse", "specular", "emission")}
        out["shininess"] = self.number(m["shininess"], f"{key}.shininess", 0, 128)
        return out

    def light(self, value, key: str) -> dict:
        l = {**LIGHT_DEFAULTS, **self.table(value, key, "light")}
        out = {k: self.colour(l[k], f"{key}.{k}") for k in ("ambient", "diffuse", "specular")}
        out["position"] = self.vector(l["position"], f"{key}.position", (4,))
        out["spot_direction"] = self.vector(l["spot_direction"], f"{key}.spot_direction", (3,))
        if not any(out["spot_direction"]):
            self.fail(f"{key}.spot_direction", "must not be the zero vector")
        if out["position"][3] == 0 and not any(out["position"][:3]):
            self.fail(f"{key}.position", "a directional light (w = 0) needs a nonzero direction")
        out["spot_exponent"] = self.number(l["spot_exponent"], f"{key}.spot_exponent", 0, 128)
        cutoff = self.number(l["spot_cutoff"], f"{key}.spot_cutoff")
        if not (0 <= cutoff <= 90 or cutoff == 180):
            self.fail(f"{key}.spot_cutoff", f"{cutoff:g} is not in [0, 90] and not 180")
        out["spot_cutoff"] = cutoff
        for k in ("constant_attenuation", "linear_attenuation", "quadratic_attenuation"):
            out[k] = self.number(l[k], f"{key}.{k}", 0)
        if out["position"][3] != 0 and not (out["constant_attenuation"] or out["linear_attenuation"]
                                           or out["quadratic_attenuation"]):
            self.fail(f"{key}", "constant, linear and quadratic attenuation are all zero")
        return out


def scene_from_dict(data: dict, *, base_dir: str = ".", source: str = "<scene>",
                    mesh: Mesh | None = None, dtype=None) -> Scene:
    """Build a `Scene` from a parsed scene file; see the module docstring for the keys.

    Args:
        data: the parsed JSON object.
        base_dir: directory that a relative mesh path is taken from.
        source: name used in error messages (normally the file's path).
        mesh: an already loaded mesh to use instead of reading `mesh.path` again.
        dtype: float dtype of the arrays (default: JAX's default float).

    Raises:
        SceneError: naming `source`, the key and the problem.
    """
    r = _Reader(source)
    top = r.table(data, "", "top")
    if "mesh" not in top:
        r.fail("mesh", "missing (a scene needs a mesh: {\"path\": \"file.obj\"})")
    image = {**IMAGE_DEFAULTS, **r.table(top.get("image", {}), "image", "image")}
    width, height = r.integer(image["width"], "image.width"), r.integer(image["height"], "image.height")
    background = r.colour(top.get("background", [0, 0, 0, 0]), "background")
    for i, c in enumerate(background):
        r.number(c, f"background[{i}]", 0, 1)
    cam = {**CAMERA_DEFAULTS, **r.table(top.get("camera", {}), "camera", "camera")}
    camera = {k: r.vector(cam[k], f"camera.{k}", (3,)) for k in ("eye", "target", "up")}
    camera["fovy_deg"] = r.number(cam["fovy_deg"], "camera.fovy_deg", 0, 180, lo_open=True)
    if camera["fovy_deg"] == 180:
        r.fail("camera.fovy_deg", "180 is out of range (0, 180)")
    camera["near"] = r.number(cam["near"], "camera.near", 0, lo_open=True)
    camera["far"] = r.number(cam["far"], "camera.far", 0, lo_open=True)
    if camera["far"] <= camera["near"]:
        r.fail("camera.far", f"must be greater than camera.near ({camera['near']:g})")
    if camera["eye"] == camera["target"]:
        r.fail("camera.target", "equals camera.eye: the view direction is undefined")
    f = np.subtract(camera["target"], camera["eye"])
    if np.linalg.norm(np.cross(f, camera["up"])) == 0:
        r.fail("camera.up", "is parallel to the view direction (or zero)")
    shading = r.choice(top.get("shading", "gouraud"), "shading", SHADINGS)
    specular_model = r.choice(top.get("specular_model", "blinn"), "specular_model", SPECULAR_MODELS)
    lm = {**LIGHT_MODEL_DEFAULTS, **r.table(top.get("light_model", {}), "light_model", "light_model")}
    light_model = LightModel(r.colour(lm["ambient"], "light_model.ambient"),
                             r.flag(lm["local_viewer"], "light_model.local_viewer"),
                             r.flag(lm["two_side"], "light_model.two_side"))
    lights_in = top.get("lights", [{}])
    if not isinstance(lights_in, list) or not lights_in:
        r.fail("lights", "expected a non-empty list of lights")
    lights = [r.light(l, f"lights[{i}]") for i, l in enumerate(lights_in)]
    mat_in = top.get("material", {})
    if isinstance(mat_in, dict) and ("front" in mat_in or "back" in mat_in):
        unknown = sorted(set(mat_in) - {"front", "back"})
        if unknown:
            r.fail(f"material.{unknown[0]}", "unknown key (with front/back, expected only 'front' and 'back')")
        front = r.material(mat_in.get("front", {}), "material.front")
        back = r.material(mat_in.get("back", {}), "material.back")
    else:
        front, back = r.material(mat_in, "material"), None
    mesh_spec = r.table(top["mesh"], "mesh", "mesh")
    if "path" not in mesh_spec or not isinstance(mesh_spec["path"], str):
        r.fail("mesh.path", "missing (expected the path of an OBJ file)")
    mesh_path = mesh_spec["path"]
    if mesh is None:
        full = mesh_path if os.path.isabs(mesh_path) else os.path.join(base_dir, mesh_path)
        try:
            mesh = load_obj(full)
        except MeshError as e:
            r.fail("mesh.path", str(e))
    dt = dtype or float_dtype()
    arr = lambda x: as_float(x, dt)
    mesh = Mesh(arr(mesh.vertices), mesh.faces, arr(mesh.normals))
    stacked = {k: arr([l[k] for l in lights]) for k in LIGHT_DEFAULTS}
    return Scene(
        mesh=mesh,
        camera=Camera(**{k: arr(v) for k, v in camera.items()}),
        lights=Light(**stacked),
        light_model=LightModel(arr(light_model.ambient), light_model.local_viewer, light_model.two_side),
        material=Material(**{k: arr(v) for k, v in front.items()}),
        back_material=None if back is None else Material(**{k: arr(v) for k, v in back.items()}),
        background=arr(background),
        width=width, height=height, shading=shading, specular_model=specular_model,
        mesh_path=mesh_path,
    )


def simplify(scene: Scene, keep: Terms = Terms.none()) -> Scene:
    """`scene` with `terms` cut down to the parts of the lighting equation its values use,
    plus those in `keep` (for instance the terms a fit's free parameters may switch on).

    Renders the same image (to rounding) with less work: no spot cone when no light has
    one, no distance or attenuation for directional lights or k = (1, 0, 0), no specular
    term when no material's specular colour meets a light's. Call it on concrete values,
    outside `jax.jit`.
    """
    materials = [scene.material] + ([scene.back_material] if scene.back_material is not None else [])
    return scene.replace(terms=needed_terms(scene.lights, materials).union(keep))


def load_scene(path: str | os.PathLike, **kwargs) -> Scene:
    """Read a JSON scene file; a relative mesh path is taken from the file's directory.

    Raises:
        SceneError: naming the file, the key and the problem.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise SceneError(f"{path}: scene file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(f"{path}: cannot read scene file ({e})") from None
    except json.JSONDecodeError as e:
        raise SceneError(f"{path}: not valid JSON ({e})") from None
    return scene_from_dict(data, base_dir=os.path.dirname(os.path.abspath(path)), source=path,
                           **kwargs)


# ----------------------------------------------------------------------------- writing

def _tolist(x) -> Any:
    return np.asarray(x, dtype=np.float64).tolist()


def material_to_dict(m: Material) -> dict:
    return {k: _tolist(getattr(m, k)) for k in MATERIAL_DEFAULTS}


def scene_to_dict(scene: Scene, mesh_path: str | None = None) -> dict:
    """The scene-file form of `scene` (every key written out); `load_scene` reads it back."""
    lights = [{k: _tolist(getattr(scene.lights, k)[i]) for k in LIGHT_DEFAULTS}
              for i in range(scene.lights.count)]
    material = material_to_dict(scene.material)
    if scene.back_material is not None:
        material = {"front": material, "back": material_to_dict(scene.back_material)}
    cam = scene.camera
    return {
        "image": {"width": scene.width, "height": scene.height},
        "background": _tolist(scene.background),
        "camera": {k: _tolist(getattr(cam, k)) for k in CAMERA_DEFAULTS},
        "mesh": {"path": mesh_path or scene.mesh_path},
        "shading": scene.shading,
        "specular_model": scene.specular_model,
        "light_model": {"ambient": _tolist(scene.light_model.ambient),
                        "local_viewer": scene.light_model.local_viewer,
                        "two_side": scene.light_model.two_side},
        "lights": lights,
        "material": material,
    }


def save_scene(scene: Scene, path: str | os.PathLike, mesh_path: str | None = None) -> None:
    """Write `scene` as a JSON scene file, atomically (a temporary file, then a rename)."""
    from ._io import atomic_write_text
    atomic_write_text(path, json.dumps(scene_to_dict(scene, mesh_path), indent=2) + "\n")
