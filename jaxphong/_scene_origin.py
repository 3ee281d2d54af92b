"""Where a scene's mesh and materials came from (`MeshOrigin`, `SceneObject`), in a module
that imports nothing: scene files' meshes are read before JAX is loaded."""

from __future__ import annotations

from typing import NamedTuple


class SceneObject(NamedTuple):
    """One entry of a scene file's `meshes`, as it was placed in the scene's one `Mesh`.

    Fields:
        name: the object's name (its `name`, else its file's name without the extension).
        path: the OBJ file, a full path.
        transform: its (4, 4) model matrix, row-major, as 16 floats.
        faces: (start, stop): its triangles are `Scene.mesh.faces[start:stop]`.
        materials: (name in the object's file, index into the scene's materials) per
            `usemtl` group ("default" for faces before any `usemtl`), or one
            (None, index) for an object of one material.
    """

    name: str
    path: str
    transform: tuple
    faces: tuple
    materials: tuple


class MeshOrigin(NamedTuple):
    """Where a scene's mesh and materials came from: what `scene_to_dict` and the OBJ
    export need beyond the arrays.

    Fields:
        objects: the `SceneObject`s of a scene file's `meshes`, in drawing order; () for a
            scene of one `mesh`.
        illum: per material (`Scene.material_names` order), the illumination model its
            .mtl gave, or None (kept so that a written .mtl says what it read).
    """

    objects: tuple = ()
    illum: tuple = ()
