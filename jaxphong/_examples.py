"""Example scenes and meshes shipped inside the package."""

from __future__ import annotations

import os

_HERE = os.path.join(os.path.dirname(__file__), "examples")


def example_path(name: str) -> str:
    """Path of a shipped example: a scene ("spot.json") or a mesh ("meshes/bunny.obj").

    Meshes: meshes/spot.obj, meshes/stanford-bunny.obj, meshes/teapot.obj, meshes/suzanne.obj
    (provenance in examples/meshes/README.md).
    """
    path = os.path.join(_HERE, name)
    if not os.path.exists(path):
        available = sorted(f for f in os.listdir(_HERE) if f.endswith(".json"))
        raise FileNotFoundError(f"no example {name!r}; scenes: {available}")
    return path
