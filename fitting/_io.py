"""Reading targets and masks, writing results (JSON, Wavefront .mtl)."""

from __future__ import annotations

import json
import os

import numpy as np

import jaxphong as jp
from jaxphong._io import atomic_write_text

from ._fit import FitError, FitResult


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def load_image(path: str, *, srgb: bool = False) -> np.ndarray:
    """A target image as float (H, W, 3|4) in [0, 1].

    8- and 16-bit PNGs are scaled by their bit depth; `.npy` files are taken as float
    linear values (H, W, 3|4). With `srgb`, colour channels are decoded from sRGB to linear.

    Raises:
        FitError: naming the file, if it is missing, unreadable or of the wrong shape.
    """
    import imageio.v3 as iio

    if not os.path.isfile(path):
        raise FitError(f"{path}: file not found")
    try:
        if path.lower().endswith(".npy"):
            image = np.load(path, allow_pickle=False).astype(np.float64)
        else:
            raw = iio.imread(path)
            if raw.dtype == np.uint8:
                image = raw / 255.0
            elif raw.dtype == np.uint16:
                image = raw / 65535.0
            else:
                raise FitError(f"{path}: unsupported PNG sample type {raw.dtype} (expected 8 or 16 bit)")
    except FitError:
        raise
    except Exception as e:
        raise FitError(f"{path}: cannot read image ({type(e).__name__}: {e})") from None
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise FitError(f"{path}: expected an image of shape (H, W, 3) or (H, W, 4), got {image.shape}")
    if not np.all(np.isfinite(image)):
        raise FitError(f"{path}: contains values that are not finite")
    if srgb:
        image[..., :3] = srgb_to_linear(image[..., :3])
    return image


def load_mask(path: str) -> np.ndarray:
    """A mask image: a pixel counts where any channel (or alpha, if present) is nonzero."""
    image = load_image(path)
    mask = image[..., 3] > 0 if image.shape[2] == 4 else image.max(axis=2) > 0
    if not mask.any():
        raise FitError(f"{path}: the mask covers no pixel")
    return mask


def result_to_dict(result: FitResult, scene_paths=None) -> dict:
    scenes = []
    for i, s in enumerate(result.scenes):
        mesh_path = s.mesh_path
        if scene_paths is not None and mesh_path and not os.path.isabs(mesh_path):
            mesh_path = os.path.abspath(os.path.join(os.path.dirname(scene_paths[i]), mesh_path))
        scenes.append(jp.scene_to_dict(s, mesh_path))
    return {
        "status": result.status,
        "message": result.message,
        "steps": result.steps,
        "seconds": result.seconds,
        "compile_seconds": result.compile_seconds,
        "trace_seconds": result.trace_seconds,
        "setup_seconds": result.setup_seconds,
        "report_seconds": result.report_seconds,
        "rmse": result.rmse,
        "initial_rmse": result.initial_rmse,
        "params": result.params,
        "stderr": result.stderr,
        "singular_values": result.singular_values,
        "unidentified": result.unidentified,
        "warnings": result.warnings,
        "ok": result.ok,
        "selection": result.selection,
        "scenes": scenes,
    }


def write_result(path: str, result: FitResult, scene_paths=None) -> None:
    atomic_write_text(path, json.dumps(result_to_dict(result, scene_paths), indent=2) + "\n")


def write_mtl(path: str, material: jp.Material, name: str = "fitted") -> None:
    """The material as a Wavefront .mtl: Ka, Kd, Ks, Ns (shininess), Ke, d (diffuse alpha)."""
    rgb = lambda c: " ".join(f"{float(x):.6f}" for x in np.asarray(c)[:3])
    text = (f"# fitted by jaxphong\nnewmtl {name}\nKa {rgb(material.ambient)}\nKd {rgb(material.diffuse)}\n"
            f"Ks {rgb(material.specular)}\nNs {float(material.shininess):.6f}\nKe {rgb(material.emission)}\n"
            f"d {float(np.asarray(material.diffuse)[3]):.6f}\nillum 2\n")
    atomic_write_text(path, text)
