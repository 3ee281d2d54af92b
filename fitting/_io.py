"""Reading targets and masks, writing results (JSON, Wavefront .mtl)."""

from __future__ import annotations

import json
import math
import os

import numpy as np

import jaxphong as jp
from jaxphong import package_versions
from jaxphong.files import atomic_write_text

from ._checks import FitError
from ._pixels import load_mask as load_mask  # (NumPy only: the command line reads masks before JAX)
from ._report import FitResult


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    from ._photo import SRGB
    return SRGB.decode(c)


def load_image(path: str, *, srgb: bool = False) -> np.ndarray:
    """A target image as float64 (H, W, 3|4) linear values in [0, 1]: `fitting.read_target`'s
    image, read with encoding "srgb" if `srgb`, else "auto".

    Raises:
        FitError: naming the file (see `fitting.read_target`).
    """
    from ._photo import read_target

    return read_target(path, "srgb" if srgb else "auto").image


def _json_safe(value):
    """inf (a standard error the images do not bound) as null: JSON has no infinity."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "material"


def _map_entries(scene: jp.Scene) -> list:
    """(material name, Texture or None) of each of the scene's materials."""
    maps = scene.material.diffuse_map
    names = scene.material_names or ("material",)
    maps = list(maps) if isinstance(maps, tuple) else [maps] * len(names)
    return list(zip(names, maps))


def write_maps(path: str, scene: jp.Scene, inputs=()) -> list:
    """The scene's texture maps as 16-bit RGBA PNGs beside `path` (STEM-NAME-diffuse-map.png,
    NAME the material's name), each written atomically; their file names, one per
    material (None where it has no map), as `jaxphong.scene_to_dict` and `mtl_text` name
    them.

    Raises:
        FitError: where a map's file would be one of `inputs` (paths the fit read).
    """
    from jaxphong.files import atomic_write_bytes, png_bytes

    folder = os.path.dirname(os.path.abspath(path))
    stem = os.path.splitext(os.path.basename(path))[0]
    read = {os.path.realpath(p) for p in inputs}
    names = []
    for material, texture in _map_entries(scene):
        if texture is None:
            names.append(None)
            continue
        name = f"{stem}-{_safe(material)}-diffuse-map.png"
        full = os.path.join(folder, name)
        if os.path.realpath(full) in read:
            raise FitError(f"{full}: the fitted map would overwrite an input of the fit; give the output "
                           "another name")
        atomic_write_bytes(full, png_bytes(np.asarray(texture.texels)))
        names.append(name)
    return names


def write_vertex_colors(path: str, scene: jp.Scene, inputs=()) -> str:
    """The scene's mesh (placed, as drawn) with its vertex colours, as a Wavefront OBJ
    beside `path` (STEM-vertex-colors.obj: `v x y z r g b`, `vn`, `vt`, `usemtl` runs of
    its materials' names), written atomically; its file name.

    Raises:
        FitError: where the file would be one of `inputs` (paths the fit read).
    """
    from jaxphong.files import obj_text

    folder = os.path.dirname(os.path.abspath(path))
    name = f"{os.path.splitext(os.path.basename(path))[0]}-vertex-colors.obj"
    full = os.path.join(folder, name)
    if os.path.realpath(full) in {os.path.realpath(p) for p in inputs}:
        raise FitError(f"{full}: the fitted vertex colours would overwrite an input of the fit; give the output "
                       "another name")
    m = scene.mesh
    names = list(scene.material_names or ("material",))
    atomic_write_text(full, obj_text(np.asarray(m.vertices), np.asarray(m.normals), np.asarray(m.faces),
                                     None if m.face_material is None else np.asarray(m.face_material), names,
                                     header="vertex colours fitted by jaxphong",
                                     texcoords=None if m.texcoords is None else np.asarray(m.texcoords),
                                     face_texcoords=None if m.face_texcoords is None else np.asarray(m.face_texcoords),
                                     vertex_colors=np.asarray(m.vertex_colors)))
    return name


def write_outputs(path: str, result: FitResult, inputs=()) -> tuple:
    """The files a fit's RESULT.json at `path` names, written beside it: (the map file
    names, one per material (`write_maps`), the OBJ of fitted vertex colours
    (`write_vertex_colors`) or None)."""
    if not result.scenes:
        return None, None
    maps = write_maps(path, result.scenes[0], inputs)
    mesh = write_vertex_colors(path, result.scenes[0], inputs) if "vertex_colors" in result.maps else None
    return maps, mesh


def _maps_summary(result: FitResult, files=None, mesh_file=None) -> dict:
    """RESULT.json's summary of each free map or vertex colours (`FitResult.maps`)."""
    out = {}
    names = dict(zip([m for m, _ in _map_entries(result.scenes[0])], files or [])) if result.scenes else {}
    for name, m in result.maps.items():
        entry = {k: m[k] for k in ("kind", "size", "undetermined", "well_seen", "stderr_median", "stderr_p95")}
        entry["coverage"] = {"sampled": int(np.sum(np.asarray(m["coverage"]) > 0)),
                             "samples_median": float(np.median(np.asarray(m["coverage"])))}
        if "levels" in m:
            entry["levels"] = m["levels"]
        material = name[len("materials."):].rsplit(".", 1)[0] if name.startswith("materials.") else "material"
        if m["kind"] == "texels" and names.get(material):
            entry["file"] = names[material]
        if m["kind"] == "vertices" and mesh_file:
            entry["file"] = mesh_file
        out[name] = entry
    return out


def result_to_dict(result: FitResult, mesh_dirs=None, inputs=None, map_files=None, mesh_file=None) -> dict:
    """A fit's result as JSON-ready data: the outcome, the values, and what is needed to
    repeat it (free parameters, solver, noise, step limit, versions; `inputs`, e.g. the
    command line and file paths, as the caller gives them).

    Args:
        mesh_dirs: per scene, the directory its relative mesh path is taken from (the
            scene file's); the recorded scenes then name their mesh by its full path, so
            they can be rendered or fitted again from wherever the result is.
        inputs: extra record of the inputs, stored under "inputs".
        map_files: the file names the scenes' texture maps were written to (`write_maps`),
            one per material; the recorded scenes name them, and "maps" summarises each
            free map (its file, coverage, undetermined texels, standard errors).
        mesh_file: the OBJ the fitted vertex colours were written to beside RESULT.json
            (`write_vertex_colors`): the recorded scenes of one mesh name it, and "maps"
            names it as the vertex colours' file. (A scene of several objects keeps
            naming their own files: its fitted colours are in this OBJ alone.)
    """
    scenes = []
    for i, s in enumerate(result.scenes):
        mesh_path = s.mesh_path
        if mesh_dirs is not None and mesh_path and not os.path.isabs(mesh_path):
            mesh_path = os.path.abspath(os.path.join(mesh_dirs[i], mesh_path))
        if mesh_file is not None:
            mesh_path = mesh_file  # beside RESULT.json, whose folder its scenes are read from
        scenes.append(jp.scene_to_dict(s, mesh_path, map_names=map_files) if map_files is not None
                      else jp.scene_to_dict(s, mesh_path))
    return _json_safe({
        "ok": result.ok,
        "status": result.status,
        "message": result.message,
        "steps": result.steps,
        "seconds": result.seconds,
        "compile_seconds": result.compile_seconds,
        "trace_seconds": result.trace_seconds,
        "setup_seconds": result.setup_seconds,
        "report_seconds": result.report_seconds,
        "rmse": result.rmse,
        "initial_rmse": result.initial_rmse,
        "n_residuals": result.n_residuals,
        "params": result.params,
        "stderr": result.stderr,
        "singular_values": result.singular_values,
        "unidentified": result.unidentified,
        "warnings": result.warnings,
        "selection": result.selection,
        "starts": result.starts,
        "starts_agreeing": result.starts_agreeing,
        "best_start": result.best_start,
        "targets_read": result.sources,
        "tone_curve": result.tone_curve,
        "losses": result.losses,
        "maps": _maps_summary(result, map_files, mesh_file),
        "start_status": result.start_status,
        "free": result.free,
        "solver": result.solver,
        "noise": result.noise,
        "max_steps": result.max_steps,
        "versions": package_versions(("jaxphong", "jax", "jaxlib", "equinox", "optimistix", "lineax", "numpy")),
        "inputs": inputs or {},
        "scenes": scenes,
    })


def write_result(path: str, result: FitResult, mesh_dirs=None, inputs=None) -> None:
    """`result_to_dict` as indented JSON, written atomically (strict JSON: no NaN or inf),
    and the files it names beside it (`write_outputs`: maps, an OBJ of fitted vertex
    colours)."""
    files, mesh = write_outputs(path, result)
    text = json.dumps(result_to_dict(result, mesh_dirs, inputs, files, mesh), indent=2, allow_nan=False)
    atomic_write_text(path, text + "\n")


def write_mtl(path: str, scene: jp.Scene, name: str = "fitted", inputs=()) -> None:
    """The scene's materials as a Wavefront .mtl: Ka, Kd, Ks, Ns (shininess), Ke, d
    (diffuse alpha), illum (as the scene's .mtl gave it above 2, else 1 without a specular
    colour and 2 with one). A scene of several materials writes each under its name
    (`Scene.material_names`), fitted or not; a scene of one material writes it as `name`.
    A material's texture map is written beside it as a 16-bit PNG (`write_maps`), named
    by its `map_Kd`; never over one of `inputs`."""
    from jaxphong.files import mtl_text, scene_materials

    materials, illum = scene_materials(scene, name)
    files = write_maps(path, scene, inputs)
    entries = _map_entries(scene)
    maps = {(name if scene.material_names is None else m): (f, t.wrap)
            for (m, t), f in zip(entries, files) if f is not None}
    atomic_write_text(path, mtl_text(materials, illum, header="fitted by jaxphong", maps=maps))
