"""Scenes: everything one image needs, and the JSON scene-file format that mirrors OpenGL.

A scene file's keys are glLight / glMaterial / glLightModel's names in lower case; every
key but `mesh` is optional and defaults to OpenGL's value, except that a light's diffuse
and specular default to white for every light (OpenGL makes lights 1..7 black).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from typing import Any

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from ._arrays import as_float, float_dtype
from ._camera import Camera
from ._lighting import SPECULAR_MODELS, Terms, needed_terms
from ._lights import Light, LightModel, Material
from ._mesh import Mesh, MeshError, load_obj, load_obj_groups
from ._raster import MAX_IMAGE_SIDE
from ._shading import SHADINGS


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file, the key and the problem."""


# ----------------------------------------------------------------------------- limits
#
# What a scene may hold (files and `Scene` alike where it is said so), chosen so that the
# renderer's float32 arithmetic neither overflows, underflows nor loses the scene:
#
# - image: width and height in [1, MAX_IMAGE_SIDE] (16384, llvmpipe's largest viewport;
#   2^28 pixels, so every pixel index, padded tiles and RGBA channels included, fits in
#   int32; past 8192 the rasteriser's exact edge test gives way to a float32 one);
# - every number: finite, and 0 or of a magnitude float32 can hold as a normal number,
#   [1.1754944e-38, 3.4028235e+38] (with dtype float64 that of float64);
# - coordinates (camera eye, target and up, light positions, the point xyz / w of a
#   positional light, spot directions, mesh vertices): within +-COORDINATE_LIMIT (1e18),
#   so that squared distances stay finite;
# - colour channels: within +-COLOUR_LIMIT (1e12), so that the lighting sum (products of
#   two colours, times attenuation up to 1e6, over the lights) stays finite;
# - camera.near in [1e-18, 1e18], and camera.near / camera.far >= MIN_NEAR_FAR_RATIO
#   (2^-24, float32's unit roundoff): past it the window depth of everything but the
#   nearest geometry rounds to 1, the far plane's depth, and is not drawn (Mesa draws
#   nothing either); a ratio below ~1e-5 already leaves surfaces close in depth to
#   rounding (z-fighting);
# - camera.fovy_deg in [1e-6, 179.9] (nearer 180, float32's tan(fovy / 2) loses its digits;
#   at 180 its sign);
# - camera.up: not zero, and not parallel to the view direction f, nor so nearly that
#   float32 cannot find the camera's roll: |f x up| must exceed UP_MIN_SINE (1e-3) times
#   the sum of the magnitudes of the products it subtracts (for an oblique up, the sine of
#   the angle between them must exceed 1e-3, ~0.06 degrees; an up along an axis when
#   looking almost along that axis, whose cross product cancels nothing, is fine);
# - and OpenGL's own: shininess and spot exponent in [0, 128], spot cutoff in [0, 90] or
#   180, attenuations >= 0, background in [0, 1].

COORDINATE_LIMIT = 1e18
COLOUR_LIMIT = 1e12
MIN_NEAR_FAR_RATIO = 2.0 ** -24
NEAR_LIMITS = (1e-18, 1e18)
FOVY_LIMITS = (1e-6, 179.9)
UP_MIN_SINE = 1e-3
_MAX_JSON_DEPTH = 64


def check_image_size(width, height) -> None:
    """SceneError unless width and height are integers in [1, MAX_IMAGE_SIDE]."""
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int):
            raise SceneError(f"image {name} must be an integer, got {v!r}")
        if not 1 <= v <= MAX_IMAGE_SIDE:
            raise SceneError(f"image {name} {v} is out of range [1, {MAX_IMAGE_SIDE}] "
                             f"(image size {width}x{height})")


class SceneWarning(UserWarning):
    """Something in a scene's files that is drawn, but maybe not as meant: a material the
    mesh names and its .mtl lacks, a missing .mtl, a texture map ignored. One line each,
    naming file, line and material."""


class Scene(eqx.Module):
    """One image's worth of state.

    Fields:
        mesh, camera, lights, light_model: see their classes.
        material: front material (also the back one unless `back_material` is set).
        back_material: back material for two-sided lighting, or None.
        background: (4,) RGBA where nothing is drawn.
        width, height: static image size in pixels, each in [1, MAX_IMAGE_SIDE] (16384).
        shading: static "flat" | "gouraud" | "phong".
        specular_model: static "blinn" | "phong".
        mesh_path: static path the mesh came from (for saving), or None.
        material_names: static, for a mesh of several materials (`Mesh.face_material`):
            their names, in the order of the stacked `material` fields ((M, 4) colours,
            (M,) shininess); None for one material.
        terms: static `Terms`, the parts of the lighting equation the renderer compiles;
            the default is all of them. `simplify` sets them from the scene's values.

    A bad static field (an image too large, an unknown shading) raises SceneError, also
    from `replace`.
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
    material_names: tuple | None = eqx.field(static=True, default=None)

    def replace(self, **changes) -> "Scene":
        """A copy with some fields changed (static ones too, unlike `eqx.tree_at`)."""
        import dataclasses
        return dataclasses.replace(self, **changes)

    def __check_init__(self):
        check_image_size(self.width, self.height)
        if self.shading not in SHADINGS:
            raise SceneError(f"shading must be one of {SHADINGS}, got {self.shading!r}")
        if self.specular_model not in SPECULAR_MODELS:
            raise SceneError(f"specular_model must be one of {SPECULAR_MODELS}, got {self.specular_model!r}")
        stacked = getattr(self.material.shininess, "ndim", 0) == 1
        if self.material_names is not None:
            m = len(self.material_names)
            if not stacked or self.material.shininess.shape[0] != m:
                raise SceneError(f"material_names names {m} materials, but material holds "
                                 f"{getattr(self.material.shininess, 'shape', ())} shininess values")
        elif stacked:
            raise SceneError("a stacked material (several materials) needs material_names")


# ----------------------------------------------------------------------------- reading

_KEYS = {
    "top": {"image", "background", "camera", "mesh", "shading", "specular_model", "materials",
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


def _fmt(x) -> str:
    """A number as the shortest text that reads back as it: 90.0000001 (not 90), -1 (not
    -1.0), 1e+12 and 1.1754944e-38 in scientific notation; a huge integer by its digits."""
    if isinstance(x, int) and not isinstance(x, bool):
        if abs(x) < 10 ** 7:
            return str(x)
        digits = str(abs(x))
        if len(digits) > 17:
            return f"{'-' if x < 0 else ''}{digits[0]}.{digits[1:4]}...e+{len(digits) - 1} ({len(digits)} digits)"
    x = float(x)
    if x != 0 and not 1e-4 <= abs(x) < 1e7:
        return np.format_float_scientific(x, unique=True, trim="-", exp_digits=2)
    if x.is_integer():
        return str(int(x))
    return repr(x)


def _interval(lo, hi, lo_open=False, hi_open=False) -> str:
    return f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"


_JSON_TYPES = {dict: "object", list: "list", tuple: "list", str: "string", bool: "true/false",
               type(None): "null", int: "number", float: "number"}


def _kind(value) -> str:
    return _JSON_TYPES.get(type(value), type(value).__name__)


def _show(value, limit: int = 60) -> str:
    """`value` as JSON for a one-line message, cut to `limit` characters."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError, RecursionError):
        text = repr(value)
    text = text.replace("\n", "\\n")
    return text if len(text) <= limit else text[:limit] + "..."


class _Object(dict):
    """A JSON object as read, remembering the keys that appeared more than once."""

    duplicates: tuple = ()


def _object_pairs(pairs):
    obj = _Object(pairs)
    if len(obj) != len(pairs):
        seen, dup = set(), []
        for k, _ in pairs:
            if k in seen and k not in dup:
                dup.append(k)
            seen.add(k)
        obj.duplicates = tuple(dup)
    return obj


def _depth(value, limit: int) -> int:
    """Nesting depth of lists and objects in `value`, counted up to `limit` + 1."""
    depth, level = 0, [value]
    while level and depth <= limit:
        nxt = []
        for v in level:
            if isinstance(v, dict):
                nxt.extend(v.values())
            elif isinstance(v, (list, tuple)):
                nxt.extend(v)
        if not nxt:
            break
        depth, level = depth + 1, nxt
    return depth


class _Reader:
    def __init__(self, source: str, dtype):
        self.source = source
        info = np.finfo(dtype)
        self.dtype = np.dtype(dtype)
        self.max, self.tiny = float(info.max), float(info.tiny)
        self.max_text = repr(info.max.item()) if self.dtype == np.float64 else str(np.float32(info.max))
        self.tiny_text = repr(info.tiny.item()) if self.dtype == np.float64 else str(np.float32(info.tiny))

    def fail(self, key: str, problem: str):
        raise SceneError(f"{self.source}: {key}: {problem}".replace("\n", "\\n"))

    def table(self, value, key: str, kind: str, label: str | None = None) -> dict:
        if not isinstance(value, dict):
            self.fail(label or key, f"expected an object, got {_kind(value)}")
        unknown = sorted(set(value) - _KEYS[kind], key=str) if kind is not None else []
        if unknown:
            self.fail(f"{key}.{unknown[0]}" if key else str(unknown[0]),
                      f"unknown key (expected one of {sorted(_KEYS[kind])})")
        for dup in getattr(value, "duplicates", ()):
            self.fail(f"{key}.{dup}" if key else dup, "appears more than once (which one is meant?)")
        return value

    def number(self, value, key: str, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
        """A finite number that the renderer's float type holds, within [lo, hi] if given
        (open at an end where said so)."""
        if isinstance(value, (np.integer, np.floating)):  # from Python callers of scene_from_dict
            value = value.item()
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"expected a number, got {_show(value)}")
        try:
            x = float(value)
        except OverflowError:
            x = math.inf if value > 0 else -math.inf
        if math.isnan(x) or (math.isinf(x) and isinstance(value, float)):
            self.fail(key, f"expected a finite number, got {value}")
        lo_v, hi_v = (-self.max if lo is None else lo), (self.max if hi is None else hi)
        if not (lo_v < x < hi_v or (x == lo_v and not lo_open) or (x == hi_v and not hi_open)):
            # An end the key does not set is the float type's.
            lo_text = f"-{self.max_text}" if lo is None else _fmt(lo)
            hi_text = self.max_text if hi is None else _fmt(hi)
            beyond = (hi is None and x > self.max) or (lo is None and x < -self.max)
            what = f"outside {self.dtype.name}'s range" if beyond else "out of range"
            self.fail(key, f"{_fmt(value)} is {what} {'(' if lo_open else '['}{lo_text}, {hi_text}"
                           f"{')' if hi_open else ']'}")
        if x != 0 and abs(x) < self.tiny:
            self.fail(key, f"{_fmt(value)} is too small for {self.dtype.name}: a nonzero number needs "
                           f"a magnitude of at least {self.tiny_text} (or write 0)")
        return x

    def vector(self, value, key: str, lengths: tuple[int, ...], limit=None) -> list[float]:
        if not isinstance(value, (list, tuple)) or len(value) not in lengths:
            want = " or ".join(str(n) for n in lengths)
            self.fail(key, f"expected a list of {want} numbers, got {_show(value)}")
        lo = None if limit is None else -limit
        return [self.number(v, f"{key}[{i}]", lo, limit) for i, v in enumerate(value)]

    def colour(self, value, key: str) -> list[float]:
        c = self.vector(value, key, (3, 4), COLOUR_LIMIT)
        return c + [1.0] if len(c) == 3 else c

    def flag(self, value, key: str) -> bool:
        if not isinstance(value, bool):
            self.fail(key, f"expected true or false, got {_show(value)}")
        return value

    def choice(self, value, key: str, options) -> str:
        if not isinstance(value, str) or value not in options:
            self.fail(key, f"expected one of {list(options)}, got {_show(value)}")
        return value

    def integer(self, value, key: str, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            self.fail(key, f"expected a positive integer, got {_show(value)}")
        if value > hi:
            self.fail(key, f"{_fmt(value)} is out of range [1, {hi}]")
        return value

    def rounded(self, xs) -> np.ndarray:
        """`xs` as the renderer will hold them (rounded to its float type), in float64."""
        return np.asarray(xs, dtype=self.dtype).astype(np.float64)

    def material(self, value, key: str) -> dict:
        m = {**MATERIAL_DEFAULTS, **self.table(value, key, "material")}
        out = {k: self.colour(m[k], f"{key}.{k}") for k in ("ambient", "diffuse", "specular", "emission")}
        out["shininess"] = self.number(m["shininess"], f"{key}.shininess", 0, 128)
        return out

    def light(self, value, key: str) -> dict:
        l = {**LIGHT_DEFAULTS, **self.table(value, key, "light")}
        out = {k: self.colour(l[k], f"{key}.{k}") for k in ("ambient", "diffuse", "specular")}
        out["position"] = self.vector(l["position"], f"{key}.position", (4,), COORDINATE_LIMIT)
        out["spot_direction"] = self.vector(l["spot_direction"], f"{key}.spot_direction", (3,),
                                            COORDINATE_LIMIT)
        if not any(out["spot_direction"]):
            self.fail(f"{key}.spot_direction", "must not be the zero vector")
        x, y, z, w = out["position"]
        if w == 0 and not (x or y or z):
            self.fail(f"{key}.position", "a directional light (w = 0) needs a nonzero direction")
        if w != 0:
            point = [c / w for c in (x, y, z)]
            if max(abs(c) for c in point) > COORDINATE_LIMIT:
                self.fail(f"{key}.position", f"the light's point xyz / w = [{', '.join(f'{c:.6g}' for c in point)}] "
                                             f"is out of range {_interval(-COORDINATE_LIMIT, COORDINATE_LIMIT)} "
                                             "(a light at infinity has w = 0)")
        out["spot_exponent"] = self.number(l["spot_exponent"], f"{key}.spot_exponent", 0, 128)
        cutoff = self.number(l["spot_cutoff"], f"{key}.spot_cutoff")
        if not (0 <= cutoff <= 90 or cutoff == 180):
            self.fail(f"{key}.spot_cutoff", f"{_fmt(l['spot_cutoff'])} is not in [0, 90] and not 180")
        out["spot_cutoff"] = cutoff
        for k in ("constant_attenuation", "linear_attenuation", "quadratic_attenuation"):
            out[k] = self.number(l[k], f"{key}.{k}", 0)
        if w != 0 and not (out["constant_attenuation"] or out["linear_attenuation"]
                           or out["quadratic_attenuation"]):
            self.fail(f"{key}", "constant, linear and quadratic attenuation are all zero")
        return out

    def camera(self, value) -> dict:
        cam = {**CAMERA_DEFAULTS, **self.table(value, "camera", "camera")}
        out = {k: self.vector(cam[k], f"camera.{k}", (3,), COORDINATE_LIMIT) for k in ("eye", "target", "up")}
        out["fovy_deg"] = self.number(cam["fovy_deg"], "camera.fovy_deg", *FOVY_LIMITS)
        out["near"] = self.number(cam["near"], "camera.near", *NEAR_LIMITS)
        out["far"] = self.number(cam["far"], "camera.far", 0, NEAR_LIMITS[1], lo_open=True)
        if out["far"] <= out["near"]:
            self.fail("camera.far", f"must be greater than camera.near ({_fmt(cam['near'])})")
        if out["near"] < out["far"] * MIN_NEAR_FAR_RATIO:
            self.fail("camera.near", f"{_fmt(cam['near'])} is too small for camera.far = {_fmt(cam['far'])}: "
                                     "near / far must be at least 2^-24 (about 5.96e-08, float32's precision), "
                                     "else window depths round to 1 and nothing but the nearest geometry is drawn")
        eye, target, up = (self.rounded(out[k]) for k in ("eye", "target", "up"))
        if np.array_equal(eye, target):
            self.fail("camera.target", "equals camera.eye" + ("" if out["eye"] == out["target"] else
                                                               f" in {self.dtype.name}")
                      + ": the view direction is undefined")
        f = target - eye
        cross = np.cross(f, up)
        # What float32 subtracts to get the cross product: its error is ~1e-7 of this.
        scale = np.linalg.norm(np.abs(f[[1, 2, 0]] * up[[2, 0, 1]]) + np.abs(f[[2, 0, 1]] * up[[1, 2, 0]]))
        if not up.any():
            self.fail("camera.up", "is the zero vector")
        if not np.linalg.norm(cross) > UP_MIN_SINE * scale:
            sine = np.linalg.norm(cross) / (np.linalg.norm(f) * np.linalg.norm(up))
            self.fail("camera.up", "is parallel to the view direction" if sine == 0 else
                      f"is too nearly parallel to the view direction ({np.degrees(np.arcsin(min(sine, 1.0))):.3g} "
                      "degrees off it) for float32 to find which way is up")
        return out


def scene_from_dict(data: dict, *, base_dir: str = ".", source: str = "<scene>",
                    mesh: Mesh | None = None, dtype=None) -> Scene:
    """Build a `Scene` from a parsed scene file (the keys: docs/scene-format.md).

    Args:
        data: the parsed JSON object.
        base_dir: directory that a relative mesh path is taken from.
        source: name used in error messages (normally the file's path).
        mesh: an already loaded mesh to use instead of reading `mesh.path` again.
        dtype: float dtype of the arrays (default: JAX's default float).

    Raises:
        SceneError: naming `source`, the key and the problem (the limits on values are
            at the top of this module).

    Warns:
        SceneWarning: a material the mesh's groups name and its .mtl files lack, a missing
            .mtl file, what the .mtl reader warns about.
    """
    dt = np.dtype(dtype or float_dtype())
    r = _Reader(source, dt)
    if _depth(data, _MAX_JSON_DEPTH) > _MAX_JSON_DEPTH:
        r.fail("the file's top level", f"nested more than {_MAX_JSON_DEPTH} levels deep (a scene needs 4)")
    top = r.table(data, "", "top", label="the file's top level")
    if "mesh" not in top:
        r.fail("mesh", "missing (a scene needs a mesh: {\"path\": \"file.obj\"})")
    image = {**IMAGE_DEFAULTS, **r.table(top.get("image", {}), "image", "image")}
    width = r.integer(image["width"], "image.width", MAX_IMAGE_SIDE)
    height = r.integer(image["height"], "image.height", MAX_IMAGE_SIDE)
    background = r.colour(top.get("background", [0, 0, 0, 0]), "background")
    for i, c in enumerate(background):
        r.number(c, f"background[{i}]", 0, 1)
    camera = r.camera(top.get("camera", {}))
    shading = r.choice(top.get("shading", "gouraud"), "shading", SHADINGS)
    specular_model = r.choice(top.get("specular_model", "blinn"), "specular_model", SPECULAR_MODELS)
    lm = {**LIGHT_MODEL_DEFAULTS, **r.table(top.get("light_model", {}), "light_model", "light_model")}
    light_model = LightModel(r.colour(lm["ambient"], "light_model.ambient"),
                             r.flag(lm["local_viewer"], "light_model.local_viewer"),
                             r.flag(lm["two_side"], "light_model.two_side"))
    lights_in = top.get("lights", [{}])
    if not isinstance(lights_in, list) or not lights_in:
        r.fail("lights", f"expected a non-empty list of lights, got {_show(lights_in)}")
    lights = [r.light(l, f"lights[{i}]") for i, l in enumerate(lights_in)]
    mat_in = top.get("material", {})
    if isinstance(mat_in, dict) and ("front" in mat_in or "back" in mat_in):
        unknown = sorted(set(mat_in) - {"front", "back"})
        if unknown:
            r.fail(f"material.{unknown[0]}", "unknown key (with front/back, expected only 'front' and 'back')")
        for dup in getattr(mat_in, "duplicates", ()):
            r.fail(f"material.{dup}", "appears more than once (which one is meant?)")
        front = r.material(mat_in.get("front", {}), "material.front")
        back = r.material(mat_in.get("back", {}), "material.back")
    else:
        front, back = r.material(mat_in, "material"), None
    mesh_spec = r.table(top["mesh"], "mesh", "mesh")
    if "path" not in mesh_spec or not isinstance(mesh_spec["path"], str) or not mesh_spec["path"]:
        r.fail("mesh.path", "missing (expected the path of an OBJ file)" if "path" not in mesh_spec else
               f"expected the path of an OBJ file, got {_show(mesh_spec['path'])}")
    mesh_path = mesh_spec["path"]
    materials_in = top.get("materials")
    if materials_in is not None and "material" in top:
        r.fail("materials", "give either material (one for all faces) or materials (by name), not both")
    groups = None
    if mesh is None:
        full = mesh_path if os.path.isabs(mesh_path) else os.path.join(base_dir, mesh_path)
        try:
            if "material" in top:
                mesh = load_obj(full)
            else:
                groups = load_obj_groups(full)
                mesh = groups.mesh
                if not groups.names:
                    groups = None
        except MeshError as e:
            r.fail("mesh.path", str(e))
    elif mesh.face_material is not None:
        r.fail("mesh", "a mesh of several materials is read from its file, not passed in")
    if groups is None and materials_in is not None:
        r.fail("materials", "the mesh has no usemtl groups; give one material as material")
    names = None
    if groups is not None:
        names, per_group = _group_materials(r, groups, materials_in, full)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if vertices.size:
        bad = ~(np.abs(vertices) <= COORDINATE_LIMIT)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            r.fail("mesh.path", f"{mesh_path}: vertex {i + 1} has coordinate {vertices[i, j]:.7g}, out of range "
                                f"{_interval(-COORDINATE_LIMIT, COORDINATE_LIMIT)}")
    if not np.isfinite(np.asarray(mesh.normals, dtype=np.float64)).all():
        r.fail("mesh.path", f"{mesh_path}: the mesh has a normal that is not finite")
    arr = lambda x: as_float(x, dt)
    mesh = Mesh(arr(mesh.vertices), mesh.faces, arr(mesh.normals), mesh.face_material)
    stacked = {k: arr([l[k] for l in lights]) for k in LIGHT_DEFAULTS}
    if names is not None:
        # Stacked on the host: `jnp.stack` of concrete arrays would compile a program.
        material = Material(**{k: arr(np.stack([np.asarray(m[k], np.float64) for m in per_group]))
                               for k in MATERIAL_DEFAULTS})
    else:
        material = Material(**{k: arr(v) for k, v in front.items()})
    return Scene(
        mesh=mesh,
        camera=Camera(**{k: arr(v) for k, v in camera.items()}),
        lights=Light(**stacked),
        light_model=LightModel(arr(light_model.ambient), light_model.local_viewer, light_model.two_side),
        material=material,
        back_material=None if back is None else Material(**{k: arr(v) for k, v in back.items()}),
        background=arr(background),
        width=width, height=height, shading=shading, specular_model=specular_model,
        mesh_path=mesh_path, material_names=names,
    )


def _group_materials(r: "_Reader", groups, overrides, obj: str) -> tuple[tuple, list]:
    """The names and glMaterial values of an OBJ's material groups: from its .mtl files,
    fields overridden by the scene's `materials`; a group neither defines gets glMaterial's
    defaults, with a `SceneWarning` (as does a missing .mtl file or what `read_mtl` warns
    about). The faces before any `usemtl` are the material "default"."""
    from ._mtl import MaterialFileError, read_mtl

    overrides = r.table(overrides if overrides is not None else {}, "materials", None)
    library, missing = {}, []
    for line, lib in groups.mtllibs:
        if not os.path.isfile(lib):
            missing.append((line, lib))
            continue
        try:
            materials, notes = read_mtl(lib)
        except MaterialFileError as e:
            r.fail("mesh.path", str(e))
        for note in notes:
            warnings.warn(note, SceneWarning, stacklevel=3)
        for m in materials:
            library.setdefault(m.name, m.values)
    names = tuple(n if n else _free_name("default", groups.names) for n in groups.names)
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        r.fail(f"materials.{unknown[0]}", f"no such material in the mesh (its materials: {', '.join(names)})")
    values = []
    for name, group_name, line in zip(names, groups.names, groups.lines):
        base = library.get(group_name)
        if base is None and group_name and name not in overrides:
            where = ", ".join(lib for _, lib in groups.mtllibs) or "no mtllib"
            why = "its .mtl file is missing" if missing else f"not defined in {where}"
            warnings.warn(f"{obj}:{line}: usemtl {group_name}: {why}; drawn with the default material",
                          SceneWarning, stacklevel=3)
        given = overrides.get(name, {})
        values.append(r.material({**(base or MATERIAL_DEFAULTS), **r.table(given, f"materials.{name}", "material")},
                                 f"materials.{name}"))
    for line, lib in missing:
        if any(library.get(g) is None and n not in overrides for g, n in zip(groups.names, names) if g):
            warnings.warn(f"{lib}: material library not found (named by mtllib on line {line})",
                          SceneWarning, stacklevel=3)
    return names, values


def _free_name(name: str, taken) -> str:
    while name in taken:
        name += "_"
    return name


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
            data = json.load(fh, object_pairs_hook=_object_pairs)
    except FileNotFoundError:
        raise SceneError(f"{path}: scene file not found") from None
    except IsADirectoryError:
        raise SceneError(f"{path}: is a directory, not a scene file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(f"{path}: cannot read scene file ({e})".replace("\n", " ")) from None
    except json.JSONDecodeError as e:
        raise SceneError(f"{path}: not valid JSON ({e})") from None
    except RecursionError:
        raise SceneError(f"{path}: the file's top level: nested too deeply to read "
                         f"(a scene needs 4 levels)") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise SceneError(f"{path}: not a usable JSON file ({e})") from None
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
    materials = None
    if scene.material_names is not None:
        materials = {n: {k: v[i] for k, v in material.items()} for i, n in enumerate(scene.material_names)}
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
        **({"material": material} if materials is None else {"materials": materials}),
    }


def save_scene(scene: Scene, path: str | os.PathLike, mesh_path: str | None = None) -> None:
    """Write `scene` as a JSON scene file, atomically (a temporary file, then a rename)."""
    from ._io import atomic_write_text
    atomic_write_text(path, json.dumps(scene_to_dict(scene, mesh_path), indent=2) + "\n")
