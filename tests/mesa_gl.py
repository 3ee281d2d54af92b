"""A reference renderer: the same scene drawn by Mesa's OpenGL (llvmpipe), headless via EGL.

Written against OpenGL, not against jaxphong: matrices are built here in NumPy from the
gluLookAt / gluPerspective definitions, lighting is OpenGL's own fixed-function pipeline
(gouraud, flat) or a GLSL 1.20 shader over the fixed-function light and material state
(per-fragment "phong" shading, which fixed-function OpenGL lacks; normals normalised per
vertex as GL_NORMALIZE does, interpolated, and normalised again per fragment). Colours are read back
from a GL_RGBA32F framebuffer as float32.

Textures (a material's `diffuse_map`) are drawn as fixed-function OpenGL draws an MTL's
`map_Kd`: glTexImage2D of the float texels (GL_RGBA32F from GL_FLOAT), GL_LINEAR for
both filters (no mipmaps), GL_REPEAT or GL_CLAMP_TO_EDGE, glTexEnv GL_MODULATE and
GL_LIGHT_MODEL_COLOR_CONTROL = GL_SEPARATE_SPECULAR_COLOR, texture coordinates from a
glTexCoordPointer per corner; a material without a map is drawn with texturing off and
GL_SINGLE_COLOR. Vertex colours (`Mesh.vertex_colors`) are a glColorPointer with
glColorMaterial(GL_FRONT_AND_BACK, GL_AMBIENT_AND_DIFFUSE). The phong shader does the same
per fragment (texture2D, gl_Color as ambient and diffuse).

A scene of several objects (a scene file's `meshes`) is drawn object by object, each from
its OBJ file's own vertices and normals under its own modelview matrix (the view times
glTranslate / glRotate / glScale or glMultMatrix of its `transform`, as the file writes
it), with GL_NORMALIZE, and glFrontFace(GL_CW) where the transform mirrors: not from
jaxphong's placed vertices (`scene_objects`).

`available()` says whether Mesa could be started; tests skip (or fail, with
JAXPHONG_REQUIRE_MESA=1) when it cannot.

Mesa runs in a separate worker process: llvmpipe loads its own LLVM, and XLA (JAX's
compiler) has another; both in one process crashed XLA's compiler (seen here, as a
segmentation fault in backend_compile_and_load). The worker imports only NumPy and
PyOpenGL; scenes travel to it as plain arrays.
"""

from __future__ import annotations

import ctypes
import os

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("EGL_PLATFORM", "surfaceless")

_context = None
_error = None


def _start():
    global _context, _error
    if _context is not None or _error is not None:
        return
    try:
        from OpenGL import EGL, GL

        dpy = EGL.eglGetDisplay(EGL.EGL_DEFAULT_DISPLAY)
        major, minor = EGL.EGLint(), EGL.EGLint()
        if not EGL.eglInitialize(dpy, ctypes.pointer(major), ctypes.pointer(minor)):
            raise RuntimeError("eglInitialize failed")
        attribs = (EGL.EGLint * 5)(EGL.EGL_RENDERABLE_TYPE, EGL.EGL_OPENGL_BIT,
                                   EGL.EGL_SURFACE_TYPE, EGL.EGL_PBUFFER_BIT, EGL.EGL_NONE)
        cfg, n = EGL.EGLConfig(), EGL.EGLint()
        if not EGL.eglChooseConfig(dpy, attribs, ctypes.pointer(cfg), 1, ctypes.pointer(n)) or n.value < 1:
            raise RuntimeError("no EGL config with desktop OpenGL")
        EGL.eglBindAPI(EGL.EGL_OPENGL_API)
        ctx = EGL.eglCreateContext(dpy, cfg, EGL.EGL_NO_CONTEXT, None)
        if not EGL.eglMakeCurrent(dpy, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, ctx):
            raise RuntimeError("eglMakeCurrent failed")
        renderer = GL.glGetString(GL.GL_RENDERER).decode()
        if "llvmpipe" not in renderer:
            raise RuntimeError(f"expected Mesa llvmpipe, got {renderer}")
        _context = (dpy, ctx, renderer, GL.glGetString(GL.GL_VERSION).decode())
    except Exception as e:  # no Mesa, no PyOpenGL, no EGL: tests say why they skip
        _error = f"{type(e).__name__}: {e}"


def _local_status():
    _start()
    return _context is not None, _error or "", (f"{_context[2]} / {_context[3]}" if _context else "")


_pool = None
_status = None


def _worker():
    global _pool
    if _pool is None:
        import multiprocessing as mp
        _pool = mp.get_context("spawn").Pool(1)
    return _pool


def _remote_status():
    global _status
    if _status is None:
        try:
            _status = _worker().apply(_local_status)
        except Exception as e:  # the worker could not start at all
            _status = (False, f"{type(e).__name__}: {e}", "")
    return _status


def available() -> bool:
    return _remote_status()[0]


def why_unavailable() -> str:
    return _remote_status()[1]


def renderer_string() -> str:
    return _remote_status()[2]


def scene_objects(data: dict, base_dir: str, scene) -> list[dict]:
    """The objects of a scene file's `meshes` as the reference draws them: each OBJ's own
    (local) vertices, faces and normals, read again from its file, its `transform` as the
    file gives it, and where its triangles are in `scene.mesh` (their materials, and the
    triangle numbers `triangle_ids` reports)."""
    import jaxphong as jp
    from jaxphong._obj import load_obj_groups

    out = []
    for spec, obj in zip(data["meshes"], scene.origin.objects):
        path = os.path.join(base_dir, spec["path"])
        mesh = jp.load_obj(path) if "material" in spec else load_obj_groups(path).mesh
        out.append({"vertices": np.asarray(mesh.vertices, np.float64), "faces": np.asarray(mesh.faces),
                    "normals": np.asarray(mesh.normals, np.float64), "transform": spec.get("transform"),
                    "first_face": int(obj.faces[0]),
                    # jaxphong turns a mirrored object's corners (0, 1, 2) into (1, 0, 2)
                    "mirrored": bool(np.linalg.det(np.reshape(obj.transform, (4, 4))[:3, :3]) < 0)})
    assert sum(len(o["faces"]) for o in out) == scene.mesh.faces.shape[0]
    return out


def scene_data(scene, objects=None) -> dict:
    """The scene as plain NumPy arrays and flags (what the worker needs); `objects` from
    `scene_objects` for a scene of several."""
    a = lambda x: np.asarray(x, np.float64)
    lights = {k: a(getattr(scene.lights, k)) for k in (
        "ambient", "diffuse", "specular", "position", "spot_direction", "spot_exponent", "spot_cutoff",
        "constant_attenuation", "linear_attenuation", "quadratic_attenuation")}
    mat = lambda m: {k: a(getattr(m, k)) for k in ("ambient", "diffuse", "specular", "emission", "shininess")}
    # Several materials: stacked Material fields (M, ...) and a material per triangle;
    # drawn as OpenGL draws an OBJ's groups, glMaterial set before each run of faces.
    face_material = getattr(scene.mesh, "face_material", None)
    groups = None
    if face_material is not None:
        fm = np.asarray(face_material)
        groups = {"face_material": fm,
                  "front": [{k: v[i] for k, v in mat(scene.material).items()} for i in range(int(fm.max()) + 1)],
                  "back": [{k: v[i] for k, v in mat(scene.back_material or scene.material).items()}
                           for i in range(int(fm.max()) + 1)]}
    maps = scene.material.diffuse_map
    maps = maps if isinstance(maps, tuple) else (maps,)
    maps = [None if t is None else {"texels": np.asarray(t.texels, np.float32), "wrap": t.wrap} for t in maps]
    mesh = scene.mesh
    texcoords = None
    if mesh.texcoords is not None:
        texcoords = np.asarray(mesh.texcoords, np.float64)[np.asarray(mesh.face_texcoords)]  # (F, 3, 2)
    colors = None if mesh.vertex_colors is None else np.asarray(mesh.vertex_colors, np.float64)
    cam = scene.camera
    return {
        "maps": maps, "corner_texcoords": texcoords, "vertex_colors": colors,
        "width": scene.width, "height": scene.height, "background": a(scene.background),
        "camera": {k: a(getattr(cam, k)) for k in ("eye", "target", "up", "fovy_deg", "near", "far")},
        "ambient": a(scene.light_model.ambient), "local_viewer": scene.light_model.local_viewer,
        "two_side": scene.light_model.two_side, "lights": lights,
        "front": mat(scene.material), "back": mat(scene.back_material or scene.material),
        "vertices": a(scene.mesh.vertices), "faces": np.asarray(scene.mesh.faces),
        "normals": a(scene.mesh.normals), "shading": scene.shading, "specular_model": scene.specular_model,
        "groups": groups, "objects": objects,
    }


def look_at(eye, target, up) -> np.ndarray:
    eye, target, up = (np.asarray(x, np.float64) for x in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fovy_deg, aspect, near, far) -> np.ndarray:
    f = 1.0 / np.tan(np.radians(fovy_deg) / 2)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    m[2, 2], m[2, 3] = (far + near) / (near - far), 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


_PHONG_VS = """
#version 120
varying vec3 v_pos;
varying vec3 v_normal;
varying vec4 v_color;
void main() {
    v_color = gl_Color;
    gl_TexCoord[0] = gl_MultiTexCoord0;
    vec4 eye = gl_ModelViewMatrix * gl_Vertex;
    v_pos = eye.xyz / eye.w;
    // Normalised per vertex, as GL_NORMALIZE does before fixed-function lighting (under a
    // non-uniform scale the normal matrix changes lengths, and interpolating unequal
    // lengths would tilt the normal between vertices); a zero normal stays zero.
    vec3 n = gl_NormalMatrix * gl_Normal;
    v_normal = dot(n, n) > 0.0 ? normalize(n) : n;
    gl_Position = gl_ProjectionMatrix * eye;
}
"""

_PHONG_FS = """
#version 120
uniform int n_lights;
uniform bool local_viewer;
uniform bool two_side;
uniform bool reflect_model;
uniform bool use_texture;
uniform bool use_color;
uniform sampler2D tex;
varying vec3 v_pos;
varying vec3 v_normal;
varying vec4 v_color;

float glpow(float x, float e) {
    // OpenGL's x^0 = 1; GLSL's pow(0, 0) is undefined (llvmpipe returns 0).
    if (e == 0.0) return 1.0;
    return x > 0.0 ? pow(x, e) : 0.0;
}

void main() {
    bool back = two_side && !gl_FrontFacing;
    vec3 n = normalize(v_normal);
    if (back) n = -n;
    vec4 ka = back ? gl_BackMaterial.ambient : gl_FrontMaterial.ambient;
    vec4 kd = back ? gl_BackMaterial.diffuse : gl_FrontMaterial.diffuse;
    vec4 ks = back ? gl_BackMaterial.specular : gl_FrontMaterial.specular;
    vec4 ke = back ? gl_BackMaterial.emission : gl_FrontMaterial.emission;
    float shin = back ? gl_BackMaterial.shininess : gl_FrontMaterial.shininess;
    if (use_color) { ka = v_color; kd = v_color; }  // glColorMaterial(GL_FRONT_AND_BACK, GL_AMBIENT_AND_DIFFUSE)
    vec3 s = vec3(0.0);
    vec3 E = local_viewer ? normalize(-v_pos) : vec3(0.0, 0.0, 1.0);
    vec3 c = ke.rgb + ka.rgb * gl_LightModel.ambient.rgb;
    for (int i = 0; i < 8; i++) {
        if (i >= n_lights) break;
        vec4 P = gl_LightSource[i].position;
        vec3 L;
        float att = 1.0;
        float spot = 1.0;
        if (P.w == 0.0) {
            L = normalize(P.xyz);
        } else {
            vec3 d = P.xyz / P.w - v_pos;
            float dist = length(d);
            L = d / dist;
            att = 1.0 / (gl_LightSource[i].constantAttenuation
                         + gl_LightSource[i].linearAttenuation * dist
                         + gl_LightSource[i].quadraticAttenuation * dist * dist);
            if (gl_LightSource[i].spotCutoff != 180.0) {
                float x = dot(-L, normalize(gl_LightSource[i].spotDirection));
                spot = x >= gl_LightSource[i].spotCosCutoff ? glpow(x, gl_LightSource[i].spotExponent) : 0.0;
            }
        }
        float nl = dot(n, L);
        vec3 term = ka.rgb * gl_LightSource[i].ambient.rgb
                  + max(nl, 0.0) * kd.rgb * gl_LightSource[i].diffuse.rgb;
        vec3 sterm = vec3(0.0);
        if (nl > 0.0) {
            float cs = reflect_model ? dot(E, 2.0 * nl * n - L) : dot(n, normalize(L + E));
            sterm = glpow(cs, shin) * ks.rgb * gl_LightSource[i].specular.rgb;
        }
        c += att * spot * term;
        s += att * spot * sterm;
    }
    if (use_texture) {  // GL_MODULATE, then GL_SEPARATE_SPECULAR_COLOR's colour sum
        vec4 primary = clamp(vec4(c, kd.a), 0.0, 1.0) * texture2D(tex, gl_TexCoord[0].st);
        gl_FragColor = clamp(primary + vec4(clamp(s, 0.0, 1.0), 0.0), 0.0, 1.0);
    } else {
        gl_FragColor = clamp(vec4(c + s, kd.a), 0.0, 1.0);
    }
}
"""

_programs = {}


def _program():
    from OpenGL import GL
    from OpenGL.GL import shaders

    if "phong" not in _programs:
        _programs["phong"] = shaders.compileProgram(
            shaders.compileShader(_PHONG_VS, GL.GL_VERTEX_SHADER),
            shaders.compileShader(_PHONG_FS, GL.GL_FRAGMENT_SHADER))
    return _programs["phong"]


def triangle_ids(scene, objects=None) -> np.ndarray:
    """Mesa's visible triangle per pixel, (H, W) int, -1 where empty, row 0 at the top.

    Drawn unlit with flat shading, each triangle's (provoking) colour its index + 1,
    into an unclamped float framebuffer.
    """
    return _worker().apply(_render_data, (scene_data(scene, objects), True))


def render(scene, objects=None) -> np.ndarray:
    """Draw a jaxphong `Scene` with Mesa and return (H, W, 4) float32, row 0 at the top.
    `objects` (from `scene_objects`): draw a scene of several objects each under its own
    modelview matrix."""
    if not available():
        raise RuntimeError(f"Mesa unavailable: {why_unavailable()}")
    return _worker().apply(_render_data, (scene_data(scene, objects), False))


def _mult_transform(transform) -> None:
    """glMultMatrix by a scene file's `transform`: 4 rows of 4 numbers, or translate,
    rotate_deg (X, then Y, then Z) and scale as OpenGL's own calls compose them."""
    from OpenGL import GL

    if transform is None:
        return
    if isinstance(transform, dict):
        t = transform.get("translate", [0, 0, 0])
        rx, ry, rz = transform.get("rotate_deg", [0, 0, 0])
        scale = transform.get("scale", 1)
        scale = list(scale) if isinstance(scale, (list, tuple)) else [scale] * 3
        GL.glTranslated(*map(float, t))
        GL.glRotated(float(rz), 0, 0, 1)
        GL.glRotated(float(ry), 0, 1, 0)
        GL.glRotated(float(rx), 1, 0, 0)
        GL.glScaled(*map(float, scale))
    else:  # row-major: OpenGL takes columns
        GL.glMultMatrixd(np.ascontiguousarray(np.asarray(transform, np.float64).T))


def _mirrors() -> bool:
    """Whether the current modelview matrix mirrors (its upper 3x3 determinant < 0)."""
    from OpenGL import GL

    m = np.asarray(GL.glGetDoublev(GL.GL_MODELVIEW_MATRIX), np.float64).reshape(4, 4)
    return float(np.linalg.det(m[:3, :3])) < 0


class _NS:
    """Attribute access to the dicts of `scene_data`, so the drawing code reads like GL."""

    def __init__(self, d):
        for k, v in d.items():
            setattr(self, k, _NS(v) if isinstance(v, dict) else v)


def _render_data(data, ids=False) -> np.ndarray:
    from OpenGL import GL

    _start()
    if _context is None:
        raise RuntimeError(f"Mesa unavailable: {_error}")
    scene = _NS(data)
    scene.lights.count = len(data["lights"]["position"])
    scene.material, scene.back_material = scene.front, scene.back
    scene.light_model = _NS({"ambient": data["ambient"], "local_viewer": data["local_viewer"],
                             "two_side": data["two_side"]})
    scene.mesh = _NS({"vertices": data["vertices"], "faces": data["faces"], "normals": data["normals"]})
    W, H = scene.width, scene.height
    f32 = lambda x: np.ascontiguousarray(np.asarray(x, np.float32))
    fbo = GL.glGenFramebuffers(1)
    GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
    colour, depth = GL.glGenRenderbuffers(2)
    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, colour)
    GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA32F, W, H)
    GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, colour)
    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, depth)
    GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT24, W, H)
    GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, depth)
    assert GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER) == GL.GL_FRAMEBUFFER_COMPLETE
    try:
        GL.glViewport(0, 0, W, H)
        clamp = GL.GL_FALSE if ids else GL.GL_TRUE
        GL.glClampColor(GL.GL_CLAMP_VERTEX_COLOR, clamp)
        GL.glClampColor(GL.GL_CLAMP_FRAGMENT_COLOR, clamp)
        GL.glClampColor(GL.GL_CLAMP_READ_COLOR, clamp)
        GL.glClearColor(*[float(c) for c in np.asarray(scene.background)])
        GL.glClearDepth(1.0)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glFrontFace(GL.GL_CCW)
        GL.glEnable(GL.GL_NORMALIZE)
        cam = scene.camera
        GL.glMatrixMode(GL.GL_PROJECTION)
        GL.glLoadMatrixf(f32(perspective(float(cam.fovy_deg), W / H, float(cam.near), float(cam.far)).T))
        GL.glMatrixMode(GL.GL_MODELVIEW)
        GL.glLoadMatrixf(f32(look_at(np.asarray(cam.eye), np.asarray(cam.target), np.asarray(cam.up)).T))
        lm = scene.light_model
        GL.glLightModelfv(GL.GL_LIGHT_MODEL_AMBIENT, f32(lm.ambient))
        GL.glLightModeli(GL.GL_LIGHT_MODEL_LOCAL_VIEWER, int(lm.local_viewer))
        GL.glLightModeli(GL.GL_LIGHT_MODEL_TWO_SIDE, int(lm.two_side))
        lights = scene.lights
        n_lights = lights.count
        assert n_lights <= 8, "OpenGL has 8 fixed-function lights"
        GL.glEnable(GL.GL_LIGHTING)
        for i in range(8):
            gl_light = GL.GL_LIGHT0 + i
            if i >= n_lights:
                GL.glDisable(gl_light)
                continue
            GL.glEnable(gl_light)
            for name, key in [("ambient", GL.GL_AMBIENT), ("diffuse", GL.GL_DIFFUSE),
                              ("specular", GL.GL_SPECULAR), ("position", GL.GL_POSITION),
                              ("spot_direction", GL.GL_SPOT_DIRECTION)]:
                GL.glLightfv(gl_light, key, f32(getattr(lights, name)[i]))
            for name, key in [("spot_exponent", GL.GL_SPOT_EXPONENT), ("spot_cutoff", GL.GL_SPOT_CUTOFF),
                              ("constant_attenuation", GL.GL_CONSTANT_ATTENUATION),
                              ("linear_attenuation", GL.GL_LINEAR_ATTENUATION),
                              ("quadratic_attenuation", GL.GL_QUADRATIC_ATTENUATION)]:
                GL.glLightf(gl_light, key, float(getattr(lights, name)[i]))
        def set_materials(front, back):
            for face, m in [(GL.GL_FRONT, front), (GL.GL_BACK, back)]:
                for name, key in [("ambient", GL.GL_AMBIENT), ("diffuse", GL.GL_DIFFUSE),
                                  ("specular", GL.GL_SPECULAR), ("emission", GL.GL_EMISSION)]:
                    GL.glMaterialfv(face, key, f32(getattr(m, name)))
                GL.glMaterialf(face, GL.GL_SHININESS, float(m.shininess))

        groups = data["groups"]
        if groups is None:
            set_materials(scene.material, scene.back_material or scene.material)

        # What is drawn: each object's own vertices under its transform; one object, the
        # mesh as it is, for a scene of one.
        objects = data["objects"] or [{"vertices": scene.mesh.vertices, "faces": scene.mesh.faces,
                                       "normals": scene.mesh.normals, "transform": None, "first_face": 0}]
        objects = sorted(objects, key=lambda o: o["first_face"])
        verts = np.concatenate([np.asarray(o["vertices"], np.float64)[np.asarray(o["faces"])] for o in objects])
        corner_normals = np.concatenate([np.asarray(o["normals"], np.float64)[np.asarray(o["faces"])]
                                         for o in objects])
        faces = np.arange(3 * len(verts)).reshape(-1, 3)
        verts = verts.reshape(-1, 3)
        maps = data["maps"]
        corner_uv = data["corner_texcoords"]
        colors = data["vertex_colors"]
        corner_colors = None if colors is None else np.asarray(colors)[np.asarray(scene.mesh.faces)]  # (F, 3, 4)
        if data["objects"]:
            # scene.mesh's faces are the objects' in drawing order, a mirrored object's corners
            # (1, 0, 2): back to the object's own order, which is what is drawn here.
            for o in objects:
                if o.get("mirrored"):
                    rows = slice(o["first_face"], o["first_face"] + len(o["faces"]))
                    for a in (corner_uv, corner_colors):
                        if a is not None:
                            a[rows] = a[rows][:, [1, 0, 2]]
        textures = []
        if not ids and corner_uv is not None:
            for m in maps:
                if m is None:
                    textures.append(None)
                    continue
                t = GL.glGenTextures(1)
                GL.glBindTexture(GL.GL_TEXTURE_2D, t)
                h_t, w_t = m["texels"].shape[:2]
                GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA32F, w_t, h_t, 0, GL.GL_RGBA, GL.GL_FLOAT,
                                f32(m["texels"]))
                # GL_LINEAR both ways: the default minification filter wants mipmaps, and a
                # texture without them would be incomplete (texturing silently off).
                GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR)
                GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
                wrap = GL.GL_CLAMP_TO_EDGE if m["wrap"] == "clamp" else GL.GL_REPEAT
                GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_S, wrap)
                GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_T, wrap)
                textures.append(t)
            GL.glTexEnvi(GL.GL_TEXTURE_ENV, GL.GL_TEXTURE_ENV_MODE, GL.GL_MODULATE)
            uv = f32(np.asarray(corner_uv).reshape(-1, 2))
            GL.glEnableClientState(GL.GL_TEXTURE_COORD_ARRAY)
            GL.glTexCoordPointer(2, GL.GL_FLOAT, 0, uv)

        def use_texture(k):
            t = textures[k] if k < len(textures) else None
            if t is None:
                GL.glDisable(GL.GL_TEXTURE_2D)
                GL.glLightModeli(GL.GL_LIGHT_MODEL_COLOR_CONTROL, GL.GL_SINGLE_COLOR)
            else:
                GL.glBindTexture(GL.GL_TEXTURE_2D, t)
                GL.glEnable(GL.GL_TEXTURE_2D)
                GL.glLightModeli(GL.GL_LIGHT_MODEL_COLOR_CONTROL, GL.GL_SEPARATE_SPECULAR_COLOR)
            if program:
                GL.glUniform1i(GL.glGetUniformLocation(program, "use_texture"), int(t is not None))
                GL.glUniform1i(GL.glGetUniformLocation(program, "tex"), 0)
        if scene.shading == "flat":
            tri = verts[faces]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            length = np.linalg.norm(n, axis=1, keepdims=True)
            n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
            positions = tri.reshape(-1, 3)
            normals = np.repeat(n, 3, axis=0)
            GL.glShadeModel(GL.GL_FLAT)
        else:
            positions = verts
            normals = corner_normals.reshape(-1, 3)
            GL.glShadeModel(GL.GL_SMOOTH)
        program = 0
        if ids:
            GL.glDisable(GL.GL_LIGHTING)
            GL.glShadeModel(GL.GL_FLAT)
            GL.glClearColor(0, 0, 0, 0)
            GL.glClear(GL.GL_COLOR_BUFFER_BIT)
            colours = np.repeat(np.arange(1, len(faces) + 1, dtype=np.float32), 3)
            colours = f32(np.stack([colours, np.zeros_like(colours), np.zeros_like(colours),
                                    np.ones_like(colours)], axis=1))
            GL.glEnableClientState(GL.GL_COLOR_ARRAY)
            GL.glColorPointer(4, GL.GL_FLOAT, 0, colours)
        elif scene.shading == "phong":
            program = _program()
            GL.glUseProgram(program)
            GL.glUniform1i(GL.glGetUniformLocation(program, "n_lights"), n_lights)
            GL.glUniform1i(GL.glGetUniformLocation(program, "local_viewer"), int(lm.local_viewer))
            GL.glUniform1i(GL.glGetUniformLocation(program, "two_side"), int(lm.two_side))
            GL.glUniform1i(GL.glGetUniformLocation(program, "reflect_model"),
                           int(scene.specular_model == "phong"))
        elif scene.specular_model != "blinn":
            raise ValueError("fixed-function OpenGL has only the blinn specular model")
        if colors is not None and not ids:
            corner_colors = f32(corner_colors.reshape(-1, 4))
            GL.glColorMaterial(GL.GL_FRONT_AND_BACK, GL.GL_AMBIENT_AND_DIFFUSE)
            GL.glEnable(GL.GL_COLOR_MATERIAL)
            GL.glEnableClientState(GL.GL_COLOR_ARRAY)
            GL.glColorPointer(4, GL.GL_FLOAT, 0, corner_colors)
        if program:
            GL.glUniform1i(GL.glGetUniformLocation(program, "use_color"), int(colors is not None))
        positions, normals = f32(positions), f32(normals)
        GL.glEnableClientState(GL.GL_VERTEX_ARRAY)
        GL.glEnableClientState(GL.GL_NORMAL_ARRAY)
        GL.glVertexPointer(3, GL.GL_FLOAT, 0, positions)
        GL.glNormalPointer(GL.GL_FLOAT, 0, normals)
        fm = None if groups is None else np.asarray(groups["face_material"])
        for k, obj in enumerate(objects):
            first = obj["first_face"]
            last = objects[k + 1]["first_face"] if k + 1 < len(objects) else len(faces)
            GL.glPushMatrix()
            _mult_transform(obj["transform"])
            GL.glFrontFace(GL.GL_CW if _mirrors() else GL.GL_CCW)
            if fm is None or ids:
                if not ids:
                    use_texture(0)
                GL.glDrawArrays(GL.GL_TRIANGLES, int(3 * first), int(3 * (last - first)))
            else:
                # Runs of consecutive faces with one material, in file order, each drawn
                # after its glMaterial (depth ties still go to the first-drawn face).
                run = fm[first:last]
                starts = first + np.flatnonzero(np.r_[True, run[1:] != run[:-1]])
                ends = np.r_[starts[1:], last]
                for a, b in zip(starts, ends):
                    g = int(fm[a])
                    set_materials(_NS(groups["front"][g]), _NS(groups["back"][g]))
                    use_texture(g)
                    GL.glDrawArrays(GL.GL_TRIANGLES, int(3 * a), int(3 * (b - a)))
            GL.glPopMatrix()
        GL.glFrontFace(GL.GL_CCW)
        GL.glFinish()
        GL.glDisableClientState(GL.GL_VERTEX_ARRAY)
        GL.glDisableClientState(GL.GL_NORMAL_ARRAY)
        GL.glDisableClientState(GL.GL_COLOR_ARRAY)
        GL.glDisableClientState(GL.GL_TEXTURE_COORD_ARRAY)
        GL.glDisable(GL.GL_COLOR_MATERIAL)
        GL.glDisable(GL.GL_TEXTURE_2D)
        GL.glLightModeli(GL.GL_LIGHT_MODEL_COLOR_CONTROL, GL.GL_SINGLE_COLOR)
        if textures and any(t is not None for t in textures):
            GL.glDeleteTextures([t for t in textures if t is not None])
        if program:
            GL.glUseProgram(0)
        data = GL.glReadPixels(0, 0, W, H, GL.GL_RGBA, GL.GL_FLOAT)
        image = np.frombuffer(data, np.float32).reshape(H, W, 4)[::-1].copy()
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise RuntimeError(f"OpenGL error {err:#x}")
        if ids:
            return np.round(image[..., 0]).astype(np.int64) - 1
        return image
    finally:
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        GL.glDeleteRenderbuffers(2, [colour, depth])
        GL.glDeleteFramebuffers(1, [fbo])
