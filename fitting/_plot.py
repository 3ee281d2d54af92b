"""A picture of a fit (`plot_fit`): per target the target, the fit and the error heat map,
and the loss at every solver step."""

from __future__ import annotations

import math
import os

import numpy as np

from ._checks import FitError

MIN_PANEL = 192  # pixels: the least side a panel is drawn with


def plot_fit(result, targets=None, *, masks=None, path=None) -> "PIL.Image.Image":  # noqa: F821
    """Draw a fit: one row per target (target | fit | |fit - target|, with the error's colour
    bar) and the RMSE after every solver step beside them, with the noise level.

    Args:
        result: a `FitResult` (its fitted `scenes`, `losses`, `noise`, `sources`).
        targets: the targets fitted, one per scene: arrays (linear values), `TargetImage`s
            or paths. Default: the files `result.sources` names, read as they were.
        masks: optional per-target (H, W) bool masks: the error map shows only those pixels.
        path: also write the picture there as PNG (atomically).

    Returns:
        An RGB `PIL.Image`. Targets and fits are shown in the first target's encoding
        (a photograph as it looks; a linear target as `jaxphong render` writes it); the
        error is in linear units, on a log scale from a tenth of the noise level.

    Raises:
        FitError: no targets given and the result names no files, or a target's size is
            not its scene's.
    """
    import jaxphong as jp

    from ._photo import LINEAR, parse_encoding, read_target

    scenes = list(result.scenes)
    if not scenes:
        raise FitError("plot_fit: the result has no fitted scenes (its problem could not be set up)")
    sources = list(result.sources or [])
    if targets is None:
        if len(sources) != len(scenes) or not all(s.get("path") for s in sources):
            raise FitError("plot_fit: give the targets (the result was fitted to arrays, not files)")
        targets = [read_target(s["path"], s["encoding"]) for s in sources]
    elif not isinstance(targets, (list, tuple)):
        targets = [targets]
    targets = [read_target(t) if isinstance(t, (str, os.PathLike)) else t for t in targets]
    if len(targets) != len(scenes):
        raise FitError(f"plot_fit: {len(targets)} targets for {len(scenes)} fitted scenes")
    if masks is not None and not isinstance(masks, (list, tuple)):
        masks = [masks]
    encoding = getattr(targets[0], "encoding", None) or (parse_encoding(sources[0]["encoding"]) if sources
                                                         else LINEAR)
    rows, covered = [], []
    for i, (scene, target) in enumerate(zip(scenes, targets)):
        image = np.asarray(target, np.float64)
        if image.shape[:2] != (scene.height, scene.width):
            raise FitError(f"plot_fit: target {i} is {image.shape[1]}x{image.shape[0]}, its scene renders "
                           f"{scene.width}x{scene.height}")
        fitted = np.asarray(jp.render(jp.simplify(scene)), np.float64)
        if image.shape[2] == 3:  # no alpha: a photograph shows something everywhere
            image = np.concatenate([image, np.ones(image.shape[:2] + (1,))], axis=2)
        keep = (fitted[..., 3] > 0) & (image[..., 3] > 0)
        if masks is not None and masks[i] is not None:
            keep = keep & (np.asarray(masks[i]) > 0)
        label = (os.path.basename(sources[i]["path"]) if i < len(sources) and sources[i].get("path")
                 else getattr(target, "path", "") and os.path.basename(target.path)) or f"target {i}"
        # Small images drawn larger (each pixel a block): a 64x64 fit is still legible.
        k = max(1, math.ceil(MIN_PANEL / max(image.shape[:2])))
        big = lambda a: np.repeat(np.repeat(a, k, axis=0), k, axis=1)
        rows.append((label, [big(image), big(fitted)], big(fitted), big(image)))
        covered.append(big(keep))
    noise = result.noise
    lo = max(math.floor(math.log10(noise)) - 1, -8) if noise else -8
    n = max(result.n_residuals, 1)
    losses = list(result.losses or [])
    steps = list(range(len(losses)))
    curves = [("RMSE (the loss), all targets", steps, [math.sqrt(max(x, 0.0) / n) for x in losses])]
    if noise and steps:
        curves.append(("noise level", [0, steps[-1]], [noise, noise]))
    outcome = "ok" if result.ok else ("flagged" if result.converged else result.status)
    caption = (f"{', '.join(result.free)} fitted: {outcome}, {result.steps} steps, RMSE {result.rmse:.3g}"
               + (f", noise {noise:.3g}" if noise else "") + f"; shown as {encoding}")
    picture = _fit_picture(rows, curves, caption, (lo, 0), encoding, covered)
    if path is not None:
        import io

        from jaxphong.files import atomic_write_bytes

        buffer = io.BytesIO()
        picture.save(buffer, format="PNG")
        atomic_write_bytes(os.fspath(path), buffer.getvalue())
    return picture


def _fit_picture(rows, curves, caption, decades, encoding, covered):
    from ._picture import fit_picture

    return fit_picture(rows, curves, columns=("target", "fit"), caption=caption, decades=decades,
                       shown=encoding.encode, covered=covered)
