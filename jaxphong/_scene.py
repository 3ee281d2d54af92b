"""Scenes: everything one image needs, and the JSON scene-file format that mirrors OpenGL.

A scene file's keys are glLight / glMaterial / glLightModel's names in lower case; every
key but `mesh` (or `meshes`) is optional and defaults to OpenGL's value, except that a
light's diffuse and specular default to white for every light (OpenGL makes lights 1..7
black).
"""

from __future__ import annotations

import json
import math
import os
import stat
import warnings
from typing import Any, NamedTuple

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from ._arrays import as_float, float_dtype, is_traced, strong_types
from ._camera import MAX_FOVY_DEG, Camera
from ._lighting import SPECULAR_MODELS, Terms, needed_terms
from ._lights import MAX_SHININESS, Light, LightModel, Material
from ._mesh import Mesh, MeshError, load_obj, load_obj_groups, model_matrix, transform_mesh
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
# - a `meshes[i].transform`: affine (last row [0, 0, 0, 1]) and invertible in float32, its
#   upper 3x3's smallest singular value more than MIN_TRANSFORM_RATIO (2^-24) of its
#   largest, so that normals have an inverse transpose; the placed vertices within
#   COORDINATE_LIMIT as a mesh's are;
# - and OpenGL's own: shininess and spot exponent in [0, 128], spot cutoff in [0, 90] or
#   180, attenuations >= 0, background in [0, 1].

COORDINATE_LIMIT = 1e18
COLOUR_LIMIT = 1e12
MIN_NEAR_FAR_RATIO = 2.0 ** -24
NEAR_LIMITS = (1e-18, 1e18)
FOVY_LIMITS = (1e-6, MAX_FOVY_DEG)
UP_MIN_SINE = 1e-3
MIN_TRANSFORM_RATIO = 2.0 ** -24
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


class SceneObject(NamedTuple):
    """One entry of a scene file's `meshes`, as it was placed in the scene's one `Mesh`.

    Fields:
        name: the object's name (its `name`, else its file's name without the extension).
        path: the OBJ file, a full path.
        transform: its (4, 4) model matrix, row-major, as 16 floats.
        faces: (start, stop): its triangles are `Scene.mesh.faces[start:stop]`.
        materials: (name in the object's file, index into the scene's materials) per
            `usemtl` group ("default" for faces before any `usemtl`), or one
            (None, index) for an object of one material.
    """

    name: str
    path: str
    transform: tuple
    faces: tuple
    materials: tuple


class MeshOrigin(NamedTuple):
    """Where a scene's mesh and materials came from: what `scene_to_dict` and the OBJ
    export need beyond the arrays.

    Fields:
        objects: the `SceneObject`s of a scene file's `meshes`, in drawing order; () for a
            scene of one `mesh`.
        illum: per material (`Scene.material_names` order), the illumination model its
            .mtl gave, or None (kept so that a written .mtl says what it read).
    """

    objects: tuple = ()
    illum: tuple = ()


class Scene(eqx.Module):
    """One image's worth of state.

    Fields:
        mesh, camera, lights, light_model: see their classes.
        material: front material (also the back one unless `back_material` is set).
        back_material: back material for two-sided lighting, or None; stacked as
            `material` is in a scene of several materials.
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
        origin: static `MeshOrigin` (the objects of a scene file's `meshes`, the .mtl's
            illumination models), or None for a scene built in code.

    A bad static field (an image too large, an unknown shading) raises SceneError, also
    from `replace`. Weakly typed arrays (`jnp.asarray(10.0)`) are stored as ordinary
    ones of their dtype, so that they key no compiled program of their own.
    """

    # (Converted at construction and at `replace`: see `strong_types`.)
    mesh: Mesh = eqx.field(converter=strong_types)
    camera: Camera = eqx.field(converter=strong_types)
    lights: Light = eqx.field(converter=strong_types)
    light_model: LightModel = eqx.field(converter=strong_types)
    material: Material = eqx.field(converter=strong_types)
    back_material: Material | None = eqx.field(converter=strong_types)
    background: Float[Array, "4"] = eqx.field(converter=strong_types)
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    shading: str = eqx.field(static=True, default="gouraud")
    specular_model: str = eqx.field(static=True, default="blinn")
    mesh_path: str | None = eqx.field(static=True, default=None)
    terms: Terms = eqx.field(static=True, default=Terms())
    material_names: tuple | None = eqx.field(static=True, default=None)
    origin: MeshOrigin | None = eqx.field(static=True, default=None)

    def replace(self, **changes) -> "Scene":
        """A copy with some fields changed (static ones too, unlike `eqx.tree_at`).

        `mesh_path=None` also drops `origin` (unless it is given): both say where the mesh
        came from, and what renders and fits compile must not depend on either."""
        import dataclasses
        if "mesh_path" in changes and changes["mesh_path"] is None:
            changes.setdefault("origin", None)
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
        faces_material = None if self.mesh is None else self.mesh.face_material
        if faces_material is not None:
            if self.material_names is None:
                raise SceneError("mesh.face_material picks one of several materials per face, but the scene "
                                 "has one material: give material_names and stacked materials, or no face_material")
            if not is_traced(faces_material) and faces_material.size:
                m, top = len(self.material_names), int(np.max(np.asarray(faces_material)))
                if top >= m:
                    raise SceneError(f"mesh.face_material names material {top}, but the scene has {m} "
                                     f"materials (material_names)")
        back = self.back_material
        if back is not None and getattr(back.shininess, "shape", ()) != getattr(self.material.shininess, "shape", ()):
            raise SceneError(f"back_material holds {getattr(back.shininess, 'shape', ())} shininess values, "
                             f"material {getattr(self.material.shininess, 'shape', ())}: one back per front")


# ----------------------------------------------------------------------------- reading

_KEYS = {
    "top": {"image", "background", "camera", "mesh", "meshes", "shading", "specular_model", "materials",
            "light_model", "lights", "material"},
    "image": {"width", "height"},
    "camera": {"eye", "target", "up", "fovy_deg", "near", "far"},
    "mesh": {"path"},
    "object": {"path", "name", "transform", "material", "materials"},
    "transform": {"translate", "rotate_deg", "scale"},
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
    def __init__(self, source: str, dtype, allow_outside: bool = False):
        self.source = source
        self.allow_outside = allow_outside  # files a mesh names (mtllib) may be outside its folder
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
        out["shininess"] = self.number(m["shininess"], f"{key}.shininess", 0, MAX_SHININESS)
        return out

    def sides(self, value, key: str, base: dict | None = None) -> tuple[dict, dict | None]:
        """(front, back) glMaterial values of a material: its keys, or {"front": {...},
        "back": {...}} (back None without that form); each side takes its keys over
        `base` (default: glMaterial's defaults)."""
        base = MATERIAL_DEFAULTS if base is None else base
        if isinstance(value, dict) and ("front" in value or "back" in value):
            unknown = sorted(set(value) - {"front", "back"}, key=str)
            if unknown:
                self.fail(f"{key}.{unknown[0]}", "unknown key (with front/back, expected only 'front' and 'back')")
            for dup in getattr(value, "duplicates", ()):
                self.fail(f"{key}.{dup}", "appears more than once (which one is meant?)")
            return tuple(self.material({**base, **self.table(value.get(side, {}), f"{key}.{side}", "material")},
                                       f"{key}.{side}") for side in ("front", "back"))
        return self.material({**base, **self.table(value, key, "material")}, key), None

    def path(self, spec: dict, key: str) -> str:
        """The OBJ path of a `mesh` or `meshes[i]` entry."""
        if "path" not in spec:
            self.fail(f"{key}.path", "missing (expected the path of an OBJ file)")
        if not isinstance(spec["path"], str) or not spec["path"]:
            self.fail(f"{key}.path", f"expected the path of an OBJ file, got {_show(spec['path'])}")
        return spec["path"]

    def transform(self, value, key: str) -> np.ndarray:
        """(4, 4) float64 model matrix of a `meshes[i].transform`: 4 rows of 4 numbers
        (row-major, last row [0, 0, 0, 1]), or {"translate", "rotate_deg", "scale"} (see
        `model_matrix`); invertible, so that normals have an inverse transpose."""
        if isinstance(value, dict):
            t = self.table(value, key, "transform")
            translate = self.vector(t.get("translate", [0, 0, 0]), f"{key}.translate", (3,), COORDINATE_LIMIT)
            rotate = self.vector(t.get("rotate_deg", [0, 0, 0]), f"{key}.rotate_deg", (3,))
            scale = t.get("scale", 1)
            if isinstance(scale, (list, tuple)):
                scale = self.vector(scale, f"{key}.scale", (3,))
            else:
                scale = [self.number(scale, f"{key}.scale")] * 3
            if not all(scale):
                self.fail(f"{key}.scale", f"{_show(t['scale'])} has a zero factor, which flattens the mesh "
                                          "(a transform must be invertible)")
            m = model_matrix(translate, rotate, scale)
        elif isinstance(value, (list, tuple)):
            if len(value) != 4 or not all(isinstance(row, (list, tuple)) and len(row) == 4 for row in value):
                self.fail(key, "expected 4 rows of 4 numbers (row-major) or {\"translate\", \"rotate_deg\", "
                               f"\"scale\"}}, got {_show(value)}")
            m = np.array([[self.number(x, f"{key}[{i}][{j}]") for j, x in enumerate(row)]
                          for i, row in enumerate(value)], np.float64)
            if m[3].tolist() != [0, 0, 0, 1]:
                self.fail(f"{key}[3]", f"the last row must be [0, 0, 0, 1], got {_show(value[3])} (a projective "
                                       "transform has no normal matrix: give an affine one)")
            if np.abs(m[:3, 3]).max() > COORDINATE_LIMIT:
                self.fail(key, f"a translation out of range {_interval(-COORDINATE_LIMIT, COORDINATE_LIMIT)}")
        else:
            self.fail(key, "expected 4 rows of 4 numbers (row-major) or {\"translate\", \"rotate_deg\", "
                           f"\"scale\"}}, got {_show(value)}")
        singular = np.linalg.svd(m[:3, :3], compute_uv=False)
        with np.errstate(over="ignore"):
            if not (np.isfinite(singular).all() and singular[-1] > singular[0] * MIN_TRANSFORM_RATIO):
                self.fail(key, "is singular: it flattens the mesh, and normals have no inverse transpose"
                          + ("" if singular[-1] == 0 else f" (its smallest singular value is {singular[-1] / singular[0]:.3g} "
                                                           "of its largest; float32 needs at least 2^-24)"))
        return m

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
        out["spot_exponent"] = self.number(l["spot_exponent"], f"{key}.spot_exponent", 0, MAX_SHININESS)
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
                    mesh: Mesh | None = None, dtype=None, allow_outside: bool = False) -> Scene:
    """Build a `Scene` from a parsed scene file (the keys: docs/scene-format.md).

    Args:
        data: the parsed JSON object.
        base_dir: directory that a relative mesh path is taken from.
        source: name used in error messages (normally the file's path).
        mesh: an already loaded mesh to use instead of reading `mesh.path` again.
        dtype: float dtype of the arrays (default: JAX's default float).
        allow_outside: read the material libraries a mesh names (`mtllib`) wherever they
            are; by default only those in the mesh file's folder or below it are read, and
            another is refused (SceneError): a mesh file from elsewhere must not make the
            reader open, or quote, any file on the machine.

    Raises:
        SceneError: naming `source`, the key and the problem (the limits on values are
            at the top of this module).

    Warns:
        SceneWarning: a material the mesh's groups name and its .mtl files lack, a missing
            .mtl file, what the .mtl reader warns about.
    """
    dt = np.dtype(dtype or float_dtype())
    r = _Reader(source, dt, allow_outside)
    if _depth(data, _MAX_JSON_DEPTH) > _MAX_JSON_DEPTH:
        r.fail("the file's top level", f"nested more than {_MAX_JSON_DEPTH} levels deep (a scene needs 4)")
    top = r.table(data, "", "top", label="the file's top level")
    if "mesh" in top and "meshes" in top:
        r.fail("meshes", "give either mesh (one OBJ file) or meshes (a list of objects), not both")
    if "mesh" not in top and "meshes" not in top:
        r.fail("mesh", "missing (a scene needs a mesh: {\"path\": \"file.obj\"}, or meshes: [{\"path\": ...}, ...])")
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
    if "meshes" in top:
        for other in ("material", "materials"):
            if other in top:
                r.fail(other, f"with meshes, each object has its own: give meshes[i].{other}")
        if mesh is not None:
            r.fail("meshes", "a scene of several meshes is read from its files, not passed in")
        geometry = _read_objects(r, top["meshes"], base_dir)
    else:
        geometry = _read_mesh(r, top, base_dir, mesh)
    arr = lambda x: as_float(x, dt)
    g = geometry
    mesh = Mesh(arr(g.vertices), g.faces, arr(g.normals), g.face_material)
    stacked = {k: arr([l[k] for l in lights]) for k in LIGHT_DEFAULTS}
    material, back_material = _material_stack(arr, g.fronts, g.backs, stacked=g.names is not None)
    return Scene(
        mesh=mesh,
        camera=Camera(**{k: arr(v) for k, v in camera.items()}),
        lights=Light(**stacked),
        light_model=LightModel(arr(light_model.ambient), light_model.local_viewer, light_model.two_side),
        material=material,
        back_material=back_material,
        background=arr(background),
        width=width, height=height, shading=shading, specular_model=specular_model,
        mesh_path=g.mesh_path, material_names=g.names,
        origin=MeshOrigin(g.objects, g.illum) if (g.objects or any(i is not None for i in g.illum)) else None,
    )


class _Geometry(NamedTuple):
    """A scene's mesh as read (float64 host arrays) and its materials' glMaterial values."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    face_material: np.ndarray | None
    names: tuple | None  # None: one material
    fronts: list  # glMaterial dicts, one per material
    backs: list  # per material a dict, or None where it has no back of its own
    illum: tuple = ()
    objects: tuple = ()
    mesh_path: str | None = None


def _material_stack(arr, fronts, backs, stacked: bool):
    """(material, back_material or None) from glMaterial dicts: stacked (M, ...) for a
    scene of several materials (on the host: `jnp.stack` of concrete arrays would compile
    a program); a back material for all when any has one (the others' back is their
    front, as when glMaterial set GL_FRONT_AND_BACK)."""
    backs = [f if b is None else b for f, b in zip(fronts, backs)] if any(b is not None for b in backs) else None
    if not stacked:
        one = lambda m: Material(**{k: arr(v) for k, v in m.items()})
        return one(fronts[0]), None if backs is None else one(backs[0])
    stack = lambda ms: Material(**{k: arr(np.stack([np.asarray(m[k], np.float64) for m in ms]))
                                   for k in MATERIAL_DEFAULTS})
    return stack(fronts), None if backs is None else stack(backs)


def _check_mesh(r: _Reader, vertices, normals, key: str, path: str, placed: bool = False) -> None:
    """Vertices within COORDINATE_LIMIT and finite normals, or SceneError at `key`
    (`placed`: the vertices an object's transform gave)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.size:
        bad = ~(np.abs(vertices) <= COORDINATE_LIMIT)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            what = (f"places {path}'s vertex {i + 1} at coordinate" if placed else
                    f"{path}: vertex {i + 1} has coordinate")
            r.fail(key, f"{what} {vertices[i, j]:.7g}, out of range {_interval(-COORDINATE_LIMIT, COORDINATE_LIMIT)}")
    if not np.isfinite(np.asarray(normals, dtype=np.float64)).all():
        r.fail(key, f"{path}: the mesh has a normal that is not finite")


def _read_mesh(r: _Reader, top: dict, base_dir: str, mesh: Mesh | None) -> _Geometry:
    """The `mesh` key: one OBJ file, with one material (`material`) or its groups'."""
    mat_in = top.get("material", {})
    front, back = r.sides(mat_in, "material")
    mesh_path = r.path(r.table(top["mesh"], "mesh", "mesh"), "mesh")
    materials_in = top.get("materials")
    if materials_in is not None and "material" in top:
        r.fail("materials", "give either material (one for all faces) or materials (by name), not both")
    groups = None
    if mesh is None:
        full = mesh_path if os.path.isabs(mesh_path) else os.path.join(base_dir, mesh_path)
        try:
            mesh, groups = _obj_mesh(full, one_material="material" in top)
        except MeshError as e:
            r.fail("mesh.path", str(e))
    elif mesh.face_material is not None:
        r.fail("mesh", "a mesh of several materials is read from its file, not passed in")
    if groups is None and materials_in is not None:
        r.fail("materials", "the mesh has no usemtl groups; give one material as material")
    _check_mesh(r, mesh.vertices, mesh.normals, "mesh.path", mesh_path)
    arrays = (np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), np.asarray(mesh.normals, np.float64))
    if groups is None:
        return _Geometry(arrays[0], arrays[1], arrays[2], None, None, [front], [back], mesh_path=mesh_path)
    mats = _group_materials(r, groups, materials_in, full)
    return _Geometry(arrays[0], arrays[1], arrays[2], np.asarray(mesh.face_material),
                     tuple(m[0] for m in mats), [m[1] for m in mats], [m[2] for m in mats],
                     tuple(m[3] for m in mats), mesh_path=mesh_path)


class _Stack:
    """The materials of a scene of several objects, in order of first appearance. The same
    name from two objects is one material when the values agree (one .mtl's material
    placed twice), else the later is renamed OBJECT/NAME with a `SceneWarning`."""

    def __init__(self, r: _Reader):
        self.r = r
        self.names, self.fronts, self.backs, self.illum, self.owner = [], [], [], [], []

    def add(self, name: str, front: dict, back: dict | None, illum, index: int, obj: str) -> int:
        if name in self.names:
            k = self.names.index(name)
            if self.fronts[k] == front and self.backs[k] == back:
                return k
            new = _free_name(f"{obj}/{name}", self.names)
            first = self.owner[k]
            warnings.warn(f"{self.r.source}: meshes[{index}]: material {name!r} differs from the one of that name "
                          f"in meshes[{first}]; named {new!r} here (fit it as materials.{new}.FIELD)",
                          SceneWarning, stacklevel=3)
            name = new
        self.names.append(name)
        self.fronts.append(front)
        self.backs.append(back)
        self.illum.append(illum)
        self.owner.append(index)
        return len(self.names) - 1


def _object_names(r: _Reader, specs: list) -> list[str]:
    """Each object's name: its `name`, else its file's name without the extension, made
    distinct by -2, -3, ... where several objects share a file."""
    given = {}
    for i, spec in enumerate(specs):
        r.path(spec, f"meshes[{i}]")
        if "name" in spec:
            name = spec["name"]
            if not isinstance(name, str) or not name or name != name.strip() or not name.isprintable():
                r.fail(f"meshes[{i}].name", f"expected a name (printable, no leading or trailing space), got {_show(name)}")
            if name in given:
                r.fail(f"meshes[{i}].name", f"{name!r} is already the name of meshes[{given[name]}]")
            given[name] = i
    taken, names = set(given), []
    for spec in specs:
        if "name" in spec:
            names.append(spec["name"])
            continue
        stem = os.path.splitext(os.path.basename(spec["path"]))[0].strip() or "object"
        name, k = stem, 2
        while name in taken:
            name, k = f"{stem}-{k}", k + 1
        taken.add(name)
        names.append(name)
    return names


def _read_objects(r: _Reader, entries, base_dir: str) -> _Geometry:
    """The `meshes` key: objects drawn in list order, each placed by its transform and
    concatenated into one mesh, their materials stacked (`_Stack`)."""
    if not isinstance(entries, list) or not entries:
        r.fail("meshes", f"expected a non-empty list of objects ({{\"path\": \"file.obj\", ...}}), got {_show(entries)}")
    specs = [r.table(e, f"meshes[{i}]", "object", label=f"meshes[{i}]") for i, e in enumerate(entries)]
    names = _object_names(r, specs)
    stack = _Stack(r)
    vertices, normals, faces, face_material, objects = [], [], [], [], []
    n_vertices = n_faces = 0
    for i, (spec, name) in enumerate(zip(specs, names)):
        key = f"meshes[{i}]"
        path = spec["path"]
        full = os.path.abspath(path if os.path.isabs(path) else os.path.join(base_dir, path))
        matrix = r.transform(spec["transform"], f"{key}.transform") if "transform" in spec else np.eye(4)
        if "material" in spec and "materials" in spec:
            r.fail(f"{key}.materials", "give either material (one for all its faces) or materials (by name), not both")
        groups = None
        try:
            mesh, groups = _obj_mesh(full, one_material="material" in spec)
        except MeshError as e:
            r.fail(f"{key}.path", str(e))
        if groups is None:
            if "materials" in spec:
                r.fail(f"{key}.materials", "the mesh has no usemtl groups; give one material as material")
            front, back = r.sides(spec.get("material", {}), f"{key}.material")
            mapping = ((None, stack.add(name, front, back, None, i, name)),)
            local = np.zeros(mesh.faces.shape[0], np.int64)
        else:
            mats = _group_materials(r, groups, spec.get("materials"), full, key=f"{key}.materials",
                                    path_key=f"{key}.path")
            mapping = tuple((m[0], stack.add(*m, i, name)) for m in mats)
            local = np.asarray(mesh.face_material, np.int64)
        _check_mesh(r, mesh.vertices, mesh.normals, f"{key}.path", path)
        v, n, f = transform_mesh(mesh.vertices, mesh.normals, mesh.faces, matrix)
        _check_mesh(r, v, n, f"{key}.transform", path, placed=True)
        vertices.append(v)
        normals.append(n)
        faces.append(np.asarray(f, np.int64) + n_vertices)
        face_material.append(np.asarray([k for _, k in mapping], np.int64)[local])
        objects.append(SceneObject(name, full, tuple(float(x) for x in matrix.reshape(-1)),
                                   (n_faces, n_faces + len(f)), mapping))
        n_vertices, n_faces = n_vertices + len(v), n_faces + len(f)
    if n_vertices > np.iinfo(np.int32).max:
        r.fail("meshes", f"{n_vertices} vertices in all, more than int32 face indices can address")
    return _Geometry(np.concatenate(vertices), np.concatenate(faces), np.concatenate(normals),
                     np.concatenate(face_material), tuple(stack.names), stack.fronts, stack.backs,
                     tuple(stack.illum), tuple(objects))


def _obj_mesh(path: str, one_material: bool):
    """(the OBJ's mesh, its `ObjGroups` or None): one material for all faces when the scene
    gives it (the file's usemtl groups are not read), else the file's groups (None when it
    has none). Raises MeshError."""
    if one_material:
        return load_obj(path), None
    groups = load_obj_groups(path)
    return groups.mesh, groups if groups.names else None


def _group_materials(r: _Reader, groups, overrides, obj: str, key: str = "materials",
                     path_key: str = "mesh.path") -> list[tuple]:
    """(name, front, back, illum) of each of an OBJ's material groups: glMaterial values
    from its .mtl files, fields overridden by the scene's `materials` (at `key`; a
    material there may give front and back, each over the .mtl's values); a group neither
    defines gets glMaterial's defaults, with a `SceneWarning` (as does a missing .mtl file
    or what `read_mtl` warns about). The faces before any `usemtl` are the material
    "default". `illum`: the .mtl's illumination model, or None."""
    from ._mtl import MaterialFileError, read_mtl

    overrides = r.table(overrides if overrides is not None else {}, key, None)
    library, illum, missing = {}, {}, []
    for line, lib in groups.mtllibs:
        if not r.allow_outside and not _inside(lib, os.path.dirname(os.path.abspath(obj))):
            r.fail(path_key, f"{obj}:{line}: mtllib names a file outside the mesh's folder; material "
                             "libraries are read from the mesh's folder and below (to read others: "
                             "load_scene(..., allow_outside=True), jaxphong --allow-outside-files)")
        kind = _file_kind(lib)
        if kind != "file":
            if kind != "missing":
                warnings.warn(f"{obj}:{line}: mtllib {lib}: {kind}, not a material library; not read",
                              SceneWarning, stacklevel=4)
            missing.append((line, lib, kind))
            continue
        try:
            materials, notes = read_mtl(lib)
        except MaterialFileError as e:
            r.fail(path_key, str(e))
        for note in notes:
            warnings.warn(note, SceneWarning, stacklevel=4)
        for m in materials:
            library.setdefault(m.name, m.values)
            illum.setdefault(m.name, m.illum)
    names = tuple(n if n else _free_name("default", groups.names) for n in groups.names)
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        r.fail(f"{key}.{unknown[0]}", f"no such material in the mesh (its materials: {', '.join(names)})")
    out = []
    for name, group_name, line in zip(names, groups.names, groups.lines):
        base = library.get(group_name)
        if base is None and group_name and name not in overrides:
            where = ", ".join(lib for _, lib in groups.mtllibs) or "no mtllib"
            why = "its .mtl file is missing or not read" if missing else f"not defined in {where}"
            warnings.warn(f"{obj}:{line}: usemtl {group_name}: {why}; drawn with the default material",
                          SceneWarning, stacklevel=4)
        front, back = r.sides(overrides.get(name, {}), f"{key}.{name}", base or MATERIAL_DEFAULTS)
        out.append((name, front, back, illum.get(group_name)))
    for line, lib, kind in missing:
        if kind == "missing" and any(library.get(g) is None and n not in overrides for g, n in zip(groups.names, names) if g):
            warnings.warn(f"{lib}: material library not found (named by mtllib on line {line})",
                          SceneWarning, stacklevel=4)
    return out


def _inside(path: str, folder: str) -> bool:
    """Whether `path` is in `folder` or below it, links followed."""
    real, base = os.path.realpath(path), os.path.realpath(folder)
    return real == base or real.startswith(base.rstrip(os.sep) + os.sep)


def _file_kind(path: str) -> str:
    """"file" for a plain file, "missing", or what else is there ("a directory", ...)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "missing"
    except (OSError, ValueError) as e:
        return f"cannot be opened ({getattr(e, 'strerror', None) or e})"
    if stat.S_ISREG(st.st_mode):
        return "file"
    if stat.S_ISDIR(st.st_mode):
        return "a directory"
    return "a device or pipe, not a plain file"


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
    Keyword arguments are `scene_from_dict`'s (`allow_outside`, `dtype`, `mesh`).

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


def _material_entry(scene: Scene, i: int | None) -> dict:
    """Material `i` of a stacked scene (None: the one material) as a scene file writes it:
    its glMaterial keys, or {"front": ..., "back": ...} with a back material."""
    pick = (lambda m: m) if i is None else (lambda m: {k: v[i] for k, v in m.items()})
    front = pick(material_to_dict(scene.material))
    if scene.back_material is None:
        return front
    return {"front": front, "back": pick(material_to_dict(scene.back_material))}


def _objects_to_list(scene: Scene, relative_to: str | None) -> list:
    """The `meshes` of a scene read from one: each object's name, path, transform (as its
    4x4 matrix) and the current values of its materials (under the names its file gives,
    so that reading it back stacks and names them as before)."""
    out = []
    for o in scene.origin.objects:
        path = o.path if relative_to is None else os.path.relpath(o.path, relative_to)
        entry = {"name": o.name, "path": path,
                 "transform": np.asarray(o.transform, np.float64).reshape(4, 4).tolist()}
        if len(o.materials) == 1 and o.materials[0][0] is None:
            entry["material"] = _material_entry(scene, o.materials[0][1])
        else:
            entry["materials"] = {local: _material_entry(scene, k) for local, k in o.materials}
        out.append(entry)
    return out


def scene_to_dict(scene: Scene, mesh_path: str | None = None, *, relative_to: str | None = None) -> dict:
    """The scene-file form of `scene` (every key written out); `load_scene` reads it back.

    Args:
        mesh_path: the `mesh` path to write (default: `scene.mesh_path`), for a scene of
            one mesh.
        relative_to: for a scene of several objects (a scene file's `meshes`, kept in
            `scene.origin`): the folder their paths are written relative to (`save_scene`
            gives the saved file's); default full paths. Each transform is written as its
            4x4 matrix, each object's materials with their current values.
    """
    lights = [{k: _tolist(getattr(scene.lights, k)[i]) for k in LIGHT_DEFAULTS}
              for i in range(scene.lights.count)]
    cam = scene.camera
    out = {
        "image": {"width": scene.width, "height": scene.height},
        "background": _tolist(scene.background),
        "camera": {k: _tolist(getattr(cam, k)) for k in CAMERA_DEFAULTS},
    }
    if scene.origin is not None and scene.origin.objects:
        out["meshes"] = _objects_to_list(scene, relative_to)
    else:
        out["mesh"] = {"path": mesh_path or scene.mesh_path}
    out.update({
        "shading": scene.shading,
        "specular_model": scene.specular_model,
        "light_model": {"ambient": _tolist(scene.light_model.ambient),
                        "local_viewer": scene.light_model.local_viewer,
                        "two_side": scene.light_model.two_side},
        "lights": lights,
    })
    if "meshes" in out:
        return out
    if scene.material_names is None:
        out["material"] = _material_entry(scene, None)
    else:
        out["materials"] = {n: _material_entry(scene, i) for i, n in enumerate(scene.material_names)}
    return out


def save_scene(scene: Scene, path: str | os.PathLike, mesh_path: str | None = None) -> None:
    """Write `scene` as a JSON scene file, atomically (a temporary file, then a rename).
    The objects of a scene of several (`meshes`) are named by paths relative to the
    written file's folder, as `load_scene` takes them."""
    from ._io import atomic_write_text
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    atomic_write_text(path, json.dumps(scene_to_dict(scene, mesh_path, relative_to=folder), indent=2) + "\n")
