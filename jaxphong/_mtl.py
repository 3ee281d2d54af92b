"""Wavefront .mtl material libraries, read as OpenGL glMaterial values and written back.

The mapping is what OpenGL draws when glMaterial is set between a mesh's material groups:

    Ka -> ambient,  Kd -> diffuse (alpha: d, or 1 - Tr),  Ks -> specular,
    Ke -> emission, Ns -> shininess (clamped to OpenGL's [0, 128], with a warning)

A key the file omits takes glMaterial's default (ambient 0.2, diffuse 0.8, specular 0,
emission 0, shininess 0; alpha 1). `illum 1` is "no highlight": specular 0. `illum 0` is
"colour, no lighting": emission = Kd, ambient = diffuse = specular = 0. `illum 2` is
Phong's model as written; any other `illum` (reflection, refraction, ray tracing) is drawn
as 2, with a warning. `map_Kd` is the material's texture (`MtlMaterial.diffuse_map`,
drawn with GL_MODULATE; `-clamp on` is GL_CLAMP_TO_EDGE, else GL_REPEAT; its other
options are ignored with a warning). Other maps (`map_Ks`, `bump`, ...) are ignored with
a warning.
Ni (optical density), Tf (transmission filter) and sharpness have no OpenGL counterpart
and are ignored without one.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from ._errors import MeshError
from ._limits import MATERIAL_DEFAULTS, MAX_SHININESS  # (no JAX: scenes' .mtl files are read before it loads)

GL_DEFAULTS = MATERIAL_DEFAULTS  # glMaterial's, as scene files default to
_COLOURS = {"Ka": "ambient", "Kd": "diffuse", "Ks": "specular", "Ke": "emission"}
_SILENT = {"Ni", "Tf", "sharpness"}  # no OpenGL fixed-function counterpart
_MAPS = {"bump", "disp", "decal", "refl", "norm"}  # and every map_* key
_PBR = {"Pr", "Pm", "Ps", "Pc", "Pcr", "aniso", "anisor"}


class MaterialFileError(MeshError):
    """A .mtl file that cannot be used: unreadable, or a malformed line (file, line, key)."""


@dataclasses.dataclass
class MtlMaterial:
    """One `newmtl` entry as glMaterial values.

    Fields:
        name: the material's name.
        values: glMaterial keys -> values: "ambient", "diffuse", "specular", "emission"
            (4 floats, RGBA) and "shininess" (float in [0, 128]).
        illum: the file's illumination model, or None when it gives none.
        line: the line of its `newmtl` (for messages).
        diffuse_map: the image file its `map_Kd` names, resolved against the .mtl's
            folder, or None. The file is read by whoever uses the material.
        diffuse_map_wrap: "clamp" (`-clamp on`) or "repeat".
        diffuse_map_line: the line of its `map_Kd` (for messages), 0 without one.
    """

    name: str
    values: dict
    illum: int | None = None
    line: int = 0
    diffuse_map: str | None = None
    diffuse_map_wrap: str = "repeat"
    diffuse_map_line: int = 0


def _known(key: str) -> bool:
    """Whether `key` is a statement of .mtl files (and so safe to quote in a message)."""
    return (key in _COLOURS or key in ("Ns", "d", "Tr", "illum") or key in _MAPS or key.startswith("map_")
            or key in _PBR or key in _SILENT)


def _fail(path, line, key, problem):
    raise MaterialFileError(f"{path}:{line}: {key}: {problem}")


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _numbers(path, line, key, words, counts):
    if words and words[0] in ("spectral", "xyz"):
        _fail(path, line, key, f"{words[0]} colours are not supported (give r g b)")
    if len(words) not in counts:
        want = " or ".join(str(c) for c in counts)
        _fail(path, line, key, f"expected {want} number(s), got {len(words)}: {' '.join(words)[:60]!r}")
    try:
        values = [float(w) for w in words]
    except ValueError:
        _fail(path, line, key, f"not a number in {' '.join(words)[:60]!r}")
    if not all(math.isfinite(v) for v in values):
        _fail(path, line, key, f"values that are not finite: {' '.join(words)[:60]!r}")
    if any(abs(v) > _FLOAT32_MAX for v in values):
        _fail(path, line, key, "a value past float32's range")
    return values


# Options of a map statement and how many numbers or words follow each (-o, -s, -t take
# one to three numbers).
_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
                "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1}


def _is_number(word: str) -> bool:
    try:
        float(word)
        return True
    except ValueError:
        return False


def _diffuse_map(path, line, material, words, warnings) -> None:
    """Read `map_Kd [options] file` into `material` (see `MtlMaterial.diffuse_map`)."""
    wrap, ignored, i = "repeat", [], 0
    while i < len(words) and words[i] in _MAP_OPTIONS:
        option, take = words[i], _MAP_OPTIONS[words[i]]
        args = words[i + 1:i + 1 + take]
        if option in ("-o", "-s", "-t"):
            n = 0
            while n < len(args) and _is_number(args[n]):
                n += 1
            args = args[:max(n, 1)]
        if len(args) < 1 or i + 1 + len(args) > len(words):
            _fail(path, line, "map_Kd", f"option {option} without its value")
        if option == "-clamp":
            if args[0] not in ("on", "off"):
                _fail(path, line, "map_Kd", "-clamp takes on or off")
            wrap = "clamp" if args[0] == "on" else "repeat"
        else:
            ignored.append(option)
        i += 1 + len(args)
    if i >= len(words):
        _fail(path, line, "map_Kd", "no image file named")
    name = " ".join(words[i:])  # a name with spaces is read whole
    if ignored:
        warnings.append(f"{path}:{line}: map_Kd of material {material.name}: options "
                        f"{' '.join(sorted(set(ignored)))} are ignored (OpenGL's texture is drawn as it is)")
    material.diffuse_map = os.path.join(os.path.dirname(os.path.abspath(path)), name)
    material.diffuse_map_wrap, material.diffuse_map_line = wrap, line


def read_mtl(path: str | os.PathLike) -> tuple[list[MtlMaterial], list[str]]:
    """Read a .mtl file.

    Returns:
        (materials in file order, warnings: one line each, naming file, line and key).

    Raises:
        MaterialFileError: naming the file (and line and key): unreadable, a key before any
            `newmtl`, a malformed value, a negative colour, d or Tr outside [0, 1].
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as e:
        raise MaterialFileError(f"{path}: cannot read material library ({e.strerror or e})") from None
    text = raw.decode("utf-8", errors="surrogateescape").lstrip("\ufeff")
    materials: list[MtlMaterial] = []
    warnings: list[str] = []
    current: MtlMaterial | None = None
    alpha: dict = {}
    ignored_maps: set = set()
    for number, line in enumerate(text.replace("\r\n", "\n").replace("\r", "\n").split("\n"), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        key, *words = line.split()
        if key == "newmtl":
            if not words:
                _fail(path, number, key, "a material needs a name")
            name = " ".join(words)
            if any(m.name == name for m in materials):
                warnings.append(f"{path}:{number}: newmtl {name}: defined again; the later definition is used")
                materials = [m for m in materials if m.name != name]
            current = MtlMaterial(name, {k: list(v) if isinstance(v, list) else v for k, v in GL_DEFAULTS.items()},
                                  line=number)
            materials.append(current)
            continue
        if current is None:
            if not _known(key):  # not yet seen to be a material library: none of it is quoted
                raise MaterialFileError(f"{path}:{number}: not a material library (a .mtl file starts its "
                                        "materials with newmtl)")
            _fail(path, number, key, "comes before any newmtl")
        if key in _COLOURS:
            values = _numbers(path, number, key, words, (1, 3))
            if len(values) == 1:  # "Kd 0.5": the spec's grey
                values = values * 3
            if min(values) < 0:
                _fail(path, number, key, f"a negative colour {values}")
            current.values[_COLOURS[key]] = values + [current.values[_COLOURS[key]][3]]
        elif key == "Ns":
            (s,) = _numbers(path, number, key, words, (1,))
            if s < 0 or s > MAX_SHININESS:
                clamped = min(max(s, 0.0), MAX_SHININESS)
                warnings.append(f"{path}:{number}: Ns {s:g} of material {current.name} is outside OpenGL's "
                                f"[0, 128]; drawn as {clamped:g}")
                s = clamped
            current.values["shininess"] = s
        elif key in ("d", "Tr"):
            if words and words[0] == "-halo":
                words = words[1:]
            (v,) = _numbers(path, number, key, words, (1,))
            if not 0 <= v <= 1:
                _fail(path, number, key, f"{v:g} is not in [0, 1]")
            alpha[current.name] = v if key == "d" else 1.0 - v
        elif key == "illum":
            (v,) = _numbers(path, number, key, words, (1,))
            if v != int(v) or not 0 <= v <= 10:
                _fail(path, number, key, f"{v:g} is not an illumination model 0..10")
            current.illum = int(v)
            if current.illum > 2:
                warnings.append(f"{path}:{number}: illum {current.illum} of material {current.name}: "
                                "reflection and refraction are not OpenGL's; drawn as illum 2")
        elif key == "map_Kd":
            _diffuse_map(path, number, current, words, warnings)
        elif key in _MAPS or key.startswith("map_"):
            if (current.name, key) not in ignored_maps:
                ignored_maps.add((current.name, key))
                warnings.append(f"{path}:{number}: {key} of material {current.name}: texture maps are "
                                "ignored (the material's constant colours are drawn)")
        elif key in _PBR:
            warnings.append(f"{path}:{number}: {key} of material {current.name}: a physically based "
                            "extension, ignored")
        elif key not in _SILENT:
            warnings.append(f"{path}:{number}: unknown key {key[:40]!r} in material {current.name}, ignored")
    for m in materials:
        if m.name in alpha:
            m.values["diffuse"][3] = alpha[m.name]
        if m.illum == 1:
            m.values["specular"] = [0.0, 0.0, 0.0, m.values["specular"][3]]
        elif m.illum == 0:
            kd = m.values["diffuse"]
            m.values["emission"] = kd[:3] + [1.0]
            m.values["ambient"] = [0.0, 0.0, 0.0, 1.0]
            m.values["diffuse"] = [0.0, 0.0, 0.0, kd[3]]
            m.values["specular"] = [0.0, 0.0, 0.0, 1.0]
    return materials, warnings


def mtl_text(materials, illum=None, header: str = "written by jaxphong", maps=None) -> str:
    """A .mtl file of `materials`: name -> glMaterial values (a dict as `MtlMaterial.values`),
    in the given order, each with Ka Kd Ks Ke Ns d and illum.

    `illum`: name -> the model read (`MtlMaterial.illum`, or `scene_materials`'s). A model
    above 2 (reflection, refraction, ray tracing: drawn as 2) is written as read, so that
    a file written back keeps it; 0 and 1, already folded into the values, and a missing
    one are written as 1 where the specular colour is black, else 2. `d` is the diffuse
    alpha (a file's `Tr` is written as its `d`).

    `maps`: name -> (image file name, wrap) of the materials that have a texture map,
    written as `map_Kd` (with `-clamp on` for "clamp").

    Reading the text back with `read_mtl` gives the same values (to 9 significant digits)."""
    illum, maps = illum or {}, maps or {}
    out = [f"# {header}"]
    for name, m in materials.items():
        get = lambda k: np.asarray(m[k], np.float64)
        rgb = lambda k: " ".join(f"{float(x):.9g}" for x in get(k)[:3])
        model = illum.get(name)
        if model is None or model < 2:
            # 0 and 1 were read into the values (emission = Kd, specular 0); written as
            # 1 or 2 by the specular colour, the values read back unchanged.
            model = 1 if not np.any(get("specular")[:3]) else 2
        out += ["", f"newmtl {name}", f"Ka {rgb('ambient')}", f"Kd {rgb('diffuse')}", f"Ks {rgb('specular')}",
                f"Ke {rgb('emission')}", f"Ns {float(get('shininess')):.9g}", f"d {float(get('diffuse')[3]):.9g}",
                f"illum {model}"]
        if name in maps:
            file, wrap = maps[name]
            out.append(f"map_Kd {'-clamp on ' if wrap == 'clamp' else ''}{file}")
    return "\n".join(out) + "\n"


def scene_materials(scene, name: str = "material") -> tuple[dict, dict]:
    """A scene's materials for `mtl_text`: (name -> glMaterial values, name -> the
    illumination model its .mtl gave, where it gave one). A scene of several materials
    names each by `Scene.material_names`; a scene of one writes it as `name`. Front
    materials only: an .mtl has one side."""
    fields = {f: np.asarray(getattr(scene.material, f)) for f in GL_DEFAULTS}
    if scene.material_names is None:
        return {name: fields}, {}
    materials = {n: {f: v[i] for f, v in fields.items()} for i, n in enumerate(scene.material_names)}
    illum = scene.origin.illum if scene.origin is not None else ()
    return materials, {n: m for n, m in zip(scene.material_names, illum) if m is not None}
