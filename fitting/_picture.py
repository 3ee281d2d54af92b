"""The demo's picture, drawn with Pillow alone (the base install has no matplotlib): rows
of labelled panels (target, initial guess, fit, error heat map with its colour bar) and a
convergence plot beside them."""

from __future__ import annotations

import math

import numpy as np

# Viridis at nine evenly spaced points: dark purple (no error) to yellow, so that a
# perfect fit still shows its silhouette.
_VIRIDIS = np.array([(68, 1, 84), (71, 44, 122), (59, 81, 139), (44, 113, 142), (33, 144, 141),
                     (39, 173, 129), (92, 200, 99), (170, 220, 50), (253, 231, 37)], np.float64) / 255

PANEL_BACKGROUND = 0.15   # grey behind the renders (their background is transparent)
ERROR_BACKGROUND = 0.92   # light grey where neither image covers the pixel
ERROR_DECADES = (-8, 0)   # the heat map's log10 range, float32 rounding to all wrong
GAP, LEFT, TOP = 6, 30, 30  # between panels; the margins for row and column labels
_INK, _GRID, _WHITE = (20, 20, 20), (215, 215, 215), (255, 255, 255)
_LINES = ((31, 119, 180), (214, 39, 40))


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: the fixed bitmap font
        return ImageFont.load_default()


def colormap(t: np.ndarray) -> np.ndarray:
    """(...,) values in [0, 1] to (..., 3) viridis colours."""
    x = np.clip(np.asarray(t, np.float64), 0, 1) * (len(_VIRIDIS) - 1)
    i = np.minimum(np.floor(x).astype(int), len(_VIRIDIS) - 2)
    f = (x - i)[..., None]
    return _VIRIDIS[i] * (1 - f) + _VIRIDIS[i + 1] * f


def error_map(fitted: np.ndarray, target: np.ndarray, decades=ERROR_DECADES, covered=None) -> np.ndarray:
    """(H, W, 3) heat map of max over RGBA |fitted - target|, on a log scale over
    `decades` (log10; below it the lowest colour), light grey where neither image is
    covered (or outside `covered`, (H, W) bool, where given)."""
    err = np.max(np.abs(np.asarray(fitted, np.float64) - np.asarray(target, np.float64)), axis=-1)
    lo, hi = decades
    t = (np.log10(np.maximum(err, 10.0 ** (lo - 1))) - lo) / (hi - lo)
    rgb = colormap(t)
    if covered is None:
        covered = (np.asarray(fitted)[..., 3] > 0) | (np.asarray(target)[..., 3] > 0)
    rgb[~covered] = ERROR_BACKGROUND
    return rgb


def on_grey(image: np.ndarray) -> np.ndarray:
    """(H, W, 4) RGBA over the panels' grey, as (H, W, 3)."""
    image = np.asarray(image, np.float64)
    a = image[..., 3:]
    return np.clip(image[..., :3] * a + (1 - a) * PANEL_BACKGROUND, 0, 1)


def _u8(rgb: np.ndarray) -> np.ndarray:
    return np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8)


def _text_size(draw, text, font):
    left, top, right, bottom = draw.textbbox((0, 0), text, font=font)
    return right - left, bottom - top


def _centred(draw, x, y, text, font, fill=_INK):
    w, _ = _text_size(draw, text, font)
    draw.text((x - w / 2, y), text, font=font, fill=fill)


def _decade(e: int) -> str:
    return "1" if e == 0 else f"1e{e}"


def _plot(draw, box, curves, font, small):
    """A line plot on log10 y: `curves` is [(label, steps, values)], drawn inside `box`."""
    x0, y0, x1, y1 = box
    ax0, ay0, ax1, ay1 = x0 + 58, y0 + 34, x1 - 12, y1 - 46   # the axes inside the box
    values = np.concatenate([np.asarray(v, np.float64) for _, _, v in curves])
    values = values[np.isfinite(values) & (values > 0)]
    lo = math.floor(math.log10(values.min())) if values.size else -8
    hi = math.ceil(math.log10(values.max())) if values.size else 0
    hi = max(hi, lo + 1)
    last = max((max(s) for _, s, _ in curves if len(s)), default=1) or 1
    sx = lambda s: ax0 + (ax1 - ax0) * s / last
    sy = lambda v: ay1 - (ay1 - ay0) * (math.log10(v) - lo) / (hi - lo)
    _centred(draw, (x0 + x1) / 2, y0 + 4, "convergence", font)
    every = 1 if hi - lo <= 8 else 2
    for e in range(lo, hi + 1):
        y = sy(10.0 ** e)
        draw.line([(ax0, y), (ax1, y)], fill=_GRID, width=1)
        if (e - lo) % every == 0:
            w, h = _text_size(draw, _decade(e), small)
            draw.text((ax0 - 6 - w, y - h / 2 - 2), _decade(e), font=small, fill=_INK)
    tick = max(1, int(10 ** math.floor(math.log10(max(last, 1)))))
    if last / tick < 3:
        tick = max(1, tick // 2)
    for s in range(0, last + 1, tick):
        x = sx(s)
        draw.line([(x, ay1), (x, ay1 + 4)], fill=_INK, width=1)
        _centred(draw, x, ay1 + 7, str(s), small)
    _centred(draw, (ax0 + ax1) / 2, ay1 + 24, "solver step", small)
    draw.rectangle([ax0, ay0, ax1, ay1], outline=_INK, width=1)
    for (label, steps, vals), colour in zip(curves, _LINES):
        points = [(sx(s), sy(v)) for s, v in zip(steps, vals) if np.isfinite(v) and v > 0]
        if len(points) > 1:
            draw.line(points, fill=colour, width=2, joint="curve")
        for x, y in points:
            draw.ellipse([x - 2.5, y - 2.5, x + 2.5, y + 2.5], fill=colour)
    ly = ay0 + 8
    for (label, _, _), colour in zip(curves, _LINES):
        w, h = _text_size(draw, label, small)
        lx = ax1 - 10 - w
        draw.rectangle([lx - 26, ly - 2, ax1 - 4, ly + h + 6], fill=_WHITE)
        draw.line([(lx - 22, ly + h / 2 + 2), (lx - 6, ly + h / 2 + 2)], fill=colour, width=3)
        draw.text((lx, ly), label, font=small, fill=_INK)
        ly += h + 10


def demo_picture(rows, curves) -> "PIL.Image.Image":  # noqa: F821 (Pillow, imported inside)
    """The demo's picture: `fit_picture` with the initial guess beside target and fit.

    Args:
        rows: [(label, target, initial, fitted)], each image (H, W, 4) RGBA in [0, 1], all
            of one size: one row of panels (target, initial guess, fit, error) each.
        curves: [(label, steps, values)] for the convergence plot (log scale), at most two.
    """
    caption = ("k_d, k_s, shininess and the lamp's linear and quadratic attenuation, fitted to both "
               "images at once")
    return fit_picture([(label, [target, initial, fitted], fitted, target) for label, target, initial, fitted in rows],
                       curves, columns=("target", "initial guess", "fit"), caption=caption)


def fit_picture(rows, curves, *, columns=("target", "fit"), caption: str = "", decades=ERROR_DECADES,
                shown=None, covered=None) -> "PIL.Image.Image":  # noqa: F821 (Pillow, imported inside)
    """A picture of a fit: per target a row of panels and its error heat map (colour bar
    under it), the convergence plot beside them.

    Args:
        rows: [(label, panels, fitted, target)]: `panels` the images shown before the error
            map, titled by `columns`; the error is |fitted - target|. Images (H, W, 4) RGBA
            in [0, 1] (linear values), all of one size.
        curves: [(label, steps, values)] for the convergence plot (log scale), at most two.
        caption: a line under the panels. decades: the error map's log10 range.
        shown: a function of an (H, W, 3) linear image giving the values to display (an
            encoding: a photograph is shown as it looks); default as they are.
        covered: per row an (H, W) bool, where the error map counts (default: where either
            image is covered).

    Returns:
        An RGB `PIL.Image`.
    """
    from PIL import Image, ImageDraw

    h, w = np.asarray(rows[0][2]).shape[:2]
    n = len(columns) + 1
    font, small = _font(16), _font(13)
    gap, left, top, bottom, plot_w = GAP, LEFT, TOP, 74 + (22 if caption else 0), 470
    grid_w, grid_h = n * w + (n - 1) * gap, len(rows) * h + (len(rows) - 1) * gap
    width, height = left + max(grid_w, 2 * w + 300) + 24 + plot_w, top + grid_h + bottom
    picture = Image.new("RGB", (width, height), _WHITE)
    draw = ImageDraw.Draw(picture)
    for c, title in enumerate((*columns, "|fit - target|")):
        _centred(draw, left + c * (w + gap) + w / 2, 6, title, font)
    view = (lambda rgb: rgb) if shown is None else shown
    for r, (label, images, fitted, target) in enumerate(rows):
        y = top + r * (h + gap)
        panels = [view(on_grey(image)) for image in images]
        panels.append(error_map(fitted, target, decades, None if covered is None else covered[r]))
        for c, panel in enumerate(panels):
            picture.paste(Image.fromarray(_u8(panel)), (left + c * (w + gap), y))
        tw, th = _text_size(draw, label, font)
        tag = Image.new("RGB", (tw + 4, th + 8), _WHITE)
        ImageDraw.Draw(tag).text((2, 0), label, font=font, fill=_INK)
        tag = tag.rotate(90, expand=True)
        picture.paste(tag, (left - tag.width - 6, int(y + h / 2 - tag.height / 2)))
    # The colour bar, under the error column.
    bx0, by0 = left + (n - 1) * (w + gap), top + grid_h + 10
    bar_w, bar_h = w, 12
    ramp = colormap(np.linspace(0, 1, bar_w))[None].repeat(bar_h, axis=0)
    picture.paste(Image.fromarray(_u8(ramp)), (bx0, by0))
    draw.rectangle([bx0 - 1, by0 - 1, bx0 + bar_w, by0 + bar_h], outline=_INK, width=1)
    lo, hi = decades
    for e in range(lo, hi + 1):
        x = bx0 + (bar_w - 1) * (e - lo) / (hi - lo)
        draw.line([(x, by0 + bar_h), (x, by0 + bar_h + 4)], fill=_INK, width=1)
        if (e - lo) % (2 if hi - lo > 4 else 1) == 0:
            _centred(draw, min(max(x, bx0 + 14), bx0 + bar_w - 10), by0 + bar_h + 6, _decade(e), small)
    _centred(draw, bx0 + bar_w / 2, by0 + bar_h + 26,
             f"max over RGBA, linear units, log scale ({_decade(lo)} and below: darkest)", small)
    draw.text((left, top + grid_h + 70), caption, font=small, fill=_INK)
    px0 = left + max(grid_w, 2 * w + 300) + 24
    _plot(draw, (px0, 0, px0 + plot_w, height - 8), curves, font, small)
    return picture
