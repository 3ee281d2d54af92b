"""Writing files the way jaxphong's commands do: atomically (a temporary file beside the
output, renamed over it when complete), with the umask's permissions, and never half a
file; images, Wavefront OBJ and MTL text.

    from jaxphong import files
    files.atomic_write_text("result.json", text)

This module is public: the layers above the renderer (`fitting`, a user's own tools)
write their outputs through it.
"""

from ._io import OutputError, atomic_write_bytes, atomic_write_text, write_image
from ._mtl import mtl_text, scene_materials
from ._obj import obj_text
from ._texture_file import png_bytes

__all__ = ["OutputError", "atomic_write_bytes", "atomic_write_text", "mtl_text", "obj_text", "png_bytes", "scene_materials",
           "write_image"]
