"""Recovering materials and lights from images: nonlinear least squares with optimistix.

Visibility is computed once per target (`jaxphong.scene_surface`); each solver step
only re-shades. The residual is the colour difference over the pixels the mesh covers in
both render and target (the clamped colour, as OpenGL draws it: per vertex before
interpolation in gouraud shading), with saturated target channels treated as censored: a
target at 1 only penalises a prediction below 1 (and one at 0 a prediction above 0),
computed from the unclamped colour so that its gradient survives.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from typing import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optax
import optimistix as optx

import jaxphong as jp

from ._interrupts import keep
from ._kept import kept_call
from ._marquardt import ScaledLevenbergMarquardt, several_materials
from ._params import (
    MAX_SHININESS,
    exposures,
    from_unconstrained,
    resolve,
    split_names,
    terms_for,
    to_unconstrained,
)
from ._unidentified import by_material

SOLVERS = ("lm", "gauss-newton", "dogleg", "bfgs", "adam")

# The noise level below which image differences are taken as meaningless when deciding
# identifiability: half an 8-bit step. A noise-free synthetic target still has this.
NOISE_FLOOR = 0.5 / 255
# A parameter (or combination) whose relative standard error at that noise level exceeds
# this is reported as not determined by the images.
MAX_RELATIVE_STDERR = 0.1
# A fit whose residual RMSE exceeds this many times the noise level is reported as not
# explained by the model (a wrong model, a wrong mesh, or noisier images than stated).
MAX_RMSE_OVER_NOISE = 3.0


# A least-squares fit whose sum of squares fell, over its last STALL_STEPS steps, by less
# than the noise variance (chi^2 by less than 1) has stalled, and stops, converged on what
# the images determine: what its steps still change are values along directions the
# images hardly see (the specular colour and shininess of a material whose highlight is
# not seen, a shininess creeping to a bound). The noise variance, not a fraction of the
# misfit: a fall of chi^2 by D over the window leaves values in a slowly converging
# direction some sqrt(D) standard errors from the minimum (0.1% of the Cornell box's
# misfit at 256x256, 61 noise variances, stopped its back wall's diffuse colour 8.6
# standard errors off). A noise-free target's fit, far below the noise, must also fall
# by less than STALL_RTOL of itself, or lie within the noise variance altogether: until
# then its solver's own tolerances end it, as before.
STALL_STEPS = 10
STALL_RTOL = 1e-3


class FitError(ValueError):
    """Inputs to a fit that cannot work: a target of the wrong size, an empty mask, ..."""


class _Layout(eqx.Module):
    """How a flat solution vector maps onto the operator's input pytree, and how many rows
    the operator has (static: part of the solver state's structure)."""

    treedef: object = eqx.field(static=True)
    shapes: tuple = eqx.field(static=True)
    rows: int = eqx.field(static=True)

    def unravel(self, x):
        out, start = [], 0
        for shape in self.shapes:
            size = math.prod(shape)
            out.append(x[start:start + size].reshape(shape))
            start += size
        return jax.tree.unflatten(self.treedef, out)


class TallQR(lx.AbstractLinearSolver):
    """Least squares for a tall operator by QR, as `lineax.QR`, in blocks of rows (TSQR).

    The least-squares solvers' linear systems are N x p with N residuals (~50k) and p free
    scalars (a few): one Householder QR of the whole matrix is a sequence of
    matrix-vector products over all N rows, which LAPACK's BLAS splits over threads,
    and on a machine whose cores are busy (its own XLA threads, other processes) those
    threads wait for each other: 30-60 ms a solve where one thread takes 1 ms. QR of
    blocks of BLOCK_ROWS rows (each small enough for BLAS to run on one thread), then QR
    of their stacked R factors, is the same factorisation (backward stable like one QR;
    the solution equal up to rounding) at 1-2 ms on any load. Operators with fewer than
    two blocks of rows go to `lineax.QR`.
    """

    BLOCK_ROWS = 1024

    def init(self, operator, options):
        matrix = operator.as_matrix()
        m, n = matrix.shape
        if m < 2 * self.BLOCK_ROWS or n > self.BLOCK_ROWS // 4:
            return None, lx.QR().init(operator, options)
        structure = jax.tree.leaves(operator.in_structure())
        layout = _Layout(jax.tree.structure(operator.in_structure()), tuple(x.shape for x in structure), m)
        blocks = -(-m // self.BLOCK_ROWS)
        # Zero rows change neither the least-squares solution nor R.
        matrix = jnp.pad(matrix, ((0, blocks * self.BLOCK_ROWS - m), (0, 0)))
        h, taus = jnp.linalg.qr(matrix.reshape(blocks, self.BLOCK_ROWS, n), mode="raw")
        a = jnp.swapaxes(h, -1, -2)  # per block: R on and above the diagonal, reflectors below
        top, top_taus = jnp.linalg.qr(jnp.triu(a[:, :n]).reshape(blocks * n, n), mode="raw")
        return (a, taus, top.mT, top_taus, layout), None

    def compute(self, state, vector, options):
        factors, fallback = state
        if factors is None:
            return lx.QR().compute(fallback, vector, options)
        a, taus, top, top_taus, layout = factors
        blocks, rows, n = a.shape
        # The operator's rows are its output leaves raveled in order (`as_matrix`).
        b = jnp.concatenate([jnp.ravel(x) for x in jax.tree.leaves(vector)])
        b = jnp.pad(b, (0, blocks * rows - layout.rows)).reshape(blocks, rows, 1)
        c = jax.lax.linalg.ormqr(a, taus, b, transpose=True)[:, :n, 0].reshape(blocks * n, 1)
        c = jax.lax.linalg.ormqr(top, top_taus, c, transpose=True)[:n, 0]
        x = jax.scipy.linalg.solve_triangular(top[:n], c, trans="N", unit_diagonal=False)
        return layout.unravel(x), lx.RESULTS.successful, {}

    def transpose(self, state, options):
        raise NotImplementedError("TallQR solves least-squares problems; it has no transpose")

    def conj(self, state, options):
        raise NotImplementedError("TallQR solves real least-squares problems")

    def assume_full_rank(self):
        return True


def make_solver(name: str, rtol: float = 1e-4, atol: float = 1e-6, learning_rate: float = 0.02,
                params: Sequence | None = None):
    """The optimistix solver for a name in `SOLVERS` (the least-squares ones with
    `TallQR` for their linear solves: what `lineax.QR` computes, faster).

    "lm" for free `params` (`Param`s) that hold values of several materials is
    Levenberg-Marquardt with Marquardt's scaling (`fitting._marquardt`): the columns of
    per-material values differ by orders of magnitude (a wall the size of the image, a
    box's edge, a highlight barely seen), where optimistix's damping of every unknown
    alike crawls (the Cornell box with every material free: not converged in 100
    steps). Otherwise optimistix's own, which takes fewer steps on a few comparable
    unknowns (the stress cases of `fitting.suite`: 8 steps against 11 on the baseline).
    """
    if name == "lm":
        if several_materials(params or ()):
            return ScaledLevenbergMarquardt(rtol, atol, TallQR())
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=TallQR())
    if name == "gauss-newton":
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=TallQR())
    if name == "dogleg":
        return optx.Dogleg(rtol=rtol, atol=atol, linear_solver=TallQR())
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if name == "adam":
        return optx.OptaxMinimiser(optax.adam(learning_rate), rtol=rtol, atol=atol)
    raise FitError(f"solver: expected one of {list(SOLVERS)}, got {name!r}")


class Target(eqx.Module):
    """One image to fit, reduced to the pixels that count and padded to a shape bucket.

    Fields:
        scene: the target's shading state (lights, materials, light model, background,
            lighting terms). Its geometry is all in `surface`, so the mesh is dropped and
            the image size set to 1x1: targets of other meshes, cameras and image sizes
            whose pixel counts fall in one bucket then share every compiled solver step.
        surface: the `Surface` at the N fitted pixels, as an (N, 1) image; in gouraud
            shading with only the vertices those pixels use (their count padded too).
        colour: (N, 1, 3) target colours; weight: (N, 1) weights, 0 on the padding;
        pixels: (N,) flat pixel indices (row * W + column, row 0 at the top).
        count: () int, how many of the N are real pixels (the rest repeat one of them with
            weight 0: their residual and its derivatives are exactly 0).
    N is `jaxphong.bucket_size(count)`.
    """

    scene: jp.Scene
    surface: jp.Surface
    colour: jax.Array
    weight: jax.Array
    pixels: jax.Array
    count: jax.Array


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


def check_noise(noise) -> float | None:
    """The stated noise level: None, or a positive finite number (else FitError)."""
    if noise is None:
        return None
    try:
        value = float(noise)
    except (TypeError, ValueError):
        raise FitError(f"noise: expected a number, got {noise!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise FitError(f"noise: must be a positive finite number (a standard deviation in linear units), "
                       f"got {noise!r}")
    return value


def check_max_steps(max_steps) -> int | None:
    """The solver step limit as an int >= 1, or None for the default (`step_limit`); else
    FitError: the one rule of `fit`, its relatives and the command line's --max-steps."""
    if max_steps is None:
        return None
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise FitError(f"max_steps: expected a whole number >= 1, got {max_steps!r}")
    return int(max_steps)


DEFAULT_MAX_STEPS = 100


def step_limit(max_steps: int | None, n_free: int) -> int:
    """The step limit of a fit of `n_free` free values: `max_steps` if given, else
    DEFAULT_MAX_STEPS or twice the number of free values, whichever is more. A
    Levenberg-Marquardt fit needs more steps the more unknowns trade against each other:
    every material of the Cornell box free (72 values) converges at step 103 at 256x256."""
    return max_steps if max_steps is not None else max(DEFAULT_MAX_STEPS, 2 * int(n_free))


def check_starts(starts) -> int:
    """The number of starting points as an int >= 1 (else FitError)."""
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 1:
        raise FitError(f"starts: expected a whole number >= 1, got {starts!r}")
    return int(starts)


def make_target(scene: jp.Scene, image, mask=None, weight=None, *, buckets: bool = True) -> Target:
    """Prepare one target: rasterise once, and decide which pixels count.

    Args:
        scene: the scene the target was taken with (initial guess for the free values).
        image: (H, W, 3) or (H, W, 4) linear colours in [0, 1]; with 4 channels, alpha 0
            marks pixels where the target shows no mesh.
        mask: optional (H, W) bool, pixels to use.
        weight: optional (H, W) float >= 0, per-pixel weights.
        buckets: pad the mesh, the pixel count and (gouraud) the vertex count to
            `jaxphong.bucket_size`, so that problems of similar size share compiled code;
            False uses the exact sizes (each new size compiles anew).

    Raises:
        FitError: on a size mismatch, non-finite values, or an empty set of pixels.

    Rasterising is compiled once per image size and mesh size (bucket), and shared with
    `jaxphong.render`; the pixels are selected on the host, so that another pixel count
    in the same bucket compiles nothing.
    """
    return _make_target(scene, image, mask, weight, buckets, None)


def _make_target(scene: jp.Scene, image, mask, weight, buckets: bool, shared: dict | None) -> Target:
    """`make_target`; `shared`, a dict kept by the caller over several targets, holds the
    visibility of each mesh, camera and image size and the surface at each set of pixels
    already prepared (keyed by their values: `_geometry_key`), so that targets of one
    scene rasterise and gather once."""
    size = jp.bucket_size if buckets else int
    dtype = np.dtype(scene.mesh.vertices.dtype)
    image = check_target(image).astype(dtype)
    if image.shape[:2] != (scene.height, scene.width):
        raise FitError(f"target is {image.shape[1]}x{image.shape[0]} but the scene renders "
                       f"{scene.width}x{scene.height}")
    view_key = None if shared is None else _geometry_key(scene, buckets)
    geometry, vis, coverage = _shared(shared, lambda: view_key, lambda: _visibility(scene, buckets))
    w = coverage.astype(dtype)
    if image.shape[2] == 4:
        w = w * (image[..., 3] > 0)
    for name, extra in (("mask", mask), ("weight", weight)):
        if extra is None:
            continue
        extra = np.asarray(extra, dtype)
        if extra.shape != image.shape[:2]:
            raise FitError(f"{name} is {extra.shape[1]}x{extra.shape[0]}, target is "
                           f"{image.shape[1]}x{image.shape[0]}")
        w = w * (extra > 0 if name == "mask" else np.maximum(extra, 0))
    # Only covered pixels with weight enter the residual: shading the rest would cost
    # time and tell nothing.
    real = np.flatnonzero(w.reshape(-1) > 0).astype(np.int32)
    if real.size == 0:
        raise FitError("no pixel to fit: the mesh, the target's alpha and the mask do not overlap")
    n = size(real.size)
    pixels = np.concatenate([real, np.full(n - real.size, real[0], np.int32)])
    pixel_weight = np.where(np.arange(n) < real.size, w.reshape(-1)[pixels], 0).astype(dtype)
    surface = _shared(shared, lambda: (view_key, scene.shading, pixels.tobytes()),
                      lambda: _surface(scene, geometry, vis, pixels, n, size))
    shading_state = scene.replace(mesh=None, width=1, height=1, mesh_path=None)
    colour = image[..., :3].reshape(-1, 3)[pixels][:, None]
    return Target(shading_state, surface, *jax.device_put([colour, pixel_weight[:, None], pixels,
                                                           np.int32(real.size)]))


def _shared(shared: dict | None, key, compute):
    """`compute()`, or with a `shared` dict the value it holds under `key()` (computed
    and kept there the first time)."""
    if shared is None:
        return compute()
    k = key()
    if k not in shared:
        shared[k] = compute()
    return shared[k]


def _surface(scene: jp.Scene, geometry: jp.Scene, vis, pixels: np.ndarray, n: int, size) -> jp.Surface:
    """The surface a target is shaded on: at `pixels` (n flat indices, top row first),
    and in gouraud shading the vertices they use only."""
    row, col = np.divmod(pixels, scene.width)
    gl_pixels = ((scene.height - 1 - row) * scene.width + col).astype(np.int32)
    at = jp.surface_at(geometry.mesh, geometry.camera, vis, jax.device_put(gl_pixels),
                    scene.width, scene.height, scene.shading)
    # One transfer for all of the surface's arrays.
    (points, normals, corners, pixel_weights, front_facing, covered, view, index) = jax.device_get(
        (at.points, at.normals, at.pixel_vertices, at.pixel_weights, at.front_facing, at.coverage, at.view,
         at.material_index))
    if scene.shading == "gouraud":
        # Light only the vertices the fitted pixels use, numbered afresh in their order
        # (np.unique's result, by marking instead of sorting: linear in the pixels).
        seen = np.zeros(points.shape[0], bool)
        seen[corners.reshape(-1)] = True
        used = np.flatnonzero(seen)
        number = np.zeros(points.shape[0], np.int32)
        number[used] = np.arange(used.size, dtype=np.int32)
        corners = number[corners.reshape(-1)].reshape(n, 1, 3)
        keep = np.concatenate([used, np.full(size(used.size) - used.size, used[0])])
        points, normals = points[keep], normals[keep]
        index = None if index is None else index[keep]
    return jp.Surface(*jax.device_put([points, normals, corners, pixel_weights, front_facing, covered, view]),
                      scene.shading, None if index is None else jax.device_put(index))


def _geometry_key(scene: jp.Scene, buckets: bool) -> tuple:
    """What a target's visibility and surface depend on, by value: the mesh's and the
    camera's arrays (a digest of their bytes, shapes and types), the image size, and
    whether the mesh is padded."""
    digest = hashlib.sha256()
    for x in jax.tree.leaves((scene.mesh, scene.camera)):
        a = np.asarray(x)
        digest.update(f"{a.shape}{a.dtype}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest(), scene.width, scene.height, buckets


def _visibility(scene: jp.Scene, buckets: bool = True):
    """(the scene whose geometry was rasterised: its mesh padded unless `buckets` is off,
    its `Visibility`, the (H, W) bool coverage with row 0 at the top)."""
    geometry = jp.pad_scene(scene) if buckets else scene
    vis, _, _ = jp.visibility_stage(geometry.mesh, geometry.camera, scene.width, scene.height)
    # Visibility is in OpenGL's row order (bottom row first); targets are top row first.
    return geometry, vis, np.flipud(np.asarray(vis.coverage).reshape(scene.height, scene.width))


def _residual(clamped, colour_unclamped, target, weight):
    high = target >= 1.0
    low = target <= 0.0
    r = jnp.where(high, jnp.minimum(colour_unclamped - 1.0, 0.0),
                  jnp.where(low, jnp.maximum(colour_unclamped, 0.0), clamped - target))
    return r * jnp.sqrt(weight)[..., None]


class Problem(eqx.Module):
    """Free parameters shared by several targets. `params` is static structure."""

    targets: list
    params: tuple = eqx.field(static=True)

    def natural(self, u: jax.Array) -> list[jax.Array]:
        """Unconstrained vector -> per-parameter values in scene units."""
        out, start = [], 0
        for p in self.params:
            n = len(p.components)
            out.append(from_unconstrained(p, u[start:start + n]))
            start += n
        return out

    def scene_with(self, scene: jp.Scene, values: Sequence[jax.Array], index: int | None = None) -> jp.Scene:
        """`scene` with the free parameters set to `values` (scene units); a per-target
        parameter (an exposure) only in the scene of target `index`."""
        for p, v in zip(self.params, values):
            if p.target is None or p.target == index:
                scene = p.set(scene, v)
        return scene

    def residuals_natural(self, values) -> jax.Array:
        parts = []
        for i, t in enumerate(self.targets):
            scene = self.scene_with(t.scene, values, i)
            # Both images from one lighting evaluation: in gouraud shading OpenGL clamps
            # each vertex's colour before interpolating, so where a vertex saturates
            # clip(unclamped) is not the image.
            clamped, colour = jp.shade_scene_both(scene, t.surface)
            parts.append(_residual(clamped[..., :3], colour[..., :3], t.colour, t.weight).ravel())
        return jnp.concatenate(parts)

    def residuals(self, u, args=None) -> jax.Array:
        return _residuals(self, u)

    def initial(self) -> jax.Array:
        return jnp.concatenate([to_unconstrained(p, p.get(self.targets[0].scene)) for p in self.params])

    @property
    def n_pixels(self) -> int:
        """Fitted pixels over all targets (without the padding)."""
        return sum(int(t.count) for t in self.targets)

    @property
    def n_residuals(self) -> int:
        """Residual channels (RGB of each fitted pixel), at least 1: the RMSE's denominator."""
        return max(self.n_pixels * 3, 1)


@jax.jit
def _residuals(problem: Problem, u: jax.Array) -> jax.Array:
    # A jit inside the solver's programs: the solver evaluates the residual (and its
    # derivatives) several times a step, and JAX traces a jitted function once per input
    # shape, so each later use reuses that trace (less tracing in a new process).
    return problem.residuals_natural(problem.natural(u))


@dataclasses.dataclass
class FitResult:
    """What a fit found, and how much to trust it.

    status: "converged", "max_steps" (hit the step limit), "diverged" (non-finite or a
        loss above the start) or "failed" (the solver stopped with an error; see message).
    message: a human-readable reason.
    steps: solver steps taken.
    seconds: wall time of the solve loop, less the compilation in it.
    compile_seconds: wall time of XLA compiling during the call (or loading compiled
        programs from the persistent cache, `jaxphong.enable_cache`): visibility, the
        solver's step, the identifiability Jacobian. 0 when everything was compiled before.
    trace_seconds: wall time of JAX tracing and lowering during the call (not kept on
        disk: a new process pays it even when the cache has the compiled programs).
    rmse: root mean square residual over fitted pixel channels, at the result.
    n_residuals: how many pixel channels the residual has.
    initial_rmse: the same at the initial guess.
    params: name -> value(s) in scene units (RGB for colours).
    stderr: name -> Gauss-Newton standard errors, sqrt(diag(sigma^2 (J^T J)^-1)), with
        sigma^2 = SSR / (n - p), or the stated noise^2 where that is larger; inf for a
        value the images do not constrain at all.
    singular_values: of the Jacobian with columns scaled to relative changes, descending.
    unidentified: parameters (or "a ~ b" combinations) the images do not determine, at a
        noise level of max(sigma, NOISE_FLOOR); see `identifiability`. Values of a scene
        of several materials are named once per material ("materials.floor: specular,
        shininess (its highlight is not seen)"; `fitting._unidentified`).
    warnings: what else makes the result doubtful even when the solver converged: a
        residual well above the noise level (the model does not explain the images), a
        parameter pinned at a bound of its range.
    scenes: the fitted scenes, one per target: the given scenes with the fitted values,
        their `terms` with those the free parameters need added.
    selection: with free="auto", one entry per model tried (see `fitting.select_model`).
    setup_seconds: wall time of building the problem before the solve: resolving the
        free parameters and each target's visibility (run once), less compilation.
    report_seconds: wall time after the solve: the identifiability report and warnings,
        less compilation (the Jacobian comes from the least-squares solvers' last state
        when that is at the best point, else it is computed afresh).
        A fit's whole wall time is setup + seconds + report + compile + trace.
    free, solver, noise, max_steps: what was asked for (the free parameters by name, as
        resolved: "kd" is "material.diffuse"), so that the fit can be repeated.
    starts: how many starting points were fitted (`fit(..., starts=K)`); the result is
        the best of them.
    starts_agreeing: how many of the starts reached the best one's values (each
        component within `fitting.fit_multistart`'s `agree`, relative), the best
        included; None for a fit from one start. 1 of several comes with a warning.
    start_rmse: each start's final RMSE (NaN where it diverged or failed), in start
        order (start 0 is the scenes' own guess); empty for one start.
    start_status: each start's status; empty for one start.
    best_start: which start the result is (0 for one start).
    setup_error: with `fitting.fit_many`, why a problem could not be set up (its inputs:
        an empty mask, a target of the wrong size...; status "failed", no step taken);
        None for every result of a solve.
    sources: per target read from a file (`fitting.read_target`, or a path given to
        `fit`), how it was read: path, format, bits, encoding, why that encoding, EXIF
        orientation; empty for a fit of linear arrays.
    tone_curve: the tone-curve check after the fit. For targets read from files, the
        candidate encodings compared by a linearised refit: "assumed", "fits" (the best),
        "chi2_assumed", "chi2_fits", "channels", "flagged" (then a warning names the
        encoding that fits). For arrays, the power law target ~ fit^p: "exponent", the
        sums of squares "ssr" (p = 1) and "ssr_curve", "chi2", "flagged". None where it
        could not be run.
    losses: the sum of squared residuals at the start and after each solver step (what
        `fitting.plot_fit` draws); empty where the steps were not kept (`fit_many`'s
        batches, several starts).

    `ok` is the one flag to trust: converged, every parameter determined, no warning.
    """

    status: str
    message: str
    steps: int
    seconds: float
    compile_seconds: float
    rmse: float
    n_residuals: int
    initial_rmse: float
    params: dict
    stderr: dict
    singular_values: list
    unidentified: list
    warnings: list
    scenes: list
    selection: list = dataclasses.field(default_factory=list)
    setup_seconds: float = 0.0
    report_seconds: float = 0.0
    trace_seconds: float = 0.0
    free: list = dataclasses.field(default_factory=list)
    solver: str = "lm"
    noise: float | None = None
    max_steps: int = DEFAULT_MAX_STEPS
    starts: int = 1
    starts_agreeing: int | None = None
    start_rmse: list = dataclasses.field(default_factory=list)
    start_status: list = dataclasses.field(default_factory=list)
    best_start: int = 0
    setup_error: str | None = None
    sources: list = dataclasses.field(default_factory=list)
    tone_curve: dict | None = None
    losses: list = dataclasses.field(default_factory=list)

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    @property
    def ok(self) -> bool:
        return self.converged and not self.unidentified and not self.warnings


def _init_state(solver, problem, u):
    fn = _solver_fn(solver, problem)
    value = fn(u, None)[0]  # the residual vector, or half its sum of squares (a minimiser)
    state = solver.init(fn, u, None, {}, jax.ShapeDtypeStruct(value.shape, value.dtype), None, frozenset())
    return state, (2 * value if value.ndim == 0 else jnp.sum(value * value))


def _init_parts(solver, problem, u):
    state, loss = _init_state(solver, problem, u)
    return (loss, *jax.tree.leaves(eqx.filter(state, eqx.is_array)))


def _init(solver, problem, u):
    """The solver's state at `u` (its arrays, a tuple) and the sum of squared residuals
    there, in one program (kept: see `jaxphong._kept`)."""
    loss, *state = kept_call("fit-init", _init_parts, solver, problem, u)
    return tuple(state), loss


def _state(solver, problem, u, state_arrays):
    # The state travels between steps as its arrays alone (so that a kept program needs no
    # Python structure from the host); its structure comes from tracing init abstractly.
    template = eqx.filter_eval_shape(_init_state, solver, problem, u)[0]
    shapes, fixed = eqx.partition(template, lambda x: isinstance(x, jax.ShapeDtypeStruct))
    return eqx.combine(jax.tree.unflatten(jax.tree.structure(shapes), state_arrays), fixed)


def _step_parts(solver, problem, u, state_arrays):
    state = _state(solver, problem, u, state_arrays)
    fn = _solver_fn(solver, problem)
    new_u, new_state, _ = solver.step(fn, u, None, {}, state, frozenset())
    done, result = solver.terminate(fn, u, None, {}, new_state, frozenset())
    result = optx.RESULTS.where(jnp.all(jnp.isfinite(new_u)), result, optx.RESULTS.nonfinite)
    # The least-squares solvers hold the residual at the point they return (their last
    # accepted one); a minimiser's state has only the loss, so it is evaluated again.
    r = new_state.f_info.residual if isinstance(solver, optx.AbstractGaussNewton) else problem.residuals(new_u)
    # Whether the solver kept u (a rejected step) and whether it succeeded, computed here:
    # an eager comparison after the call would be one more dispatch (and in a new process
    # one more compiled program) per step.
    return (new_u, done, *jax.tree.leaves(result), result == optx.RESULTS.successful, jnp.sum(r * r),
            jnp.array_equal(new_u, u), *jax.tree.leaves(eqx.filter(new_state, eqx.is_array)))


_RESULT_TREE = jax.tree.structure(optx.RESULTS.successful)


def _step(solver, problem, u, state):
    """One solver step: (new u, new state, done, result, succeeded, loss, kept u)."""
    new_u, done, result, succeeded, loss, kept, *state = kept_call("fit-step", _step_parts, solver, problem,
                                                                   u, tuple(state))
    return new_u, tuple(state), done, jax.tree.unflatten(_RESULT_TREE, [result]), succeeded, loss, kept


def _state_jacobian_parts(solver, problem, u, state_arrays):
    # A least-squares solver's state holds the Jacobian in the unconstrained u at the point
    # it returned; in scene units its columns are divided by d value / d u (elementwise
    # transforms: a diagonal). Where that derivative is tiny the quotient is not to be
    # trusted, and the caller computes the Jacobian afresh.
    jac_u = _state(solver, problem, u, state_arrays).f_info.jac.as_matrix()
    flat = lambda v: jnp.concatenate([jnp.ravel(x) for x in problem.natural(v)])
    dvalue = jax.jacfwd(flat)(u)
    slope = jnp.diagonal(dvalue)
    usable = (jnp.all(dvalue == jnp.diag(slope)) & jnp.all(jnp.isfinite(slope))
              & jnp.all(jnp.abs(slope) >= 1e-20))
    return jac_u / jnp.where(usable, slope, 1), usable


def _state_jacobian(solver, problem, u, state):
    """d residuals / d parameters in scene units at `u`, the point `state` was returned
    with, from the Jacobian in the state; None where it cannot be used."""
    if not isinstance(solver, optx.AbstractGaussNewton):
        return None
    jac, usable = jax.device_get(kept_call("fit-state-jacobian", _state_jacobian_parts, solver, problem, u,
                                           tuple(state)))
    return jac if usable else None


def _loss(problem, u):
    return kept_call("fit-loss", lambda problem, u: (jnp.sum(problem.residuals(u) ** 2),), problem, u)[0]


def _initial(problem):
    return kept_call("fit-initial", lambda problem: (problem.initial(),), problem)[0]


def _natural(problem, u):
    return list(kept_call("fit-natural", lambda problem, u: tuple(problem.natural(u)), problem, u))


class _CompileClock:
    """The spans of time JAX spends, in this process, tracing and lowering (`trace`) and
    compiling with XLA or loading from the persistent cache (`compile`), from its
    monitoring events (start and end of each).

    Spans nest (a jitted function traced inside another; a constant computed, so
    compiled, while tracing): `_Parts` counts the union of all spans, and of that the
    union of the compile spans as compilation, the rest as tracing.
    """

    _KINDS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
              "/jax/core/compile/jaxpr_to_mlir_module_duration": "trace",
              "/jax/core/compile/backend_compile_duration": "compile"}
    spans: list = []
    _listening = False

    @classmethod
    def _record(cls, event: str, start: float, end: float, **_) -> None:
        kind = cls._KINDS.get(event)
        if kind is not None:
            cls.spans.append((kind, start, end))

    @classmethod
    def start(cls) -> int:
        """Listen (on first use, not at import: importing changes nothing); the index of
        the next span."""
        if not cls._listening:
            jax.monitoring.register_event_time_span_listener(cls._record)
            cls._listening = True
        return len(cls.spans)


def _union(spans) -> float:
    total, reach = 0.0, -np.inf
    for start, end in sorted(spans):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


class _Parts:
    """Wall time of consecutive parts of a call, less the tracing and compilation in them
    (which are summed apart, in `trace` and `compile`)."""

    def __init__(self):
        self.first = _CompileClock.start()
        self.wall = time.perf_counter()
        self.trace = self.compile = 0.0

    def lap(self) -> float:
        now = time.perf_counter()
        spans = _CompileClock.spans[self.first:]
        busy = _union([(a, b) for _, a, b in spans])
        compiling = _union([(a, b) for kind, a, b in spans if kind == "compile"])
        self.compile += compiling
        self.trace += busy - compiling
        wall, self.wall, self.first = now - self.wall, now, len(_CompileClock.spans)
        return max(wall - busy, 0.0)


def _solver_fn(solver, problem):
    if isinstance(solver, optx.AbstractMinimiser):
        return lambda u, args: (0.5 * jnp.sum(problem.residuals(u) ** 2), None)
    return lambda u, args: (_residuals_jacobian_kept(u, problem=problem), None)


@eqx.filter_custom_jvp
def _residuals_jacobian_kept(u, *, problem):
    """`problem.residuals(u)`, whose linearisation keeps the Jacobian itself.

    The least-squares solvers linearise the residual at each point (`jax.linearize`) and
    then materialise the linear map as an N x p matrix for the QR, p tangents through
    it. Linearised as it is, the map would carry every intermediate array of the
    shading (~100 arrays, 2M numbers, in and out of each step) and its p tangents would
    run apart from the evaluation. Here its derivative rule computes the value and the
    p columns together (forward mode, the same arithmetic), so the linear map is a
    product with the stored N x p matrix, and materialising it is exact.
    """
    return problem.residuals(u)


@_residuals_jacobian_kept.def_jvp
def _residuals_jacobian_kept_jvp(primals, tangents, *, problem):
    (u,), (du,) = primals, tangents
    value, jac = _value_and_jacobian(problem.residuals, u)
    return value, None if du is None else jac @ du


def _value_and_jacobian(f, u):
    """(f(u), d f / d u) by forward mode, for a vector u."""
    basis = jnp.eye(u.shape[0], dtype=u.dtype)
    value, columns = jax.vmap(lambda t: jax.jvp(f, (u,), (t,)), out_axes=(None, -1))(basis)
    return value, columns


def fit(scenes, targets, free, *, solver: str = "lm", max_steps: int | None = None, masks=None,
        weights=None, rtol: float = 1e-4, atol: float = 1e-6, learning_rate: float = 0.02,
        noise: float | None = None, coarse_to_fine: bool = False, simplify: bool = True,
        buckets: bool = True, callback: Callable | None = None, starts: int = 1, seed: int = 0,
        encoding="auto") -> FitResult:
    """Fit free material/light parameters to one or more target images.

    Args:
        scenes: a `Scene` or a list of them, one per target; their values of the free
            parameters are the initial guess (taken from the first scene, and shared).
        targets: one per scene: (H, W, 3|4) arrays in [0, 1] (linear framebuffer values
            unless `encoding` says otherwise), image file paths, or `TargetImage`s
            (`fitting.read_target`); a file's target brings its noise (see `noise`).
        free: names ("kd,ks,shininess,attenuation", "lights[0].position", ...), or "auto"
            for the smallest model the images support (`fitting.select_model`).
        solver: "lm" (Levenberg-Marquardt, default), "gauss-newton", "dogleg", "bfgs", "adam".
        max_steps: solver step limit; default (None) 100, or twice the number of free
            values when that is more (`step_limit`).
        masks: optional (default None): per target an (H, W) boolean image of the pixels
            to fit (a list, one per target; one array for a single scene).
        weights: optional (default None): per target an (H, W) image of each pixel's
            weight in the sum of squares, as `masks`.
        rtol: optimistix's relative tolerance (on the parameters and the loss, in the
            unconstrained form).
        atol: optimistix's absolute tolerance, likewise.
        learning_rate: Adam's learning rate (only "adam").
        noise: the images' noise standard deviation, if known (linear units); default
            NOISE_FLOOR, half an 8-bit step; for targets read from files, the RMS over the
            fitted pixels of the noise their quantisation leaves (`TargetImage.noise_map`).
            A residual RMSE above MAX_RMSE_OVER_NOISE times it (at least NOISE_FLOOR) is
            reported in `warnings`.
        simplify: compile only the lighting terms the scenes use or the free parameters
            can reach (`jaxphong.simplify`); False compiles the whole equation.
        buckets: pad mesh, pixel and vertex counts to `jaxphong.bucket_size` (default),
            so that a fit of another mesh or camera of similar size reuses the compiled
            solver; the padding changes no value. False compiles for the exact sizes:
            up to ~1.5x less work a step, but every new size compiles anew.
        coarse_to_fine: first fit at a quarter (or half) of the resolution, on block
            averages of the targets, then refine at full resolution from there. Applies
            when width and height divide by the factor and the coarse image keeps at
            least COARSE_MIN_SIZE pixels a side; otherwise one full-resolution fit.
        callback: called after each step as callback(step, loss, step_size, values) where
            values maps names to current values; may raise KeyboardInterrupt to stop.
        starts: how many starting points (>= 1). Above 1, the scenes' own guess and
            starts - 1 points spread over each free value's plausible range (a Latin
            hypercube seeded by `seed`) are each fitted, and the best is returned with
            `starts` and `starts_agreeing` set (`fitting.fit_multistart`). With
            free="auto", every model the selection tries is fitted from `starts`
            points. Not with coarse_to_fine or a callback.
        seed: the spread starts' seed (only with starts > 1).
        encoding: how the targets' values map to linear light: "auto" (files: as
            `fitting.read_target` decides; arrays: linear), "linear", "srgb" or a gamma
            (2.2). Applies to paths and arrays; a `TargetImage` was decoded when read.

    Returns:
        `FitResult`. A KeyboardInterrupt during the solve ends it early with status
        "interrupted" and the best parameters seen so far.

    Raises:
        FitError: on inputs that cannot work (see `make_target`), starts or max_steps < 1.
        ParameterError: on free-parameter names that are unknown, empty or name what
            the scenes lack.
    """
    noise = check_noise(noise)
    from . import _photo
    prepared = _photo.prepare(scenes, targets, encoding, masks, noise)
    if prepared is not None:  # targets read from files or decoded: fitted as linear arrays
        if isinstance(scenes, jp.Scene) and weights is not None:
            weights = [weights]
        result = fit(prepared.scenes, prepared.targets, free, solver=solver, max_steps=max_steps,
                     masks=prepared.masks, weights=weights, rtol=rtol, atol=atol, learning_rate=learning_rate,
                     noise=prepared.noise, coarse_to_fine=coarse_to_fine, simplify=simplify, buckets=buckets, callback=callback,
                     starts=starts, seed=seed)
        return _photo.finish(result, prepared, weights)
    starts = check_starts(starts)
    max_steps = check_max_steps(max_steps)
    if starts > 1 and (coarse_to_fine or callback):
        raise FitError("starts > 1 fits several starting points: not with coarse_to_fine or a callback")
    if isinstance(free, str) and free.strip() == "auto":
        from ._select import select_model
        if isinstance(scenes, jp.Scene):  # one scene: its mask and weight as select_model's lists
            scenes, targets = [scenes], [targets]
            masks = None if masks is None else [masks]
            weights = None if weights is None else [weights]
        more = {"starts": starts, "seed": seed} if starts > 1 else {}
        return select_model(scenes, targets, noise=noise, solver=solver, max_steps=max_steps, masks=masks,
                            weights=weights, rtol=rtol, atol=atol, learning_rate=learning_rate,
                            callback=callback, **more)
    split_names(free)  # a stray comma is refused before anything compiles
    if isinstance(scenes, jp.Scene):
        scenes, targets = [scenes], [targets]
        masks = None if masks is None else [masks]
        weights = None if weights is None else [weights]
    if coarse_to_fine:
        return _coarse_to_fine(scenes, targets, free, masks=masks, weights=weights, solver=solver,
                               max_steps=max_steps, rtol=rtol, atol=atol, learning_rate=learning_rate,
                               noise=noise, simplify=simplify, buckets=buckets, callback=callback)
    if len(scenes) != len(targets):
        raise FitError(f"{len(scenes)} scenes but {len(targets)} targets")
    if starts > 1:
        from ._many import fit_multistart
        return fit_multistart(scenes, targets, free, starts=starts, seed=seed, masks=masks, weights=weights,
                              solver=solver, max_steps=max_steps, rtol=rtol, atol=atol,
                              learning_rate=learning_rate, noise=noise, simplify=simplify, buckets=buckets)
    parts = _Parts()
    problem, scenes = _problem(scenes, targets, free, masks, weights, simplify, buckets)
    opt = make_solver(solver, rtol, atol, learning_rate, problem.params)
    u0 = _initial(problem)
    max_steps = step_limit(max_steps, np.size(u0))
    setup_seconds = parts.lap()
    run = _run(opt, problem, u0, max_steps, parts, callback, noise)
    return _result(opt, problem, scenes, run, parts, setup_seconds, solver=solver, noise=noise,
                   max_steps=max_steps)


def stalled(best_losses: Sequence[float], noise: float) -> bool:
    """Whether a fit has stalled (see STALL_STEPS): `best_losses` the lowest sum of squares
    seen before each step and after it (loss0 first), `noise` the level (linear units)."""
    if len(best_losses) <= STALL_STEPS:
        return False
    drop = best_losses[-STALL_STEPS - 1] - best_losses[-1]
    return drop < noise ** 2 and (drop < STALL_RTOL * best_losses[-1] or best_losses[-1] < noise ** 2)


STALLED = (f"converged: the sum of squares fell by less than the noise variance over the last {STALL_STEPS} "
           "steps (what further steps change, the images do not determine)")


@dataclasses.dataclass
class _Run:
    """`fit`'s solver loop at its end, for one problem from one start.

    best_u: (p,) unconstrained values of the lowest loss seen; last_u and state: the
    point the solver's last state was returned with, and that state's arrays (None
    before a first step); interrupted: the loop ended on a KeyboardInterrupt.
    """

    status: str
    message: str
    steps: int
    loss0: float
    best_u: jax.Array
    best_loss: float
    last_u: jax.Array | None
    state: tuple
    seconds: float
    interrupted: bool = False
    losses: list = dataclasses.field(default_factory=list)  # the sum of squares at the start, then each step


def _run(opt, problem: Problem, u0, max_steps: int, parts: "_Parts", callback: Callable | None = None,
         noise: float | None = None) -> _Run:
    """`fit`'s solver loop for a prepared problem from the unconstrained start `u0` (p,),
    `noise` the images' stated level (for the stall rule, `stalled`). A KeyboardInterrupt
    ends it with status "interrupted" (and `interrupted` set)."""
    state, loss0 = _init(opt, problem, u0)
    loss0 = float(loss0)
    u, best_u, best_loss = u0, u0, loss0
    steps, status, message = 0, "max_steps", f"stopped after {max_steps} steps without converging"
    # The sum of squares that float rounding of the colours alone leaves (colours <= 1):
    # below it, a trust-region solver's rejected steps cannot lower the loss, and waiting
    # for its shrinking radius to meet rtol/atol only costs steps (spot, LM: 11 of 19).
    n_res = problem.n_residuals
    rounding_floor = n_res * (16 * float(jnp.finfo(u0.dtype).eps)) ** 2
    rejected = 0
    losses = [loss0]
    last_u = None  # the u the current state was returned with
    interrupted = False
    # The stall rule judges steps that model the residual (least squares): a minimiser's
    # slow stretch (Adam's fixed learning rate) says nothing about being near a minimum.
    history = [loss0] if isinstance(opt, optx.AbstractGaussNewton) else None
    level = max(noise or 0.0, NOISE_FLOOR)
    try:
        while steps < max_steps:
            new_u, state, done, result, succeeded, loss, kept = _step(opt, problem, u, state)
            last_u = new_u
            steps += 1
            # One transfer for the step's scalars (each float() or bool() waits on its own).
            done, result, succeeded, loss, kept = jax.device_get((done, result, succeeded, loss, kept))
            loss, succeeded = float(loss), bool(succeeded)
            losses.append(loss)
            rejected = rejected + 1 if bool(kept) else 0
            if rejected >= 2 and best_loss <= rounding_floor and succeeded:
                status, message = "converged", "converged (to float rounding: further steps are rejected)"
                break
            if np.isfinite(loss) and loss <= best_loss:
                best_u, best_loss = new_u, loss
            if callback is not None:
                callback(steps, loss, float(jnp.linalg.norm(new_u - u)),
                         _named(problem, _natural(problem, new_u)))
            u = new_u
            if not succeeded:
                text = optx.RESULTS[result] or "solver error"
                status = "diverged" if result in (optx.RESULTS.nonfinite, optx.RESULTS.nonlinear_divergence) else "failed"
                message = text
                break
            if bool(done):
                status, message = "converged", "converged"
                break
            if history is not None:
                history.append(best_loss)
                if stalled(history, level):
                    status, message = "converged", STALLED
                    break
    except KeyboardInterrupt as e:
        keep(e)  # (see `fitting._interrupts.keep`)
        status, message, interrupted = "interrupted", f"interrupted after {steps} steps", True
    seconds = parts.lap()
    if not np.isfinite(best_loss) or best_loss > loss0 * (1 + 1e-6):
        status, message = "diverged", "the loss never went below its starting value"
    return _Run(status, message, steps, loss0, best_u, best_loss, last_u, state, seconds, interrupted, losses)


def _result(opt, problem: Problem, scenes: list, run: _Run, parts: "_Parts", setup_seconds: float, *,
            solver: str, noise: float | None, max_steps: int) -> FitResult:
    """The `FitResult` of a finished `_run`: the report at its best values (`parts`: the
    call's clock, its compile and trace totals read here)."""
    values = _natural(problem, run.best_u)
    n_res = problem.n_residuals
    fields = dict(status=run.status, message=run.message, steps=run.steps, seconds=run.seconds,
                  best_loss=run.best_loss, loss0=run.loss0, setup_seconds=setup_seconds, solver=solver,
                  noise=noise, max_steps=max_steps, losses=run.losses)
    try:
        # A least-squares solver's last state holds the Jacobian at the point it returned,
        # which is the best point unless the loop ended elsewhere (interrupted, diverged):
        # there the report needs no Jacobian of its own.
        jac = None
        if run.last_u is not None and np.array_equal(np.asarray(run.last_u), np.asarray(run.best_u)):
            jac = _state_jacobian(opt, problem, run.last_u, run.state)
        if jac is None:
            report = identifiability(problem, values, run.best_loss, n_res, noise)
        else:
            flat = np.concatenate([np.ravel(np.asarray(v)) for v in values])
            report = _identifiability_of(problem, flat, [int(np.size(v)) for v in values], jac, run.best_loss,
                                         n_res, noise)
        return _assemble(problem, scenes, values, report, parts, **fields)
    except KeyboardInterrupt as e:
        # Interrupted in the report (its Jacobian or checks may compile for seconds): the
        # solve's values still come back, without standard errors or checks.
        keep(e)
        unknown = {p.name: [math.inf] * int(np.size(v)) for p, v in zip(problem.params, values)}
        report = {"stderr": unknown, "singular_values": [], "unidentified": []}
        fields.update(status="interrupted", message=f"interrupted in the report after {run.steps} steps: the "
                                                    "values are the solve's, without standard errors")
        return _assemble(problem, scenes, values, report, parts, checks=False, **fields)


def _assemble(problem: Problem, scenes: list, values: list, report: dict, parts: "_Parts", *, best_loss: float,
              loss0: float, compile_before: float = 0.0, trace_before: float = 0.0, checks: bool = True,
              **fields) -> FitResult:
    """The `FitResult` of a solved problem at its best `values` (scene units), with its
    identifiability `report`: RMSEs, warnings, the fitted scenes, the named values.
    `parts` is the call's clock (its compile and trace totals, plus `compile_before` and
    `trace_before`, are the result's); `checks`: a photograph's (`fitting._tone`);
    `fields`: status, message, steps, seconds, setup_seconds, solver, noise, max_steps."""
    n_res = problem.n_residuals
    rmse = float(np.sqrt(best_loss / n_res))
    warnings = _warnings(problem, values, rmse, max(fields["noise"] or 0.0, NOISE_FLOOR))
    fitted = [problem.scene_with(s, values, i) for i, s in enumerate(scenes)]
    tone = None
    if checks:
        from . import _tone  # checks a photograph needs: a tone curve, values no material has
        tone, tone_warnings = _tone.tone_warning(problem, values, max(fields["noise"] or 0.0, NOISE_FLOOR))
        warnings += tone_warnings + _tone.implausible(problem, values, fitted[0])
    report_seconds = parts.lap()
    return FitResult(
        compile_seconds=compile_before + parts.compile, trace_seconds=trace_before + parts.trace,
        rmse=rmse, n_residuals=n_res, initial_rmse=float(np.sqrt(loss0 / n_res)),
        params=_named(problem, values), stderr=report["stderr"],
        singular_values=report["singular_values"], unidentified=report["unidentified"],
        warnings=warnings, scenes=fitted, report_seconds=report_seconds, tone_curve=tone,
        free=[p.name for p in problem.params], **fields)


COARSE_MIN_SIZE = 48


def _coarse_factor(height: int, width: int) -> int:
    for f in (4, 2):
        if height % f == 0 and width % f == 0 and min(height, width) // f >= COARSE_MIN_SIZE:
            return f
    return 1


def _block_mean(x: np.ndarray, f: int) -> np.ndarray:
    h, w = x.shape[:2]
    return x.reshape(h // f, f, w // f, f, *x.shape[2:]).mean(axis=(1, 3))


def _coarse_to_fine(scenes, targets, free, *, masks, weights, **kwargs) -> FitResult:
    """`fit` at a lower resolution, then at full resolution from its result."""
    f = _coarse_factor(scenes[0].height, scenes[0].width)
    if f == 1 or any((s.height, s.width) != (scenes[0].height, scenes[0].width) for s in scenes):
        return fit(scenes, targets, free, masks=masks, weights=weights, **kwargs)
    small_scenes, small_targets, small_masks = [], [], []
    for i, (s, t) in enumerate(zip(scenes, targets)):
        t = np.asarray(t, np.float64)
        # Only blocks the mesh covers entirely (in the full-resolution render, in the
        # target's alpha, and in the mask) count: an edge block mixes in the background.
        full = _visibility(s)[2].astype(np.float64)
        if t.shape[2] == 4:
            full = full * (t[..., 3] > 0)
        if masks and masks[i] is not None:
            full = full * (np.asarray(masks[i]) > 0)
        small_masks.append(_block_mean(full, f) >= 1.0)
        small_targets.append(_block_mean(t[..., :3], f))
        small_scenes.append(s.replace(width=s.width // f, height=s.height // f))
    quiet = {k: v for k, v in kwargs.items() if k != "callback"}
    coarse = fit(small_scenes, small_targets, free, masks=small_masks, **quiet)
    refined_start = [r.replace(width=s.width, height=s.height) for r, s in zip(coarse.scenes, scenes)]
    fine = fit(refined_start, targets, free, masks=masks, weights=weights, **kwargs)
    fine.steps += coarse.steps
    fine.seconds += coarse.seconds
    fine.compile_seconds += coarse.compile_seconds
    fine.trace_seconds += coarse.trace_seconds
    fine.setup_seconds += coarse.setup_seconds
    fine.report_seconds += coarse.report_seconds
    fine.initial_rmse = fit_rmse_at(scenes, targets, free, masks, weights)
    fine.message += f" (after {coarse.steps} steps at {small_scenes[0].width}x{small_scenes[0].height}, {coarse.status})"
    return fine


def _problem(scenes, targets, free, masks=None, weights=None, simplify=True,
             buckets=True, shared: dict | None = None) -> tuple[Problem, list]:
    """The `Problem` `fit` solves (free parameters resolved in every scene, targets made),
    and the scenes to put the fitted values in: the given ones, their `terms` with those
    of the free parameters added (the problem lights `simplify`'d copies).
    `shared`: see `_make_target` (problems prepared together share their setup)."""
    masks = masks or [None] * len(scenes)
    weights = weights or [None] * len(scenes)
    params = tuple(resolve(free, scenes[0]))
    for s in scenes[1:]:
        resolve(free, s)  # every scene must have every free parameter
    if any(p.owner == "exposure" for p in params):  # a gain per target after the first, applied last
        params = tuple(p for p in params if p.owner != "exposure") + tuple(exposures(len(scenes)))
    # Compile only the lighting terms the scenes use or the free parameters can reach.
    keep = terms_for(params)
    fitted = [jp.simplify(s, keep=keep) if simplify else s.replace(terms=jp.Terms()) for s in scenes]
    problem = Problem([_make_target(s, t, m, w, buckets, shared)
                       for s, t, m, w in zip(fitted, targets, masks, weights)], params)
    n_free, n_res = sum(len(p.components) for p in params), problem.n_residuals
    if n_res <= n_free:
        # With no more residuals than unknowns the least-squares problem has a family of
        # exact solutions (and no noise estimate): whatever a solver returned would look
        # converged and perfectly determined.
        raise FitError(f"{problem.n_pixels} fitted pixel(s) give {n_res} residuals for {n_free} free "
                       f"scalars ({', '.join(p.name for p in params)}); a fit needs more residuals than "
                       "unknowns: a larger mask or image, or fewer free parameters")
    # The result's scenes are the caller's, with the terms the free parameters need added:
    # simplified terms would be another static field, so rendering a fitted scene would
    # compile programs that its guess already compiled.
    return problem, [s.replace(terms=s.terms.union(keep)) for s in scenes]


def fit_rmse_at(scenes, targets, free, masks=None, weights=None) -> float:
    """The RMSE of the residual `fit` would minimise, at the scenes' current values."""
    problem, _ = _problem(scenes, targets, free, masks, weights)
    return float(np.sqrt(float(_loss(problem, _initial(problem))) / problem.n_residuals))


def _warnings(problem, values, rmse: float, noise: float) -> list[str]:
    out = []
    if rmse > MAX_RMSE_OVER_NOISE * noise:
        out.append(f"residual RMSE {rmse:.3g} is {rmse / noise:.1f}x the noise level {noise:.3g}: "
                   "the model does not explain the images (wrong shading or specular model, "
                   "wrong mesh or lights, a poor local minimum, or noisier images than stated: "
                   "pass noise=)")
    for p, v in zip(problem.params, values):
        if p.transform == "logit128" and float(np.max(np.asarray(v))) > 0.99 * MAX_SHININESS:
            out.append(f"{p.name} = {float(np.max(np.asarray(v))):.4g} is at OpenGL's limit {MAX_SHININESS:g}: "
                       "the highlight is sharper than the model can express")
    return out


def _named(problem, values) -> dict:
    return {p.name: np.asarray(v, np.float64).tolist() for p, v in zip(problem.params, values)}


def _jacobian_parts(problem, flat, sizes):
    def res(x):
        parts, start = [], 0
        for p, n in zip(problem.params, sizes):
            parts.append(x[start:start + n])
            start += n
        return problem.residuals_natural(parts)
    return (jax.jacfwd(res)(flat),)


def _jacobian(problem, flat, sizes):
    """d residuals / d parameters in scene units, (n_residuals, n_parameters)."""
    return kept_call("fit-jacobian", _jacobian_parts, problem, flat, tuple(int(n) for n in sizes))[0]


# Rows per block of `_r_factor`: few enough that BLAS runs each block's QR on one thread.
QR_BLOCK_ROWS = 1024


def _r_factor(a: np.ndarray) -> np.ndarray:
    """The p x p R of a QR of a tall N x p matrix, in float64: R^T R = a^T a, and a and R
    have the same singular values and right singular vectors.

    In blocks of rows (the R of each block, then of their stack): for N ~ 50k, LAPACK's QR
    or SVD of the whole matrix runs its matrix-vector products over threads that, on busy
    cores, wait for each other (20-80 ms); the blocks take a few ms on any load.
    """
    m, n = a.shape
    if m < 2 * QR_BLOCK_ROWS or n > QR_BLOCK_ROWS // 4:
        return np.linalg.qr(np.asarray(a, np.float64), mode="r")
    blocks = -(-m // QR_BLOCK_ROWS)
    padded = np.zeros((blocks * QR_BLOCK_ROWS, n), np.float64)  # zero rows leave R as it is
    padded[:m] = a
    r = np.linalg.qr(padded.reshape(blocks, QR_BLOCK_ROWS, n), mode="r")
    return np.linalg.qr(r.reshape(blocks * n, n), mode="r")


def identifiability(problem: Problem, values, ssr: float, n_res: int, noise: float | None = None) -> dict:
    """Standard errors and what the images do not determine, from the Jacobian at `values`.

    The Jacobian J of the residuals is taken with respect to the parameters in scene
    units, and its columns scaled to relative changes: Z = J diag(max(|p|, 0.05)). With
    Z = U S V^T (all p directions, a zero singular value for each the data do not see),
    the covariance is sigma^2 (J^T J)^-1 = sigma^2 D V S^-2 V^T D, D the scaling, and

      - standard errors: sqrt of its diagonal, sigma^2 = SSR / (n - p) (at least the
        stated noise^2); inf where a zero singular value's direction involves the value;
      - unidentified: a parameter whose relative standard error at the noise level
        max(sigma, NOISE_FLOOR) exceeds MAX_RELATIVE_STDERR, and each direction of Z whose
        singular value is that weak, as the combination ("a ~ b") of the parameters in it.

    A parameter no residual depends on (a zero column: a back material without two-sided
    lighting) is one such direction by itself, and is taken out first: the rounding-level
    components other parameters have in a null direction would otherwise make every
    parameter look undetermined.
    """
    flat = np.concatenate([np.ravel(np.asarray(v)) for v in values])
    sizes = [int(np.size(v)) for v in values]
    J = np.asarray(_jacobian(problem, jax.device_put(flat), tuple(sizes)))
    return _identifiability_of(problem, flat, sizes, J, ssr, n_res, noise)


def _identifiability_of(problem, flat, sizes, J, ssr, n_res, noise) -> dict:
    """`identifiability` from the Jacobian J (N x p, scene units) at the values `flat`."""
    names = [c for p in problem.params for c in p.components]
    n_par = J.shape[1]
    sigma2 = ssr / max(n_res - n_par, 1)
    if noise is not None:
        sigma2 = max(sigma2, noise ** 2)
    scale = np.maximum(np.abs(flat.astype(np.float64)), 0.05)
    # Z = J D = Q (R D): everything below reads Z through its p x p factor R D (the same
    # singular values, right singular vectors and column norms), never its N rows again.
    Z = _r_factor(J) * scale
    level = max(np.sqrt(sigma2), NOISE_FLOOR)
    column = np.linalg.norm(Z, axis=0)
    seen = column > 1e-12 * max(column.max(initial=0.0), 1e-300)
    # Directions in the parameters the data see: the SVD of the seen columns, with a zero
    # singular value for each direction of them that is not seen either (n >= p here).
    s_seen, vt_seen = np.linalg.svd(Z[:, seen], full_matrices=False)[1:]
    s = np.zeros(n_par)
    vt = np.zeros((n_par, n_par))
    s[:seen.sum()] = s_seen
    vt[:seen.sum(), np.flatnonzero(seen)] = vt_seen
    for row, k in enumerate(np.flatnonzero(~seen), start=seen.sum()):
        vt[row, k] = 1.0
    # Components at rounding level are zero: 1e-17 of a parameter in a null direction is
    # float noise, not a dependence (and 0 * inf must count as 0, not NaN).
    weight = np.where(np.abs(vt) > 1e-8, vt ** 2, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):  # x / 0 is inf; 0 / 0 is dropped
        terms = np.where(weight > 0, weight / (s ** 2)[:, None], 0.0)
    relative_var = terms.sum(axis=0)  # of each parameter, in units of (its scale)^2
    rel_err = level * np.sqrt(relative_var)
    # inf where no residual constrains a value, even at a sum of squares of exactly 0
    # (a noise-free target fitted to the last bit: 0 * inf would be NaN).
    with np.errstate(invalid="ignore"):
        stderr_flat = np.where(np.isinf(relative_var), np.inf, scale * np.sqrt(sigma2) * np.sqrt(relative_var))
    unidentified = [names[i] for i in range(n_par) if not rel_err[i] <= MAX_RELATIVE_STDERR]
    for k in range(n_par):  # s descends: the SVD's, then the zeros of the unseen columns
        if s[k] == 0 or level / s[k] > MAX_RELATIVE_STDERR:
            members = [names[i] for i in np.argsort(-np.abs(vt[k]), kind="stable") if abs(vt[k, i]) > 0.3]
            if len(members) > 1:
                combo = " ~ ".join(members)
                if combo not in unidentified:
                    unidentified.append(combo)
    stderr, start = {}, 0
    for p, n in zip(problem.params, sizes):
        stderr[p.name] = stderr_flat[start:start + n].tolist()
        start += n
    unidentified = by_material(unidentified, names, seen.tolist())  # each value once, per material
    return {"stderr": stderr, "singular_values": s.tolist(), "unidentified": unidentified}
