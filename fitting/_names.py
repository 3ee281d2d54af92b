"""The spelling of free-parameter names and of the solvers, in a module that imports
nothing of JAX (nor NumPy): the command line refuses a misspelt `--free` or `--solver`
before JAX is loaded. Which of the names a scene has (a light, a material) is
`fitting._resolve.resolve_names`' check, once the scene is read."""

from __future__ import annotations

import re

SOLVERS = ("lm", "gauss-newton", "dogleg", "bfgs", "adam")


class ParameterError(ValueError):
    """A free-parameter name that is unknown, or names something the scene does not have."""


# Each field's kind of value (`fitting._params` keeps each kind unconstrained its own way).
MATERIAL_FIELDS = {"ambient": "colour", "diffuse": "colour", "specular": "colour",
                   "emission": "colour", "shininess": "shininess", "diffuse_map": "map"}
LIGHT_FIELDS = {"ambient": "colour", "diffuse": "colour", "specular": "colour",
                "position": "position", "spot_direction": "direction", "spot_exponent": "exponent",
                "constant_attenuation": "attenuation", "linear_attenuation": "attenuation",
                "quadratic_attenuation": "attenuation"}
SHORTHANDS = {"kd": "material.diffuse", "ks": "material.specular", "ka": "material.ambient",
              "ke": "material.emission", "shininess": "material.shininess", "kd_map": "material.diffuse_map"}
# Free values that are arrays of texels or vertices (`fitting._maps` fits them, matrix-free);
# whether a scene has them is `resolve`'s to say.
ARRAY_FIELDS = ("diffuse_map", "vertex_colors")
WHOLE_NAMES = ("attenuation", "light_model.ambient", "exposure", "vertex_colors")

LIGHT_NAME = re.compile(r"^lights\[(\d+)\]\.(\w+)$")


def split_names(names) -> list[str]:
    """The names of a `free` argument ("kd,ks,shininess" or a list of names), stripped.

    Raises:
        ParameterError: on no names at all, or an empty one ("kd,", ",kd", "kd,,ks"):
            a stray comma is a typing slip, not a request to free less.
    """
    if isinstance(names, str):
        given, names = names, [n.strip() for n in names.split(",")]
        if not any(names):
            raise ParameterError(f"no free parameters given ({given!r})")
        if not all(names):
            raise ParameterError(f"{given!r}: an empty parameter name (names are separated by single "
                                 "commas, as in 'kd,ks,shininess')")
        return names
    names = list(names)
    if not names:
        raise ParameterError("no free parameters given ([])")
    for n in names:
        if not isinstance(n, str) or not n.strip():
            raise ParameterError(f"{names!r}: {n!r} is not a parameter name (expected names such as 'kd')")
    return [n.strip() for n in names]


def check_names(names) -> list[str]:
    """`split_names`, each name checked as a name any scene could have (ParameterError
    naming it and what is expected); "auto" passes as it is."""
    if isinstance(names, str) and names.strip() == "auto":
        return ["auto"]
    out = split_names(names)
    for raw in out:
        check_name(raw)
    return out


def check_name(raw: str) -> None:
    """One name's spelling (see `check_names`)."""
    name = SHORTHANDS.get(raw, raw)
    if name in WHOLE_NAMES:
        return
    m = LIGHT_NAME.match(name)
    if m:
        if m.group(2) not in LIGHT_FIELDS:
            raise ParameterError(f"lights[{int(m.group(1))}].{m.group(2)}: unknown light field "
                                 f"(expected one of {sorted(LIGHT_FIELDS)})")
        return
    if name.startswith("materials."):
        material, _, field = name[len("materials."):].rpartition(".")
        if not material:
            raise ParameterError(f"{raw}: expected materials.NAME.FIELD")
        if field not in MATERIAL_FIELDS:
            raise ParameterError(f"{raw}: unknown material field {field!r} (expected one of "
                                 f"{sorted(MATERIAL_FIELDS)})")
        return
    parts = name.split(".")
    if parts[0] == "material":
        if len(parts) == 3 and parts[1] in ("front", "back"):
            parts = [parts[0], parts[2]]
        if len(parts) != 2 or (parts[1] not in MATERIAL_FIELDS):
            raise ParameterError(f"{raw}: unknown parameter (material fields: {sorted(MATERIAL_FIELDS)})")
        return
    raise ParameterError(
        f"{raw}: unknown parameter (expected kd, ks, ka, ke, shininess, attenuation, kd_map, vertex_colors, "
        "material[.front|.back].FIELD, materials.NAME.FIELD, lights[i].FIELD, light_model.ambient "
        "or exposure)")


def check_exposure(n_targets: int) -> None:
    """ParameterError unless there are targets to give `exposure` its gains: one a target
    after the first."""
    if n_targets < 2:
        raise ParameterError("exposure: a gain per target after the first (held at 1); with one target "
                             "there is none to fit (a gain of all targets is the lights' intensity)")
