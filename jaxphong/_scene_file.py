"""The JSON scene-file format that mirrors OpenGL, read: `load_scene`, `scene_from_dict`
(every value but the mesh's checked in `jaxphong._scene_values`, which imports no JAX; the
mesh and material keys: `jaxphong._scene_meshes`; writing: `jaxphong._scene_save`).

A scene file's keys are glLight / glMaterial / glLightModel's names in lower case; every
key but `mesh` (or `meshes`) is optional and defaults to OpenGL's value, except that a
light's diffuse and specular default to white for every light (OpenGL makes lights 1..7
black). The renderer's pipeline never imports this module.
"""

from __future__ import annotations

import os

import numpy as np

from ._arrays import as_float, float_dtype
from ._camera import Camera
from ._lights import Light, LightModel, Material
from ._mesh import Mesh
from ._scene import LIGHT_DEFAULTS, MATERIAL_DEFAULTS, MeshOrigin, Scene
from ._scene_json import read_scene_json
from ._scene_values import scene_values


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
            `jaxphong._limits`).

    Warns:
        SceneWarning: a material the mesh's groups name and its .mtl files lack, a missing
            .mtl file, what the .mtl reader warns about.
    """
    from ._scene_meshes import diffuse_maps, read_geometry  # (they use `_scene_values`' reader)

    dt = np.dtype(dtype or float_dtype())
    r, top, v = scene_values(data, source=source, base_dir=base_dir, dtype=dt, allow_outside=allow_outside)
    width, height, background, camera = v["width"], v["height"], v["background"], v["camera"]
    shading, specular_model, lights = v["shading"], v["specular_model"], v["lights"]
    light_model = LightModel(*v["light_model"])
    g = read_geometry(r, top, v, base_dir, mesh)
    arr = lambda x: as_float(x, dt)
    mesh = Mesh(arr(g.vertices), g.faces, arr(g.normals), g.face_material,
                None if g.texcoords is None else arr(g.texcoords), g.face_texcoords,
                None if g.vertex_colors is None else arr(g.vertex_colors))
    stacked = {k: arr([l[k] for l in lights]) for k in LIGHT_DEFAULTS}
    maps = diffuse_maps(r, g.fronts, textured=g.texcoords is not None)
    material, back_material = _material_stack(arr, g.fronts, g.backs, maps, stacked=g.names is not None)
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


def _material_stack(arr, fronts, backs, maps, stacked: bool):
    """(material, back_material or None) from glMaterial dicts and the fronts' maps
    (`_scene_meshes.diffuse_maps`): stacked (M, ...) for a scene of several materials (on
    the host: `jnp.stack` of concrete arrays would compile a program); a back material
    for all when any has one (the others' back is their front, as when glMaterial set
    GL_FRONT_AND_BACK). A back's map is not used (OpenGL has one texture for both sides);
    one file's texels are one `Texture`."""
    from ._texture import Texture

    backs = [f if b is None else b for f, b in zip(fronts, backs)] if any(b is not None for b in backs) else None
    textures: dict = {}
    for m in maps:
        if m is not None and m[0] not in textures:
            textures[m[0]] = Texture(arr(m[1]), m[2])
    maps = [None if m is None else textures[m[0]] for m in maps]
    if not stacked:
        one = lambda m, t: Material(**{k: arr(m[k]) for k in MATERIAL_DEFAULTS}, diffuse_map=t)
        return one(fronts[0], maps[0]), None if backs is None else one(backs[0], None)
    stack = lambda ms, t: Material(**{k: arr(np.stack([np.asarray(m[k], np.float64) for m in ms]))
                                      for k in MATERIAL_DEFAULTS}, diffuse_map=t)
    return stack(fronts, tuple(maps)), None if backs is None else stack(backs, None)


def load_scene(path: str | os.PathLike, **kwargs) -> Scene:
    """Read a JSON scene file; a relative mesh path is taken from the file's directory.
    Keyword arguments are `scene_from_dict`'s (`allow_outside`, `dtype`, `mesh`).

    Raises:
        SceneError: naming the file, the key and the problem.
    """
    path = os.fspath(path)
    data = read_scene_json(path)
    return scene_from_dict(data, base_dir=os.path.dirname(os.path.abspath(path)), source=path,
                           **kwargs)
