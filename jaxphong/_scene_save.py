"""Writing a scene file: `scene_to_dict`, `save_scene` (what `jaxphong._scene_file` reads)."""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from ._lights import Material
from ._scene import (CAMERA_DEFAULTS, LIGHT_DEFAULTS, MATERIAL_DEFAULTS, Scene)


def _tolist(x) -> Any:
    return np.asarray(x, dtype=np.float64).tolist()


def material_to_dict(m: Material) -> dict:
    return {k: _tolist(getattr(m, k)) for k in MATERIAL_DEFAULTS}


def diffuse_maps(scene: Scene) -> list:
    """The scene's texture maps, one entry per material (`Texture` or None)."""
    maps = scene.material.diffuse_map
    n = 1 if scene.material_names is None else len(scene.material_names)
    return list(maps) if isinstance(maps, tuple) else [maps] * n


def map_file_names(scene: Scene, stem: str = "") -> list:
    """The file name each material's map is written to by `save_scene` (None where it has
    no map): STEM-NAME-diffuse-map.png, NAME the material's name (made safe for a file)."""
    names = scene.material_names or ("material",)
    safe = lambda n: "".join(c if c.isalnum() or c in "-_." else "_" for c in n) or "material"
    prefix = f"{stem}-" if stem else ""
    return [None if t is None else f"{prefix}{safe(n)}-diffuse-map.png" for n, t in zip(names, diffuse_maps(scene))]


def _material_entry(scene: Scene, i: int | None, map_names=None) -> dict:
    """Material `i` of a stacked scene (None: the one material) as a scene file writes it:
    its glMaterial keys (and its `diffuse_map`, named by `map_names`), or {"front": ...,
    "back": ...} with a back material."""
    pick = (lambda m: m) if i is None else (lambda m: {k: v[i] for k, v in m.items()})
    front = pick(material_to_dict(scene.material))
    names = map_file_names(scene) if map_names is None else map_names
    name = names[0 if i is None else i]
    if name is not None:
        front["diffuse_map"] = {"path": name, "wrap": diffuse_maps(scene)[0 if i is None else i].wrap}
    if scene.back_material is None:
        return front
    return {"front": front, "back": pick(material_to_dict(scene.back_material))}


def _objects_to_list(scene: Scene, relative_to: str | None, map_names=None) -> list:
    """The `meshes` of a scene read from one: each object's name, path, transform (as its
    4x4 matrix) and the current values of its materials (under the names its file gives,
    so that reading it back stacks and names them as before)."""
    out = []
    for o in scene.origin.objects:
        path = o.path if relative_to is None else os.path.relpath(o.path, relative_to)
        entry = {"name": o.name, "path": path,
                 "transform": np.asarray(o.transform, np.float64).reshape(4, 4).tolist()}
        if len(o.materials) == 1 and o.materials[0][0] is None:
            entry["material"] = _material_entry(scene, o.materials[0][1], map_names)
        else:
            entry["materials"] = {local: _material_entry(scene, k, map_names) for local, k in o.materials}
        if scene.mesh.vertex_colors is None:
            entry["vertex_colors"] = False
        out.append(entry)
    return out


def scene_to_dict(scene: Scene, mesh_path: str | None = None, *, relative_to: str | None = None,
                  map_names=None) -> dict:
    """The scene-file form of `scene` (every key written out); `load_scene` reads it back.

    A material's texture is written as `"diffuse_map": {"path": NAME, "wrap": ...}`, NAME
    from `map_names` (one per material, None where it has none; default
    `map_file_names(scene)`): the image files themselves are written by `save_scene`. A
    mesh without vertex colours is written with `"vertex_colors": false` (its OBJ file may
    have them).

    Args:
        mesh_path: the `mesh` path to write (default: `scene.mesh_path`), for a scene of
            one mesh.
        relative_to: for a scene of several objects (a scene file's `meshes`, kept in
            `scene.origin`): the folder their paths are written relative to (`save_scene`
            gives the saved file's); default full paths. Each transform is written as its
            4x4 matrix, each object's materials with their current values.
    """
    # (Indexed on the host: indexing a JAX array runs a program of its own per index.)
    lights = [{k: _tolist(np.asarray(getattr(scene.lights, k))[i]) for k in LIGHT_DEFAULTS}
              for i in range(scene.lights.count)]
    cam = scene.camera
    out = {
        "image": {"width": scene.width, "height": scene.height},
        "background": _tolist(scene.background),
        "camera": {k: _tolist(getattr(cam, k)) for k in CAMERA_DEFAULTS},
    }
    if scene.origin is not None and scene.origin.objects:
        out["meshes"] = _objects_to_list(scene, relative_to, map_names)
    else:
        out["mesh"] = {"path": mesh_path or scene.mesh_path}
        if scene.mesh.vertex_colors is None:
            out["mesh"]["vertex_colors"] = False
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
        out["material"] = _material_entry(scene, None, map_names)
    else:
        out["materials"] = {n: _material_entry(scene, i, map_names) for i, n in enumerate(scene.material_names)}
    return out


def save_scene(scene: Scene, path: str | os.PathLike, mesh_path: str | None = None) -> None:
    """Write `scene` as a JSON scene file, atomically (a temporary file, then a rename).
    The objects of a scene of several (`meshes`) are named by paths relative to the
    written file's folder, as `load_scene` takes them. Each texture map is written beside
    it as a 16-bit RGBA PNG (`map_file_names`), atomically too."""
    from ._io import atomic_write_bytes, atomic_write_text
    from ._texture_file import png_bytes
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    stem = os.path.splitext(os.path.basename(os.fspath(path)))[0]
    names = map_file_names(scene, stem)
    for name, texture in zip(names, diffuse_maps(scene)):  # beside the scene file, 16-bit PNG
        if name is not None:
            atomic_write_bytes(os.path.join(folder, name), png_bytes(texture.texels))
    atomic_write_text(path, json.dumps(scene_to_dict(scene, mesh_path, relative_to=folder, map_names=names),
                                       indent=2) + "\n")
