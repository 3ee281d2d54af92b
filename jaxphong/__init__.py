"""jaxphong: OpenGL's fixed-function lighting, as a differentiable JAX renderer."""

from ._camera import Camera as Camera
from ._lighting import Terms as Terms, lighting as lighting, needed_terms as needed_terms
from ._lights import Light as Light, LightModel as LightModel, Material as Material
from ._mesh import Mesh as Mesh, MeshError as MeshError, load_obj as load_obj
from ._mesh import smooth_normals as smooth_normals
from ._raster import Fragments as Fragments, rasterize as rasterize
from ._render import rasterize_scene as rasterize_scene, render as render
from ._render import scene_surface as scene_surface, shade_scene as shade_scene
from ._render import shade_scene_both as shade_scene_both
from ._scene import Scene as Scene, SceneError as SceneError, SceneWarning as SceneWarning
from ._scene import load_scene as load_scene, save_scene as save_scene, simplify as simplify
from ._scene import scene_from_dict as scene_from_dict, scene_to_dict as scene_to_dict
from ._shading import Surface as Surface, shade as shade, shade_surface as shade_surface
from ._shading import shade_surface_both as shade_surface_both
from ._shading import select_pixels as select_pixels, surface as surface
from ._examples import example_path as example_path
from ._buckets import bucket_size as bucket_size, pad_mesh as pad_mesh, pad_scene as pad_scene
from ._cache import cache_info as cache_info, clear_cache as clear_cache, enable_cache as enable_cache
from ._jit import compiled_with as compiled_with, compiler_options as compiler_options
from ._jit import filter_jit as filter_jit, jit as jit

__version__ = "0.1.0"
