"""Free-parameter names resolved against a scene (`resolve_names`: which lights and
materials it has), with no JAX: `fitting.resolve` makes its `Param`s with it, and the
command line checks --free against the scene files before JAX is loaded."""

from __future__ import annotations

from typing import NamedTuple

from ._names import LIGHT_FIELDS as _LIGHT_FIELDS
from ._names import LIGHT_NAME as _LIGHT_RE
from ._names import MATERIAL_FIELDS as _MATERIAL_FIELDS
from ._names import SHORTHANDS, ParameterError, check_names

_KIND = {"colour": ("softplus", slice(0, 3)), "shininess": ("logit128", ()), "attenuation": ("softplus", ()),
         "exponent": ("softplus", ()), "position": ("identity", slice(0, 3)),
         "direction": ("identity", slice(0, 3)), "map": ("logit1", ())}


class Named(NamedTuple):
    """A parameter as `resolve_names` finds it (`fitting.Param`'s fields but `target`)."""

    name: str
    owner: str
    field: str
    row: int | None
    index: tuple | slice
    transform: str


def resolve_names(names, scene, make=Named) -> list:
    """Turn user-facing names (with shorthands) into parameters of `scene`, each
    `make(name, owner, field, row, index, transform)` (`fitting.Param`'s fields but
    `target`). `scene` is read for `lights.count`, `lights.position`, `lights.spot_cutoff`,
    `material_names`, `back_material` (None or not) and `mesh.vertex_colors` (the same):
    a `jaxphong.Scene`, or the outline of one that the command line reads without JAX.

    Raises:
        ParameterError: naming the unknown name, or the part the scene lacks.
    """
    names = check_names(names)  # the spelling (`fitting._names`); here, what the scene has
    params: list = []
    for raw in names:
        name = SHORTHANDS.get(raw, raw)
        if name == "attenuation":
            positional = [i for i in range(scene.lights.count) if float(scene.lights.position[i, 3]) != 0]
            if not positional:
                raise ParameterError("attenuation: the scene has no positional light (w != 0)")
            for i in positional:
                for f in ("linear_attenuation", "quadratic_attenuation"):
                    params.append(_light_param(make, f"lights[{i}].{f}", i, f, scene))
            continue
        m = _LIGHT_RE.match(name)
        if m:
            i = int(m.group(1))  # "lights[00]" is lights[0]: one name for one parameter
            params.append(_light_param(make, f"lights[{i}].{m.group(2)}", i, m.group(2), scene))
            continue
        if name.startswith("materials."):
            params.append(_named_material_param(make, raw, name, scene))
            continue
        parts = name.split(".")
        names = getattr(scene, "material_names", None)
        if parts[0] == "material" and names is not None and len(parts) == 2 and parts[1] in _MATERIAL_FIELDS:
            # One name for every material's own value, each fitted separately.
            transform, index = _KIND[_MATERIAL_FIELDS[parts[1]]]
            params += [make(f"materials.{n}.{parts[1]}", "material", parts[1], i, index, transform)
                       for i, n in enumerate(names)]
            continue
        if parts[0] == "material" and names is not None:
            raise ParameterError(f"{raw}: the scene has several materials ({', '.join(names)}); name one as "
                                 "materials.NAME.FIELD, or give material.FIELD for each one's own")
        if parts[0] == "material":
            side = "front"
            if len(parts) == 3 and parts[1] in ("front", "back"):
                side, parts = parts[1], [parts[0], parts[2]]
            if len(parts) != 2 or parts[1] not in _MATERIAL_FIELDS:
                raise ParameterError(f"{raw}: unknown parameter (material fields: {sorted(_MATERIAL_FIELDS)})")
            if side == "back" and scene.back_material is None:
                raise ParameterError(f"{raw}: the scene has no back material (give material.front/back)")
            owner = "back_material" if side == "back" else "material"
            if side == "back" and parts[1] == "diffuse_map":
                raise ParameterError(f"{raw}: a texture map modulates both sides; name it material.diffuse_map")
            transform, index = _KIND[_MATERIAL_FIELDS[parts[1]]]
            params.append(make("material.diffuse_map" if parts[1] == "diffuse_map" else name, owner, parts[1],
                               None, index, transform))
            continue
        if name == "light_model.ambient":
            params.append(make(name, "light_model", "ambient", None, slice(0, 3), "softplus"))
            continue
        if name == "vertex_colors":
            if getattr(getattr(scene, "mesh", None), "vertex_colors", None) is None:
                raise ParameterError("vertex_colors: the scene's mesh has no vertex colours (an OBJ's "
                                     "'v x y z r g b' lines, or the scene's vertex_colors)")
            params.append(make("vertex_colors", "mesh", "vertex_colors", None, (), "logit1"))
            continue
        if name == "exposure":  # one gain a target after the first, made by `fitting.fit` (`exposures`)
            params.append(make("exposure", "exposure", "gain", None, (), "softplus"))
            continue
        raise ParameterError(
            f"{raw}: unknown parameter (expected kd, ks, ka, ke, shininess, attenuation, kd_map, vertex_colors, "
            "material[.front|.back].FIELD, materials.NAME.FIELD, lights[i].FIELD, light_model.ambient "
            "or exposure)")
    # Two spellings of one value ("kd" and "material.front.diffuse", "attenuation" and
    # "lights[0].linear_attenuation") would be two columns of one Jacobian direction.
    seen = {}
    for p in params:
        where = (p.owner, p.field, p.row)
        if where in seen:
            first = seen[where]
            same = "given twice" if first == p.name else f"the same parameter as {first} (given twice)"
            raise ParameterError(f"{p.name}: {same}")
        seen[where] = p.name
    return params


def _named_material_param(make, raw: str, name: str, scene):
    """materials.NAME.FIELD (NAME may hold dots, as Blender's "Material.001" does)."""
    names = getattr(scene, "material_names", None)
    material, _, field = name[len("materials."):].rpartition(".")
    if names is None:
        raise ParameterError(f"{raw}: the scene has one material for all faces; name it material.FIELD")
    if field not in _MATERIAL_FIELDS:
        raise ParameterError(f"{raw}: unknown material field {field!r} (expected one of {sorted(_MATERIAL_FIELDS)})")
    owner = "material"
    if material not in names:
        # materials.NAME.back.FIELD (or .front.FIELD): one side of a material of two.
        base, _, side = material.rpartition(".")
        if side in ("front", "back") and base in names:
            if side == "back" and scene.back_material is None:
                raise ParameterError(f"{raw}: the scene has no back materials (give the material "
                                     "'front' and 'back' in the scene's materials table)")
            owner = "back_material" if side == "back" else "material"
            material = base
    if material not in names:
        raise ParameterError(f"{raw}: no material {material!r} in the scene (its materials: {', '.join(names)})")
    if owner == "back_material" and field == "diffuse_map":
        raise ParameterError(f"{raw}: a texture map modulates both sides; name it materials.{material}.diffuse_map")
    transform, index = _KIND[_MATERIAL_FIELDS[field]]
    label = f"materials.{material}.back.{field}" if owner == "back_material" else f"materials.{material}.{field}"
    return make(label, owner, field, names.index(material), index, transform)


def _light_param(make, name, i, field, scene):
    if i >= scene.lights.count:
        raise ParameterError(f"{name}: the scene has {scene.lights.count} light(s)")
    w = float(scene.lights.position[i, 3])
    if field.endswith("attenuation") and w == 0:
        raise ParameterError(f"{name}: lights[{i}] is directional (w = 0); attenuation does not apply")
    if field in ("spot_direction", "spot_exponent") and float(scene.lights.spot_cutoff[i]) == 180:
        raise ParameterError(f"{name}: lights[{i}] is not a spot light (spot_cutoff 180)")
    transform, index = _KIND[_LIGHT_FIELDS[field]]
    return make(name, "lights", field, i, index, transform)
