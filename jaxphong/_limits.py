"""Limits, defaults and option names of the renderer and its scene files, in a module that
imports nothing: the command line checks its arguments and scene files against them
before JAX is loaded."""

# The largest image side (llvmpipe's largest viewport). 16384^2 = 2^28 pixels: every flat
# pixel index (with the padding of the tiles past the image edge) and every element of an
# RGBA image (2^30) fits in int32, the rasteriser's index type; the work list's total of
# tiles, also int32, fits for up to ~500 triangles each covering a whole 16384^2 image.
# Past 8192 pixels from the origin a triangle gets the float32 edge test, not the exact one.
MAX_IMAGE_SIDE = 16384

SHADINGS = ("flat", "gouraud", "phong")  # OpenGL's GL_FLAT, GL_SMOOTH, and per-pixel lighting
SPECULAR_MODELS = ("blinn", "phong")  # the half-vector (OpenGL's) and the reflection vector

# The widest field of view, degrees: nearer 180, float32's tan(fovy / 2) loses its digits
# (at 180, its sign).
MAX_FOVY_DEG = 179.9

MAX_SHININESS = 128.0
"""The largest GL_SHININESS and GL_SPOT_EXPONENT (glMaterial, glLight): OpenGL's range for
both is [0, 128]."""


# ----------------------------------------------------------------------------- limits
#
# What a scene may hold (files and `Scene` alike where it is said so), chosen so that the
# renderer's float32 arithmetic neither overflows, underflows nor loses the scene:
#
# - image: width and height in [1, MAX_IMAGE_SIDE] (16384, llvmpipe's largest viewport;
#   2^28 pixels, so every pixel index, padded tiles and RGBA channels included, fits in
#   int32; past 8192 the rasteriser's exact edge test gives way to a float32 one);
# - every number: finite, and 0 or of a magnitude float32 can hold as a normal number,
#   [1.1754944e-38, 3.4028235e+38] (with dtype float64 that of float64);
# - coordinates (camera eye, target and up, light positions, the point xyz / w of a
#   positional light, spot directions, mesh vertices): within +-COORDINATE_LIMIT (1e18),
#   so that squared distances stay finite;
# - colour channels: within +-COLOUR_LIMIT (1e12), so that the lighting sum (products of
#   two colours, times attenuation up to 1e6, over the lights) stays finite;
# - camera.near in [1e-18, 1e18], and camera.near / camera.far >= MIN_NEAR_FAR_RATIO
#   (2^-24, float32's unit roundoff): past it the window depth of everything but the
#   nearest geometry rounds to 1, the far plane's depth, and is not drawn (Mesa draws
#   nothing either); a ratio below ~1e-5 already leaves surfaces close in depth to
#   rounding (z-fighting);
# - camera.fovy_deg in [1e-6, 179.9] (nearer 180, float32's tan(fovy / 2) loses its digits;
#   at 180 its sign);
# - camera.up: not zero, and not parallel to the view direction f, nor so nearly that
#   float32 cannot find the camera's roll: |f x up| must exceed UP_MIN_SINE (1e-3) times
#   the sum of the magnitudes of the products it subtracts (for an oblique up, the sine of
#   the angle between them must exceed 1e-3, ~0.06 degrees; an up along an axis when
#   looking almost along that axis, whose cross product cancels nothing, is fine);
# - a `meshes[i].transform`: affine (last row [0, 0, 0, 1]) and invertible in float32, its
#   upper 3x3's smallest singular value more than MIN_TRANSFORM_RATIO (2^-24) of its
#   largest, so that normals have an inverse transpose; the placed vertices within
#   COORDINATE_LIMIT as a mesh's are;
# - and OpenGL's own: shininess and spot exponent in [0, 128], spot cutoff in [0, 90] or
#   180, attenuations >= 0, background in [0, 1].

COORDINATE_LIMIT = 1e18
COLOUR_LIMIT = 1e12
MIN_NEAR_FAR_RATIO = 2.0 ** -24
NEAR_LIMITS = (1e-18, 1e18)
FOVY_LIMITS = (1e-6, MAX_FOVY_DEG)
UP_MIN_SINE = 1e-3
MIN_TRANSFORM_RATIO = 2.0 ** -24
_MAX_JSON_DEPTH = 64
MAX_TEXTURE_SIDE = 16384  # llvmpipe's GL_MAX_TEXTURE_SIZE


# ----------------------------------------------------------------------------- defaults

LIGHT_DEFAULTS = dict(ambient=[0, 0, 0, 1], diffuse=[1, 1, 1, 1], specular=[1, 1, 1, 1],
                      position=[0, 0, 1, 0], spot_direction=[0, 0, -1], spot_exponent=0.0,
                      spot_cutoff=180.0, constant_attenuation=1.0, linear_attenuation=0.0,
                      quadratic_attenuation=0.0)
MATERIAL_DEFAULTS = dict(ambient=[0.2, 0.2, 0.2, 1], diffuse=[0.8, 0.8, 0.8, 1],
                         specular=[0, 0, 0, 1], emission=[0, 0, 0, 1], shininess=0.0)
CAMERA_DEFAULTS = dict(eye=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0], fovy_deg=45.0,
                       near=0.1, far=100.0)
LIGHT_MODEL_DEFAULTS = dict(ambient=[0.2, 0.2, 0.2, 1], local_viewer=False, two_side=False)
IMAGE_DEFAULTS = dict(width=256, height=256)
