"""The `.mtl` libraries an OBJ file names, read for a scene (`read_libraries`), with no
JAX: the command line reads them before JAX is loaded too. Which materials its groups get
from them is `jaxphong._scene_meshes`."""

from __future__ import annotations

import os
import stat
import warnings

from ._errors import SceneWarning
from ._mtl import MaterialFileError, read_mtl


def read_libraries(r, mtllibs, obj: str, path_key: str) -> tuple[dict, dict, list]:
    """(glMaterial values by material name, illum by name, the libraries not read as
    (line, path, why)) of an OBJ's `mtllibs` ((line, path) each); SceneError (by `r`, a
    `_scene_values._Reader`, at `path_key`) for a library outside the mesh's folder
    (unless `r.allow_outside`) or one that does not parse, a `SceneWarning` for what is
    not a file and what `read_mtl` warns about."""
    library, illum, missing = {}, {}, []
    for line, lib in mtllibs:
        if not r.allow_outside and not _inside(lib, os.path.dirname(os.path.abspath(obj))):
            r.fail(path_key, f"{obj}:{line}: mtllib names a file outside the mesh's folder; material "
                             "libraries are read from the mesh's folder and below (to read others: "
                             "load_scene(..., allow_outside=True), jaxphong --allow-outside-files)")
        kind = _file_kind(lib)
        if kind != "file":
            if kind != "missing":
                warnings.warn(f"{obj}:{line}: mtllib {lib}: {kind}, not a material library; not read",
                              SceneWarning, stacklevel=6)
            missing.append((line, lib, kind))
            continue
        try:
            materials, notes = read_mtl(lib)
        except MaterialFileError as e:
            r.fail(path_key, str(e))
        for note in notes:
            warnings.warn(note, SceneWarning, stacklevel=6)
        for m in materials:
            values = m.values
            if m.diffuse_map is not None:
                if not r.allow_outside and not _inside(m.diffuse_map, os.path.dirname(os.path.abspath(obj))):
                    r.fail(path_key, f"{lib}:{m.diffuse_map_line}: map_Kd names a file outside the mesh's folder; "
                                     "texture maps are read from the mesh's folder and below (to read others: "
                                     "load_scene(..., allow_outside=True), jaxphong --allow-outside-files)")
                values = {**values, "diffuse_map": (m.diffuse_map, m.diffuse_map_wrap,
                                                    f"{lib}:{m.diffuse_map_line}: ")}
            library.setdefault(m.name, values)
            illum.setdefault(m.name, m.illum)
    return library, illum, missing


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
