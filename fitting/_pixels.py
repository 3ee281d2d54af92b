"""A target image's pixel values checked (`check_target`), in NumPy only: `fitting.read_target`
reads with it, and the command line before JAX is loaded."""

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
