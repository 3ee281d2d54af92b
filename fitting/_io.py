"""Reading targets and masks, writing results (JSON, Wavefront .mtl)."""

from __future__ import annotations

import json
import math
import os

import numpy as np

import jaxphong as jp
from jaxphong._io import atomic_write_text
from jaxphong._versions import package_versions

from ._fit import FitError, FitResult, check_target

_PNG = b"\x89PNG\r\n\x1a\n"
_NPY = b"\x93NUMPY"
# Other formats a user may hand us by mistake, by their first bytes, for the message.
_OTHER_FORMATS = ((b"\xff\xd8\xff", "JPEG"), (b"GIF8", "GIF"), (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"),
                  (b"BM", "BMP"), (b"RIFF", "WebP"), (b"\x00\x00\x00\x0cjP", "JPEG 2000"))


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _file_kind(path: str) -> str:
    """"png" or "npy", from the file's first bytes (not its name)."""
    if os.path.isdir(path):
        raise FitError(f"{path}: is a directory, not an image file")
    if not os.path.lexists(path):
        raise FitError(f"{path}: file not found")
    try:
        with open(path, "rb") as fh:
            head = fh.read(12)
    except OSError as e:
        raise FitError(f"{path}: cannot open ({e.strerror or e})") from None
    if head.startswith(_PNG):
        return "png"
    if head.startswith(_NPY):
        return "npy"
    kind = next((name for magic, name in _OTHER_FORMATS if head.startswith(magic)), None)
    what = f"a {kind} file" if kind else ("an empty file" if not head else "not a PNG or .npy file")
    raise FitError(f"{path}: {what}; images are read from PNG (8 or 16 bit) or NumPy .npy files")


def _read_png(path: str) -> tuple[np.ndarray, bool]:
    """(samples scaled to [0, 1] as float64, (H, W, C) with C in 1..4; whether greyscale).

    16-bit files are decoded by pypng: Pillow, which imageio uses, cuts them to 8 bits
    (by truncation, so biased low). Palette files come out as RGB(A)."""
    import png

    reader = png.Reader(filename=path)
    width, height, rows, info = reader.asDirect()  # palettes expanded; tRNS made alpha
    planes, depth = info["planes"], info["bitdepth"]
    data = np.vstack([np.asarray(row, np.uint32) for row in rows]) if height else np.zeros((0, 0))
    image = data.reshape(height, width, planes).astype(np.float64) / (2 ** depth - 1)
    return image, bool(info["greyscale"])


def _read(path: str, what: str):
    """(array, greyscale: bool or None for .npy) of the file, any error one FitError line."""
    kind = _file_kind(path)
    try:
        if kind == "npy":
            return np.load(path, allow_pickle=False), None
        return _read_png(path)
    except MemoryError:
        raise FitError(f"{path}: too large to read") from None
    except Exception as e:  # pypng / numpy raise many kinds on a damaged file
        text = " ".join(str(e).split()) or type(e).__name__
        raise FitError(f"{path}: cannot read {what}, damaged {kind} file? ({type(e).__name__}: {text})") from None


def load_image(path: str, *, srgb: bool = False) -> np.ndarray:
    """A target image as float64 (H, W, 3|4) in [0, 1].

    PNG: RGB or RGBA (or palette), 8 or 16 bits a sample, scaled by the bit depth.
    `.npy`: a float array (H, W, 3|4) of linear values in [0, 1], as `jaxphong render`
    writes. Which of the two is read from the file's first bytes. With `srgb`, colour
    channels are decoded from sRGB to linear.

    Raises:
        FitError: naming the file, if it is missing, unreadable, damaged, greyscale (a
            colour target is needed), not float (.npy), of the wrong shape, or has values
            that are not finite or outside [0, 1].
    """
    image, grey = _read(path, "image")
    if grey:
        raise FitError(f"{path}: a greyscale PNG; a target needs colour (RGB or RGBA). "
                       "Convert it to RGB if the object really is grey")
    image = check_target(image, name=path)
    if srgb:
        image[..., :3] = srgb_to_linear(image[..., :3])
    return image


def load_mask(path: str) -> np.ndarray:
    """A mask image as (H, W) bool: a pixel counts where any channel (or alpha, if
    present) is nonzero. PNG of any kind (greyscale too), or a .npy array (H, W) or
    (H, W, C) of bool, integer or float values.

    Raises:
        FitError: naming the file, if it cannot be read, has the wrong shape or type, or
            covers no pixel.
    """
    array, grey = _read(path, "mask")
    if array.dtype.kind not in "biuf":
        raise FitError(f"{path}: a mask of {array.dtype} values; expected bool, integer or float")
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or array.shape[2] not in (1, 2, 3, 4) or 0 in array.shape:
        raise FitError(f"{path}: a mask must have shape (H, W) or (H, W, 1..4), got {array.shape}")
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise FitError(f"{path}: the mask contains values that are not finite")
    alpha = array.shape[2] in (2, 4)  # grey + alpha, or RGBA
    mask = array[..., -1] > 0 if alpha else array.max(axis=2) > 0
    if not mask.any():
        raise FitError(f"{path}: the mask covers no pixel")
    return mask


def _json_safe(value):
    """inf (a standard error the images do not bound) as null: JSON has no infinity."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def result_to_dict(result: FitResult, mesh_dirs=None, inputs=None) -> dict:
    """A fit's result as JSON-ready data: the outcome, the values, and what is needed to
    repeat it (free parameters, solver, noise, step limit, versions; `inputs`, e.g. the
    command line and file paths, as the caller gives them).

    Args:
        mesh_dirs: per scene, the directory its relative mesh path is taken from (the
            scene file's); the recorded scenes then name their mesh by its full path, so
            they can be rendered or fitted again from wherever the result is.
        inputs: extra record of the inputs, stored under "inputs".
    """
    scenes = []
    for i, s in enumerate(result.scenes):
        mesh_path = s.mesh_path
        if mesh_dirs is not None and mesh_path and not os.path.isabs(mesh_path):
            mesh_path = os.path.abspath(os.path.join(mesh_dirs[i], mesh_path))
        scenes.append(jp.scene_to_dict(s, mesh_path))
    return _json_safe({
        "ok": result.ok,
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
        "n_residuals": result.n_residuals,
        "params": result.params,
        "stderr": result.stderr,
        "singular_values": result.singular_values,
        "unidentified": result.unidentified,
        "warnings": result.warnings,
        "selection": result.selection,
        "starts": result.starts,
        "starts_agreeing": result.starts_agreeing,
        "best_start": result.best_start,
        "targets_read": result.sources,
        "tone_curve": result.tone_curve,
        "start_status": result.start_status,
        "free": result.free,
        "solver": result.solver,
        "noise": result.noise,
        "max_steps": result.max_steps,
        "versions": package_versions(("jaxphong", "jax", "jaxlib", "equinox", "optimistix", "lineax", "numpy")),
        "inputs": inputs or {},
        "scenes": scenes,
    })


def write_result(path: str, result: FitResult, mesh_dirs=None, inputs=None) -> None:
    """`result_to_dict` as indented JSON, written atomically (strict JSON: no NaN or inf)."""
    text = json.dumps(result_to_dict(result, mesh_dirs, inputs), indent=2, allow_nan=False)
    atomic_write_text(path, text + "\n")


def write_mtl(path: str, scene: jp.Scene, name: str = "fitted") -> None:
    """The scene's materials as a Wavefront .mtl: Ka, Kd, Ks, Ns (shininess), Ke, d
    (diffuse alpha), illum (as the scene's .mtl gave it above 2, else 1 without a specular
    colour and 2 with one). A scene of several materials writes each under its name
    (`Scene.material_names`), fitted or not; a scene of one material writes it as `name`."""
    from jaxphong._mtl import mtl_text, scene_materials

    materials, illum = scene_materials(scene, name)
    atomic_write_text(path, mtl_text(materials, illum, header="fitted by jaxphong"))
