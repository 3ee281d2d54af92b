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
