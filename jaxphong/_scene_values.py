"""A scene file's values checked (every key but the mesh's), in NumPy and Python only:
`jaxphong._scene_file` builds the `Scene` from what this reads, and the command line runs
it before JAX is loaded. The limits are `jaxphong._limits`; the mesh and material keys
`jaxphong._scene_meshes`, with the `_Reader` defined here."""

from __future__ import annotations

import json
import math
import os

import numpy as np

from ._errors import SceneError
from ._limits import (_MAX_JSON_DEPTH, CAMERA_DEFAULTS, COLOUR_LIMIT, COORDINATE_LIMIT, FOVY_LIMITS, IMAGE_DEFAULTS,
                      LIGHT_DEFAULTS, LIGHT_MODEL_DEFAULTS, MATERIAL_DEFAULTS, MAX_IMAGE_SIDE, MAX_SHININESS,
                      MIN_NEAR_FAR_RATIO, MIN_TRANSFORM_RATIO, NEAR_LIMITS, SHADINGS, SPECULAR_MODELS, UP_MIN_SINE)
from ._model_matrix import model_matrix

# ----------------------------------------------------------------------------- reading

_KEYS = {
    "top": {"image", "background", "camera", "mesh", "meshes", "shading", "specular_model", "materials",
            "light_model", "lights", "material"},
    "image": {"width", "height"},
    "camera": {"eye", "target", "up", "fovy_deg", "near", "far"},
    "mesh": {"path", "vertex_colors"},
    "object": {"path", "name", "transform", "material", "materials", "vertex_colors"},
    "transform": {"translate", "rotate_deg", "scale"},
    "light_model": {"ambient", "local_viewer", "two_side"},
    "light": {"ambient", "diffuse", "specular", "position", "spot_direction", "spot_exponent",
              "spot_cutoff", "constant_attenuation", "linear_attenuation",
              "quadratic_attenuation"},
    "material": {"ambient", "diffuse", "specular", "emission", "shininess", "diffuse_map"},
    "diffuse_map": {"path", "wrap"},
}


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
    def __init__(self, source: str, dtype, allow_outside: bool = False, base_dir: str = "."):
        self.source = source
        self.base_dir = base_dir  # the scene file's folder: a diffuse_map's path is taken from it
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
        if m.get("diffuse_map") is not None:
            out["diffuse_map"] = self.diffuse_map(m["diffuse_map"], f"{key}.diffuse_map")
        return out

    def diffuse_map(self, value, key: str):
        """A material's `diffuse_map`: "file.png" or {"path": ..., "wrap": "repeat" |
        "clamp"}, the path taken from the scene file's folder (and, unless allow_outside,
        in it or below), as (path, wrap, where) for `_scene_meshes._texture`. A value
        already read (from an .mtl's map_Kd, a tuple) is kept."""
        if isinstance(value, tuple):
            return value
        spec = self.table(value, key, "diffuse_map") if isinstance(value, dict) else {"path": value}
        path, wrap = spec.get("path"), spec.get("wrap", "repeat")
        if not isinstance(path, str) or not path:
            self.fail(f"{key}" + (".path" if isinstance(value, dict) else ""),
                      f"expected the path of an image file (PNG or JPEG), or null for none, got {_show(path)}")
        wrap = self.choice(wrap, f"{key}.wrap", ("repeat", "clamp"))
        full = os.path.abspath(path if os.path.isabs(path) else os.path.join(self.base_dir, path))
        real, base = os.path.realpath(full), os.path.realpath(self.base_dir)
        if not self.allow_outside and not (real == base or real.startswith(base.rstrip(os.sep) + os.sep)):
            self.fail(key, f"{path}: names a file outside the scene file's folder; texture maps are read from "
                           "its folder and below (to read others: load_scene(..., allow_outside=True), "
                           "jaxphong --allow-outside-files)")
        return (full, wrap, f"{self.source}: {key}: ")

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


def scene_values(data, *, source: str = "<scene>", base_dir: str = ".", dtype="float32",
                 allow_outside: bool = False) -> tuple:
    """What of a parsed scene file can be checked without its meshes: every key and value
    but the OBJ and MTL files that `mesh` / `meshes` name and the by-name `materials`
    (which the files' groups decide), in NumPy and Python, no JAX: `scene_from_dict`
    reads them here, and the command line before JAX loads.

    Returns:
        (the `_Reader` that reads the rest, the top-level object, {"width", "height",
        "background", "camera", "shading", "specular_model", "light_model": (ambient,
        local_viewer, two_side), "lights": one dict a light, and "mesh" (`mesh_entry`) or
        "objects" (`object_entries`)}), values as Python numbers and NumPy arrays.

    Raises:
        SceneError: naming `source`, the key and the problem (the limits: `jaxphong._limits`).
    """
    r = _Reader(source, np.dtype(dtype), allow_outside, base_dir)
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
    light_model = (r.colour(lm["ambient"], "light_model.ambient"), r.flag(lm["local_viewer"], "light_model.local_viewer"),
                   r.flag(lm["two_side"], "light_model.two_side"))
    lights_in = top.get("lights", [{}])
    if not isinstance(lights_in, list) or not lights_in:
        r.fail("lights", f"expected a non-empty list of lights, got {_show(lights_in)}")
    lights = [r.light(l, f"lights[{i}]") for i, l in enumerate(lights_in)]
    if "meshes" in top:
        for other in ("material", "materials"):
            if other in top:
                r.fail(other, f"with meshes, each object has its own: give meshes[i].{other}")
        entries = {"objects": object_entries(r, top["meshes"])}
    else:
        entries = {"mesh": mesh_entry(r, top)}
    return r, top, {**entries, "width": width, "height": height, "background": background, "camera": camera,
                    "shading": shading, "specular_model": specular_model, "light_model": light_model,
                    "lights": lights}


def default_dtype() -> str:
    """The float type a scene's values are checked for before JAX loads: JAX's default
    (float64 where JAX_ENABLE_X64 turns it on, else float32); in a process that has loaded
    JAX already, its setting."""
    import sys

    jax = sys.modules.get("jax")
    if jax is not None and hasattr(jax, "config"):
        return "float64" if jax.config.read("jax_enable_x64") else "float32"
    return "float64" if os.environ.get("JAX_ENABLE_X64", "").lower() in ("1", "true", "yes", "on") else "float32"


def mesh_entry(r: _Reader, top: dict) -> dict:
    """The `mesh` key and the one `material` beside it: {"front", "back" (glMaterial
    values, `_Reader.sides`), "path": the OBJ path as written, "one": whether `material`
    is given (one for all faces: the file's groups are not read)}."""
    front, back = r.sides(top.get("material", {}), "material")
    mesh_path = r.path(r.table(top["mesh"], "mesh", "mesh"), "mesh")
    if top.get("materials") is not None and "material" in top:
        r.fail("materials", "give either material (one for all faces) or materials (by name), not both")
    return {"front": front, "back": back, "path": mesh_path, "one": "material" in top}


def object_entries(r: _Reader, entries) -> dict:
    """The `meshes` key's objects: {"specs": their objects, "names", "matrices": (4, 4)
    model matrices, "sides": each one's (front, back) `material`, None where it gives
    none}."""
    if not isinstance(entries, list) or not entries:
        r.fail("meshes", f"expected a non-empty list of objects ({{\"path\": \"file.obj\", ...}}), got {_show(entries)}")
    specs = [r.table(e, f"meshes[{i}]", "object", label=f"meshes[{i}]") for i, e in enumerate(entries)]
    names = _object_names(r, specs)
    matrices, sides = [], []
    for i, spec in enumerate(specs):
        key = f"meshes[{i}]"
        matrices.append(r.transform(spec["transform"], f"{key}.transform") if "transform" in spec else np.eye(4))
        if "material" in spec and "materials" in spec:
            r.fail(f"{key}.materials", "give either material (one for all its faces) or materials (by name), not both")
        sides.append(r.sides(spec["material"], f"{key}.material") if "material" in spec else None)
    return {"specs": specs, "names": names, "matrices": matrices, "sides": sides}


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
