"""The problems of the texture and vertex-colour benchmark against the peers
(`benchmarks/texture_peers.py`): spot, four views of its front half, one directional light, and a
truth to recover; and their export to the plain arrays a peer reads.

Both problems are diffuse only (no ambient in the texture problem, no specular in either),
so that Mitsuba 3 (texture) and DEODR (vertex colours) can express the same image formation;
see each export's docstring for what still differs.
"""

from __future__ import annotations

import os

import equinox as eqx
import jax
import numpy as np

import jaxphong as jp

from . import texture_fit

THRESHOLD = 1e-3  # median absolute error over the seen texels (or vertices), RGB
MAP = "materials.spot.diffuse_map"
# One directional light, from behind the cameras and above them, so that what the views see
# is lit: Mitsuba's `direct` integrator picks one emitter at random per sample, so a second
# light would make its images noisy. The views are spread over 120 degrees around the
# shipped camera (a view from behind would see mostly unlit surface).
AZIMUTHS_DEG = (-60.0, -20.0, 20.0, 60.0)
LIGHT_LIFT = 0.8  # the light's direction: the shipped camera's direction from spot, plus this in y
COLOUR_AMBIENT = 0.2


def views(size: int, example: str):
    """`example` at `size` x `size` from cameras at AZIMUTHS_DEG about the vertical through
    its camera's target, at its camera's distance and elevation, and the light's direction."""
    scene = jp.load_scene(jp.example_path(example)).replace(width=size, height=size)
    target = np.asarray(scene.camera.target, np.float64)
    offset = np.asarray(scene.camera.eye, np.float64) - target
    radius, elevation = np.linalg.norm(offset), np.arcsin(offset[1] / np.linalg.norm(offset))
    az0 = np.arctan2(offset[0], offset[2])
    out = []
    for deg in AZIMUTHS_DEG:
        az = az0 + np.radians(deg)
        eye = target + radius * np.array([np.cos(elevation) * np.sin(az), np.sin(elevation),
                                          np.cos(elevation) * np.cos(az)])
        out.append(eqx.tree_at(lambda s: s.camera.eye, scene, jax.device_put(eye.astype(np.float32))))
    return out, tuple(offset / radius + np.array([0.0, LIGHT_LIFT, 0.0]))


def _set(scene, where, value):
    return eqx.tree_at(where, scene, jax.device_put(np.asarray(value, np.float32)), is_leaf=lambda x: x is None)


def _diffuse_only(scene, lights, ambient: float):
    light = jp.Light(position=[[*d, 0.0] for d, _ in lights], diffuse=[[i, i, i, 1.0] for _, i in lights],
                     specular=(0.0, 0.0, 0.0, 1.0), ambient=(0.0, 0.0, 0.0, 1.0))
    scene = eqx.tree_at(lambda s: s.lights, scene, light)
    # A material is (4,) or, in a scene of several materials, (M, 4): keep the shape.
    like = lambda where, value: _set(scene, where, np.broadcast_to(value, np.shape(where(scene))))
    scene = like(lambda s: s.light_model.ambient, [ambient, ambient, ambient, 1.0])
    scene = like(lambda s: s.material.specular, [0.0, 0.0, 0.0, 1.0])
    scene = like(lambda s: s.material.diffuse, [1.0, 1.0, 1.0, 1.0])
    return like(lambda s: s.material.ambient, [1.0, 1.0, 1.0, 1.0])


def texture_truth(map_side: int) -> np.ndarray:
    """spot's shipped 128x128 map, block-averaged down to `map_side` or repeated up to it: (s, s, 4)."""
    shipped = np.asarray(jp.load_scene(jp.example_path("spot-textured.json")).material.diffuse_map[0].texels)
    if map_side <= shipped.shape[0]:
        return texture_fit.block_mean(shipped.astype(np.float64), map_side).astype(np.float32)
    f = map_side // shipped.shape[0]
    return np.repeat(np.repeat(shipped, f, 0), f, 1).astype(np.float32)


def texture_problem(size: int, map_side: int):
    """(start scenes (flat grey map), targets (n, size, size, 4), truth (s, s, 4)) of the texture fit."""
    scenes, light = views(size, "spot-textured.json")
    scenes = [_diffuse_only(s, [(light, 1.0)], 0.0) for s in scenes]
    truth = texture_truth(map_side)
    targets = [np.asarray(jp.render(_set(s, lambda x: x.material.diffuse_map[0].texels, truth)), np.float64)
               for s in scenes]
    grey = np.full_like(truth, 0.5)
    grey[..., 3] = 1.0
    return [_set(s, lambda x: x.material.diffuse_map[0].texels, grey) for s in scenes], targets, truth


def colour_truth(vertices: np.ndarray) -> np.ndarray:
    """Vertex colours varying smoothly over the mesh, in [0.15, 0.75] (so that
    colour * (ambient + 1) stays under OpenGL's clamp): (V, 4)."""
    lo, hi = vertices.min(0), vertices.max(0)
    truth = np.ones((vertices.shape[0], 4), np.float32)
    truth[:, :3] = 0.15 + 0.6 * (vertices - lo) / (hi - lo)
    return truth


def colour_problem(size: int, shading: str = "phong"):
    """(start scenes (grey vertex colours), targets, truth (V, 4)) of the vertex-colour fit,
    rendered (and fitted) in `shading`: "phong" lights each pixel, "gouraud" each vertex, as
    DEODR does (the truth's lit colours stay under 1, so neither clamps)."""
    scenes, light = views(size, "spot.json")
    scenes = [_diffuse_only(s, [(light, 1.0)], COLOUR_AMBIENT).replace(shading=shading) for s in scenes]
    truth = colour_truth(np.asarray(scenes[0].mesh.vertices, np.float64))
    targets = [np.asarray(jp.render(_set(s, lambda x: x.mesh.vertex_colors, truth)), np.float64) for s in scenes]
    grey = np.full_like(truth, 0.5)
    grey[:, 3] = 1.0
    return [_set(s, lambda x: x.mesh.vertex_colors, grey) for s in scenes], targets, truth


def _cameras(scenes) -> dict:
    cam = scenes[0].camera
    a = lambda x: np.asarray(x, np.float64)
    return {"eyes": np.stack([a(s.camera.eye) for s in scenes]), "target": a(cam.target), "up": a(cam.up),
            "fovy_deg": a(cam.fovy_deg), "near": a(cam.near), "far": a(cam.far),
            "width": scenes[0].width, "height": scenes[0].height}


def _save(path: str, arrays: dict) -> None:
    """Written atomically: a peer started on a half-written file would fail obscurely."""
    tmp = path + ".tmp.npz"
    np.savez(tmp, threshold=THRESHOLD, **arrays)
    os.replace(tmp, path)


def export_texture(path: str, scenes, truth: np.ndarray, seen: np.ndarray) -> None:
    """Write the texture problem as plain arrays (.npz) for the Mitsuba peer.

    Keys: positions, normals (N, 3) and uvs (N, 2) (s, t): the mesh split at texture seams,
    one vertex per distinct (position, texture coordinate) corner; faces (F, 3); eyes (n, 3),
    target, up (3,), fovy_deg, near, far, width, height: gluLookAt + gluPerspective of each
    view; light_dirs (L, 3) towards each directional light, light_diffuse (L, 3); truth and
    start (s, s, 3), row 0 at t = 0; seen (s, s) bool: the texels the error is taken over;
    threshold.
    """
    mesh = scenes[0].mesh
    faces, ft = np.asarray(mesh.faces), np.asarray(mesh.face_texcoords)
    corners, inverse = np.unique(np.stack([faces.ravel(), ft.ravel()], 1), axis=0, return_inverse=True)
    light = scenes[0].lights
    start = np.asarray(scenes[0].material.diffuse_map[0].texels)[..., :3]
    _save(path, {"positions": np.asarray(mesh.vertices, np.float64)[corners[:, 0]],
                 "normals": np.asarray(mesh.normals, np.float64)[corners[:, 0]],
                 "uvs": np.asarray(mesh.texcoords, np.float64)[corners[:, 1]],
                 "faces": inverse.reshape(-1, 3).astype(np.int64),
                 "light_dirs": np.asarray(light.position, np.float64)[:, :3],
                 "light_diffuse": np.asarray(light.diffuse, np.float64)[:, :3],
                 "truth": truth[..., :3].astype(np.float64), "start": start.astype(np.float64), "seen": seen,
                 **_cameras(scenes)})


def export_colours(path: str, scenes, truth: np.ndarray, seen: np.ndarray) -> None:
    """Write the vertex-colour problem as plain arrays (.npz) for the DEODR peer.

    Keys: vertices, normals (V, 3), faces (F, 3); the cameras as in `export_texture`;
    light_dir (3,) towards the one directional light (diffuse 1), ambient (scalar: the global
    ambient, which the vertex colour multiplies, glColorMaterial's GL_AMBIENT_AND_DIFFUSE);
    truth and start (V, 3); seen (V,) bool; threshold.
    """
    mesh = scenes[0].mesh
    _save(path, {"vertices": np.asarray(mesh.vertices, np.float64), "normals": np.asarray(mesh.normals, np.float64),
                 "faces": np.asarray(mesh.faces, np.int64),
                 "light_dir": np.asarray(scenes[0].lights.position, np.float64)[0, :3],
                 "ambient": float(np.asarray(scenes[0].light_model.ambient)[0]),
                 "truth": truth[:, :3].astype(np.float64),
                 "start": np.asarray(scenes[0].mesh.vertex_colors, np.float64)[:, :3], "seen": seen,
                 **_cameras(scenes)})
