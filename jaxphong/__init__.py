"""jaxphong: OpenGL's fixed-function lighting, as a differentiable JAX renderer.

The names below are imported when first used (`jp.render`, `from jaxphong import Scene`),
so that `import jaxphong`, and the `jaxphong` command's start-up and --help, do not wait
for JAX to load.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

TYPE_CHECKING = False  # (typing's, without importing typing)
if TYPE_CHECKING:  # what the names are, for type checkers and the API reference
    from ._camera import Camera as Camera
    from ._lighting import Terms as Terms, lighting as lighting, needed_terms as needed_terms
    from ._lights import Light as Light, LightModel as LightModel, Material as Material
    from ._mesh import Mesh as Mesh, MeshError as MeshError
    from ._obj import load_obj as load_obj
    from ._mesh import smooth_normals as smooth_normals
    from ._raster import Fragments as Fragments, rasterize as rasterize
    from ._render import rasterize_scene as rasterize_scene, render as render
    from ._render import scene_surface as scene_surface, shade_scene as shade_scene
    from ._render import shade_scene_both as shade_scene_both
    from ._render import surface_at as surface_at, visibility_stage as visibility_stage
    from ._raster import Visibility as Visibility
    from ._compile.kept import kept_call as kept_call
    from ._compile.notice import announce_compilation as announce_compilation
    from ._arrays import is_traced as is_traced
    from ._compile.versions import package_versions as package_versions
    from ._lights import MAX_SHININESS as MAX_SHININESS
    from ._scene import Scene as Scene, SceneError as SceneError, SceneWarning as SceneWarning
    from ._scene import simplify as simplify
    from ._scene_file import load_scene as load_scene, scene_from_dict as scene_from_dict
    from ._scene_save import save_scene as save_scene, scene_to_dict as scene_to_dict
    from ._shading import Surface as Surface, shade as shade, shade_surface as shade_surface
    from ._shading import shade_surface_both as shade_surface_both
    from ._shading import select_pixels as select_pixels, surface as surface
    from ._examples import example_path as example_path
    from ._texture import Texture as Texture, TextureError as TextureError, texel_taps as texel_taps
    from ._texture_file import read_texels as read_texels, write_texels as write_texels
    from ._compile.buckets import bucket_size as bucket_size, pad_mesh as pad_mesh, pad_scene as pad_scene
    from ._compile.cache import cache_info as cache_info, clear_cache as clear_cache
    from ._compile.cache import enable_cache as enable_cache
    from ._compile.jit import compiled_with as compiled_with, compiler_options as compiler_options
    from ._compile.jit import filter_jit as filter_jit, jit as jit

# public name -> the module it is imported from. The renderer's functions that run as
# compiled programs when called eagerly come from the compile layer (`_compile.eager`),
# which wraps the pure ones of `_render` and `_raster` (those the type checkers and the
# API reference above read: the same signature and docstring).
_EAGER = ("rasterize", "rasterize_scene", "render", "scene_surface", "shade_scene", "shade_scene_both",
          "surface_at", "visibility_stage")
_WHERE = {
    **{name: "._compile.eager" for name in _EAGER},
    "Visibility": "._raster", "kept_call": "._compile.kept", "announce_compilation": "._compile.notice",
    "is_traced": "._arrays", "package_versions": "._compile.versions", "MAX_SHININESS": "._lights",
    "Camera": "._camera", "Terms": "._lighting", "lighting": "._lighting", "needed_terms": "._lighting",
    "Light": "._lights", "LightModel": "._lights", "Material": "._lights", "Mesh": "._mesh",
    "MeshError": "._mesh", "load_obj": "._obj", "smooth_normals": "._mesh", "Fragments": "._raster",
    "Scene": "._scene", "SceneError": "._scene",
    "SceneWarning": "._scene", "load_scene": "._scene_file", "save_scene": "._scene_save", "simplify": "._scene",
    "scene_from_dict": "._scene_file", "scene_to_dict": "._scene_save", "Surface": "._shading", "shade": "._shading",
    "shade_surface": "._shading", "shade_surface_both": "._shading", "select_pixels": "._shading",
    "surface": "._shading", "example_path": "._examples", "bucket_size": "._compile.buckets",
    "pad_mesh": "._compile.buckets", "pad_scene": "._compile.buckets", "cache_info": "._compile.cache",
    "clear_cache": "._compile.cache", "enable_cache": "._compile.cache", "compiled_with": "._compile.jit",
    "compiler_options": "._compile.jit", "filter_jit": "._compile.jit", "jit": "._compile.jit",
    "Texture": "._texture", "TextureError": "._texture", "texel_taps": "._texture", "read_texels": "._texture_file",
    "write_texels": "._texture_file",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'jaxphong' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name], __name__), name)
    globals()[name] = value  # once: later look-ups are plain attribute reads
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
