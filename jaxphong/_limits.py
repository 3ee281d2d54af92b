"""Limits and option names of the renderer, in a module that imports nothing: the command
line checks its arguments against them before JAX is loaded."""

# The largest image side (llvmpipe's largest viewport). 16384^2 = 2^28 pixels: every flat
# pixel index (with the padding of the tiles past the image edge) and every element of an
# RGBA image (2^30) fits in int32, the rasteriser's index type; the work list's total of
# tiles, also int32, fits for up to ~500 triangles each covering a whole 16384^2 image.
# Past 8192 pixels from the origin a triangle gets the float32 edge test, not the exact one.
MAX_IMAGE_SIDE = 16384

SHADINGS = ("flat", "gouraud", "phong")  # OpenGL's GL_FLAT, GL_SMOOTH, and per-pixel lighting
