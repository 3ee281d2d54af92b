"""A target image's pixel values checked (`check_target`) and a mask read (`load_mask`), in
NumPy only: `fitting.read_target` reads with them, and the command line before JAX is
loaded."""

from __future__ import annotations

import numpy as np

from ._checks import FitError

# How far outside [0, 1] a target value may lie and still be read as float rounding (and
# clipped): further out it is not an OpenGL framebuffer colour.
TARGET_RANGE_SLACK = 1e-6


def check_target(image, name: str = "target") -> np.ndarray:
    """`image` as float64 (H, W, 3|4) in [0, 1], or a FitError saying what is wrong with it.

    A target holds linear framebuffer colours: real floating-point values in [0, 1] (up to
    TARGET_RANGE_SLACK, clipped), 3 or 4 channels, at least one pixel. Integer, bool and
    complex arrays are refused rather than converted: 8-bit data taken as [0, 255] floats,
    or an imaginary part dropped, would be fitted into nonsense.
    """
    array = np.asarray(image)
    kind = array.dtype.kind
    if kind == "c":
        raise FitError(f"{name}: complex values; a target holds real linear colours in [0, 1]")
    if kind in "biu":
        raise FitError(f"{name}: {array.dtype} values; a target holds float linear colours in [0, 1] "
                       "(for 8-bit data divide by 255, or read it from its PNG)")
    if kind != "f":
        raise FitError(f"{name}: values of type {array.dtype}; a target holds float linear colours in [0, 1]")
    if array.ndim != 3 or array.shape[2] not in (3, 4):
        raise FitError(f"{name}: expected an image of shape (H, W, 3) or (H, W, 4), got {array.shape}")
    if 0 in array.shape:
        raise FitError(f"{name}: an empty image {array.shape}")
    array = array.astype(np.float64)
    bad = ~np.isfinite(array)
    if bad.any():
        raise FitError(f"{name}: {int(bad.sum())} values that are not finite")
    lo, hi = float(array.min()), float(array.max())
    if lo < -TARGET_RANGE_SLACK or hi > 1 + TARGET_RANGE_SLACK:
        raise FitError(f"{name}: values from {lo:.6g} to {hi:.6g}; a target's values lie in [0, 1] "
                       "(linear framebuffer colours: clip it, or scale an HDR image)")
    return np.clip(array, 0.0, 1.0)


def _read(path: str, what: str):
    """(array, greyscale: bool or None for .npy) of a PNG or .npy file (a mask's), any
    error one FitError line."""
    from ._photo import _read_raw

    kind, array, grey, _, _ = _read_raw(path, what)
    if kind == "jpeg":
        raise FitError(f"{path}: a JPEG {what}; a mask is read from a PNG or .npy file (JPEG blurs its edges)")
    return array, grey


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
