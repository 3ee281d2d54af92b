"""A scene file's meshes and materials: the `mesh` key (one OBJ file, its `usemtl` groups
and their `.mtl` libraries) and `meshes` (several placed objects), read into host arrays
(`read_geometry`) and their texture maps into texels (`diffuse_maps`), in NumPy only:
`jaxphong._scene_file` makes the `Scene` of them, and the command line reads them
(`check_meshes`) before JAX is loaded."""

from __future__ import annotations

import os
import warnings
from typing import NamedTuple

import numpy as np

from ._errors import MeshError, SceneError, SceneWarning, TextureError
from ._limits import COORDINATE_LIMIT, MATERIAL_DEFAULTS
from ._model_matrix import transform_mesh
from ._obj_arrays import obj_arrays
from ._scene_libraries import read_libraries
from ._scene_origin import SceneObject
from ._scene_values import _interval, _Reader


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
    texcoords: np.ndarray | None = None  # (T, 2)
    face_texcoords: np.ndarray | None = None  # (F, 3)
    vertex_colors: np.ndarray | None = None  # (V, 3) as files give them, or (V, 4)


def diffuse_maps(r: _Reader, fronts, textured: bool, keep: bool = False) -> list:
    """Per front material (glMaterial dicts) its texture map as (key, texels (h, w, 4)
    float64, wrap), or None. A "diffuse_map" (path, wrap, where) is read when the mesh has
    texture coordinates (`textured`), else dropped with a `SceneWarning`; one image file
    used by several materials is read once (one key). SceneError naming the file (and the
    .mtl line or scene key that named it) where it cannot be read; `keep`: see
    `read_texels`."""
    from ._texture_file import read_texels

    read: dict = {}
    maps = []
    for m in fronts:
        spec = m.get("diffuse_map")
        if spec is not None and not textured:
            warnings.warn(f"{spec[2]}map {spec[0]}: the mesh has no texture coordinates (vt at every face "
                          "corner); the map is not used", SceneWarning, stacklevel=4)
            spec = None
        if spec is not None and spec[:2] not in read:
            try:
                read[spec[:2]] = (spec[:2], read_texels(spec[0], spec[2], keep=keep), spec[1])
            except TextureError as e:
                raise SceneError(str(e)) from None
        maps.append(None if spec is None else read[spec[:2]])
    return maps


class Outline(NamedTuple):
    """What a scene file's meshes give a scene beside its arrays, for the checks of names
    that need it (`fitting`'s --free) before JAX loads: `material_names` (None: one
    material for all faces), `back` (whether it has a back material), `vertex_colors`
    (whether its mesh has them)."""

    material_names: tuple | None
    back: bool
    vertex_colors: bool


def check_meshes(r: _Reader, top: dict, values: dict, base_dir: str) -> Outline:
    """Read a scene's meshes, their .mtl files and texture maps as `jaxphong.load_scene`
    does (`read_geometry`, `diffuse_maps`: SceneError the same), keeping what was read for
    it; its warnings are said when it reads the scene. Returns the scene's `Outline`."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = read_geometry(r, top, values, base_dir, keep=True)
        diffuse_maps(r, g.fronts, g.texcoords is not None, keep=True)
    return Outline(g.names, any(b is not None for b in g.backs), g.vertex_colors is not None)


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


def read_geometry(r: _Reader, top: dict, values: dict, base_dir: str, mesh=None, keep: bool = False) -> _Geometry:
    """A scene's mesh and materials as host arrays: its `mesh` or its `meshes` (`values`:
    `_scene_values.scene_values`'), SceneError at the key that is wrong; `mesh`: a `Mesh`
    given in place of the file's; `keep`: the OBJ files' arrays are kept for the next read
    (`_obj_arrays.obj_arrays`)."""
    if "meshes" in top:
        if mesh is not None:
            r.fail("meshes", "a scene of several meshes is read from its files, not passed in")
        return _read_objects(r, values["objects"], base_dir, keep)
    return _read_mesh(r, top, base_dir, mesh, values["mesh"], keep)


def _read_mesh(r: _Reader, top: dict, base_dir: str, mesh, entry: dict, keep: bool = False) -> _Geometry:
    """The `mesh` key: one OBJ file, with one material (`material`) or its groups'
    (`entry`: its keys as `_scene_values.mesh_entry` read them)."""
    front, back, mesh_path = entry["front"], entry["back"], entry["path"]
    materials_in = top.get("materials")
    groups = None
    if mesh is None:
        full = mesh_path if os.path.isabs(mesh_path) else os.path.join(base_dir, mesh_path)
        try:
            mesh, groups = _obj_mesh(full, one_material="material" in top, keep=keep)
        except MeshError as e:
            r.fail("mesh.path", str(e))
    elif mesh.face_material is not None:
        r.fail("mesh", "a mesh of several materials is read from its file, not passed in")
    if groups is None and materials_in is not None:
        r.fail("materials", "the mesh has no usemtl groups; give one material as material")
    _check_mesh(r, mesh.vertices, mesh.normals, "mesh.path", mesh_path)
    arrays = (np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), np.asarray(mesh.normals, np.float64))
    extra = dict(mesh_path=mesh_path, **_surface_arrays(r, mesh, top["mesh"], "mesh"))
    if groups is None:
        return _Geometry(arrays[0], arrays[1], arrays[2], None, None, [front], [back], **extra)
    mats = _group_materials(r, groups, materials_in, full)
    return _Geometry(arrays[0], arrays[1], arrays[2], np.asarray(mesh.face_material),
                     tuple(m[0] for m in mats), [m[1] for m in mats], [m[2] for m in mats],
                     tuple(m[3] for m in mats), **extra)


def _surface_arrays(r: _Reader, mesh, spec: dict, key: str) -> dict:
    """A mesh's texture coordinates and (unless its entry says `"vertex_colors": false`)
    vertex colours, as host arrays for `_Geometry`."""
    use_colors = r.flag(spec.get("vertex_colors", True), f"{key}.vertex_colors")
    out = dict(texcoords=None, face_texcoords=None, vertex_colors=None)
    if mesh.texcoords is not None:
        out.update(texcoords=np.asarray(mesh.texcoords, np.float64), face_texcoords=np.asarray(mesh.face_texcoords))
    if use_colors and mesh.vertex_colors is not None:
        out["vertex_colors"] = np.asarray(mesh.vertex_colors, np.float64)
    return out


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
                          SceneWarning, stacklevel=4)
            name = new
        self.names.append(name)
        self.fronts.append(front)
        self.backs.append(back)
        self.illum.append(illum)
        self.owner.append(index)
        return len(self.names) - 1


def _read_objects(r: _Reader, entries: dict, base_dir: str, keep: bool = False) -> _Geometry:
    """The `meshes` key: objects drawn in list order, each placed by its transform and
    concatenated into one mesh, their materials stacked (`_Stack`); `entries`: their keys
    as `_scene_values.object_entries` read them."""
    specs, names = entries["specs"], entries["names"]
    stack = _Stack(r)
    vertices, normals, faces, face_material, objects = [], [], [], [], []
    surfaces = []
    n_vertices = n_faces = 0
    for i, (spec, name) in enumerate(zip(specs, names)):
        key = f"meshes[{i}]"
        path = spec["path"]
        full = os.path.abspath(path if os.path.isabs(path) else os.path.join(base_dir, path))
        matrix = entries["matrices"][i]
        groups = None
        try:
            mesh, groups = _obj_mesh(full, one_material="material" in spec, keep=keep)
        except MeshError as e:
            r.fail(f"{key}.path", str(e))
        if groups is None:
            if "materials" in spec:
                r.fail(f"{key}.materials", "the mesh has no usemtl groups; give one material as material")
            front, back = entries["sides"][i] or r.sides({}, f"{key}.material")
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
        surface = _surface_arrays(r, mesh, spec, key)
        if surface["face_texcoords"] is not None and np.asarray(f).shape == surface["face_texcoords"].shape \
                and np.linalg.det(matrix[:3, :3]) < 0:  # a mirror turned the corners round: their vt too
            surface["face_texcoords"] = surface["face_texcoords"][:, [1, 0, 2]]
        surfaces.append(surface)
        faces.append(np.asarray(f, np.int64) + n_vertices)
        face_material.append(np.asarray([k for _, k in mapping], np.int64)[local])
        objects.append(SceneObject(name, full, tuple(float(x) for x in matrix.reshape(-1)),
                                   (n_faces, n_faces + len(f)), mapping))
        n_vertices, n_faces = n_vertices + len(v), n_faces + len(f)
    if n_vertices > np.iinfo(np.int32).max:
        r.fail("meshes", f"{n_vertices} vertices in all, more than int32 face indices can address")
    return _Geometry(np.concatenate(vertices), np.concatenate(faces), np.concatenate(normals),
                     np.concatenate(face_material), tuple(stack.names), stack.fronts, stack.backs,
                     tuple(stack.illum), tuple(objects), **_joined_surfaces(r, surfaces, faces))


def _joined_surfaces(r: _Reader, surfaces: list, faces: list) -> dict:
    """The objects' texture coordinates and vertex colours as one mesh's. An object
    without texture coordinates reads (0, 0) at every corner (what OpenGL draws without a
    texture coordinate array: the current coordinate, 0); vertex colours are used only
    when every object has them (else a `SceneWarning`)."""
    out = dict(texcoords=None, face_texcoords=None, vertex_colors=None)
    if any(s["texcoords"] is not None for s in surfaces):
        uv, corners, n_t = [np.zeros((1, 2))], [], 1
        for s, f in zip(surfaces, faces):
            if s["texcoords"] is None:
                corners.append(np.zeros((len(f), 3), np.int64))
            else:
                uv.append(s["texcoords"])
                corners.append(np.asarray(s["face_texcoords"], np.int64) + n_t)
                n_t += len(s["texcoords"])
        out.update(texcoords=np.concatenate(uv), face_texcoords=np.concatenate(corners))
    coloured = [s["vertex_colors"] is not None for s in surfaces]
    if all(coloured):
        out["vertex_colors"] = np.concatenate([s["vertex_colors"] for s in surfaces])
    elif any(coloured):
        warnings.warn(f"{r.source}: meshes: vertex colours are drawn only when every object has them; "
                      f"meshes[{coloured.index(False)}] has none, so none are used", SceneWarning, stacklevel=5)
    return out


def _obj_mesh(path: str, one_material: bool, keep: bool = False):
    """(the OBJ's `ObjArrays`, the same or None): one material for all faces when the
    scene gives it (the file's usemtl groups are not read), else the file's groups (None
    when it has none). Raises MeshError."""
    arrays = obj_arrays(path, groups=not one_material, keep=keep)
    return arrays, arrays if arrays.names else None


def _group_materials(r: _Reader, groups, overrides, obj: str, key: str = "materials",
                     path_key: str = "mesh.path") -> list[tuple]:
    """(name, front, back, illum) of each of an OBJ's material groups: glMaterial values
    from its .mtl files, fields overridden by the scene's `materials` (at `key`; a
    material there may give front and back, each over the .mtl's values); a group neither
    defines gets glMaterial's defaults, with a `SceneWarning` (as does a missing .mtl file
    or what `read_mtl` warns about). The faces before any `usemtl` are the material
    "default". `illum`: the .mtl's illumination model, or None."""
    overrides = r.table(overrides if overrides is not None else {}, key, None)
    library, illum, missing = read_libraries(r, groups.mtllibs, obj, path_key)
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
                          SceneWarning, stacklevel=5)
        front, back = r.sides(overrides.get(name, {}), f"{key}.{name}", base or MATERIAL_DEFAULTS)
        out.append((name, front, back, illum.get(group_name)))
    for line, lib, kind in missing:
        if kind == "missing" and any(library.get(g) is None and n not in overrides for g, n in zip(groups.names, names) if g):
            warnings.warn(f"{lib}: material library not found (named by mtllib on line {line})",
                          SceneWarning, stacklevel=5)
    return out


def _free_name(name: str, taken) -> str:
    while name in taken:
        name += "_"
    return name
