"""The benchmark scenes, shared by jaxphong and the peers, and their export to plain arrays.

Every peer runs in its own process (and most in their own virtual environment, see
`benchmarks/peers/setup.sh`), so a scene travels to it as an .npz of NumPy arrays:

    vertices (V, 3) float64, faces (F, 3) int64, normals (V, 3) float64 (unit, per vertex)
    width, height () int
    camera_eye, camera_target, camera_up (3,); camera_fovy_deg, camera_near, camera_far ()
        (gluLookAt / gluPerspective, fovy vertical, in degrees)
    light_position (4,): homogeneous, w = 0 for a directional light whose xyz points
        from the surface towards the light (world space)
    light_diffuse (3,), light_ambient (3,), light_specular (3,): RGB intensities
    global_ambient (3,)
    material_diffuse, material_ambient, material_specular (3,), material_shininess ()
    shading: "flat" | "gouraud" | "phong"
    fit_diffuse_init (3,): the initial guess of the diffuse colour for fitting cases

The OpenGL colour at a lit point is, for the diffuse-only scenes (ambient and specular
zero, one directional light): kd * light_diffuse * max(n . l, 0).
"""

from __future__ import annotations

import numpy as np

import jaxphong as jp

# The diffuse-colour fit every peer runs (issue 5): from grey to a warm colour.
DIFFUSE_TRUE = (0.7, 0.3, 0.2)
DIFFUSE_INIT = (0.4, 0.4, 0.4)
BUNNY_CAMERA = {"eye": [0.05, 0.15, 0.33], "target": [-0.017, 0.11, 0], "fovy_deg": 40, "near": 0.05, "far": 5}


def sphere_mesh(subdivisions: int, radius: float = 0.08, centre=(-0.017, 0.11, 0.0)) -> jp.Mesh:
    """An icosphere: 20 * 4**subdivisions triangles (5,120 at 4, 327,680 at 7)."""
    import trimesh
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v = np.asarray(s.vertices) + np.asarray(centre)
    return jp.Mesh(v, np.asarray(s.faces), np.asarray(s.vertices) / radius)


MESHES = {  # name -> example mesh path, or icosphere subdivisions
    "suzanne": "meshes/suzanne.obj", "spot": "meshes/spot.obj", "teapot": "meshes/teapot.obj",
    "bunny": "meshes/stanford-bunny.obj", "sphere5k": 4, "sphere20k": 5, "sphere82k": 6, "sphere328k": 7,
}


def load_mesh(name: str) -> jp.Mesh:
    what = MESHES[name]
    if isinstance(what, int):
        return sphere_mesh(what)
    return jp.load_obj(jp.example_path(what))


def framed_camera(mesh: jp.Mesh) -> dict:
    """A camera looking at the mesh's bounding sphere from the front-right, filling ~70% of the view."""
    v = np.asarray(mesh.vertices)
    lo, hi = v.min(0), v.max(0)
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    direction = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])
    dist = radius / np.sin(np.radians(20))
    return {"eye": (centre + dist * direction).tolist(), "target": centre.tolist(), "fovy_deg": 40,
            "near": dist - 1.5 * radius, "far": dist + 1.5 * radius}


def render_scene(mesh_name: str, size: int, shading: str, mesh: jp.Mesh | None = None) -> jp.Scene:
    """The forward-render benchmark scene: the mesh framed in view, one point light with
    attenuation, a specular highlight."""
    mesh = load_mesh(mesh_name) if mesh is None else mesh
    cam = framed_camera(mesh)
    eye = np.asarray(cam["eye"])
    light = (eye + np.array([0.5, 1.0, 0.3]) * np.linalg.norm(eye - np.asarray(cam["target"])) * 0.6).tolist()
    return jp.scene_from_dict({
        "mesh": {"path": "unused"}, "image": {"width": size, "height": size}, "camera": cam,
        "shading": shading, "lights": [{"position": light + [1], "linear_attenuation": 0.1}],
        "material": {"specular": [0.4, 0.4, 0.4], "shininess": 30}}, mesh=mesh)


def diffuse_scene(size: int = 256, subdivisions: int = 4, diffuse=DIFFUSE_TRUE, shading: str = "phong") -> jp.Scene:
    """The diffuse-only sphere every peer can express: one white directional light, no
    ambient, no specular. Unit sphere at the origin, seen from (0, 0, 3)."""
    mesh = sphere_mesh(subdivisions, radius=1.0, centre=(0.0, 0.0, 0.0))
    light = np.array([1.0, 1.0, 2.0]) / np.linalg.norm([1.0, 1.0, 2.0])
    return jp.scene_from_dict({
        "mesh": {"path": "unused"}, "image": {"width": size, "height": size},
        "camera": {"eye": [0, 0, 3], "target": [0, 0, 0], "fovy_deg": 45, "near": 0.5, "far": 10},
        "shading": shading, "light_model": {"ambient": [0, 0, 0, 1]},
        "lights": [{"position": light.tolist() + [0.0], "ambient": [0, 0, 0, 1], "diffuse": [1, 1, 1, 1],
                    "specular": [0, 0, 0, 1]}],
        "material": {"ambient": [0, 0, 0, 1], "diffuse": list(diffuse) + [1], "specular": [0, 0, 0, 1],
                     "shininess": 1}}, mesh=mesh)


def export_npz(scene: jp.Scene, path: str, fit_diffuse_init=DIFFUSE_INIT) -> None:
    """Write `scene` (one light) as the plain arrays a peer reads (see the module docstring)."""
    a = lambda x: np.asarray(x, np.float64)
    cam, light, mat = scene.camera, scene.lights, scene.material
    np.savez(
        path, vertices=a(scene.mesh.vertices), faces=np.asarray(scene.mesh.faces, np.int64),
        normals=a(scene.mesh.normals), width=scene.width, height=scene.height,
        camera_eye=a(cam.eye), camera_target=a(cam.target), camera_up=a(cam.up),
        camera_fovy_deg=a(cam.fovy_deg), camera_near=a(cam.near), camera_far=a(cam.far),
        light_position=a(light.position[0]), light_diffuse=a(light.diffuse[0, :3]),
        light_ambient=a(light.ambient[0, :3]), light_specular=a(light.specular[0, :3]),
        light_linear_attenuation=a(light.linear_attenuation[0]),
        global_ambient=a(scene.light_model.ambient[:3]), material_diffuse=a(mat.diffuse[:3]),
        material_ambient=a(mat.ambient[:3]), material_specular=a(mat.specular[:3]),
        material_shininess=a(mat.shininess), shading=scene.shading, fit_diffuse_init=a(fit_diffuse_init))
