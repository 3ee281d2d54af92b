"""`jaxphong fit` and `jaxphong demo`: thin layers over `fitting.fit`."""

from __future__ import annotations

import os
import sys
import time

EXIT_NOT_CONVERGED = 3
EXIT_INTERRUPTED = 130


def add_commands(sub) -> None:
    f = sub.add_parser("fit", help="recover material / light parameters from target images")
    f.add_argument("--scene", action="append", required=True, help="scene JSON (repeat, one per target)")
    f.add_argument("--target", action="append", required=True,
                   help="target image: 8/16-bit PNG or float .npy (H x W x 3|4), linear values")
    f.add_argument("--free", required=True, help="comma-separated names: kd,ks,shininess,attenuation,...; or 'auto' for the "
                   "smallest model the images support (diffuse, then specular/attenuation/ambient by BIC)")
    f.add_argument("--solver", default="lm", help="lm | gauss-newton | dogleg | bfgs | adam")
    f.add_argument("--max-steps", type=int, default=100)
    f.add_argument("--mask", action="append", help="mask image (one for all targets, or one per target)")
    f.add_argument("--srgb", action="store_true", help="targets are sRGB-encoded (photographs)")
    f.add_argument("--noise", type=float, default=None,
                   help="the targets' noise standard deviation, linear units (default: half an 8-bit step)")
    f.add_argument("--out", required=True, help="RESULT.json")
    f.add_argument("--mtl", help="also write the fitted material as a Wavefront .mtl")
    f.set_defaults(func=cmd_fit)
    d = sub.add_parser("demo", help="render a target, fit kd, ks, shininess and attenuation, report")
    d.add_argument("--out", default="jaxphong-demo", help="directory for the picture and result")
    d.set_defaults(func=cmd_demo)


def cmd_fit(args) -> int:
    import jaxphong as jp
    from jaxphong._errors import CliError
    from jaxphong.cli import check_out_dir

    from . import FitError, ParameterError, fit, resolve
    from ._fit import SOLVERS
    from ._io import load_image, load_mask, write_mtl, write_result

    if len(args.scene) != len(args.target):
        raise CliError(f"--scene and --target: {len(args.scene)} scenes but {len(args.target)} targets "
                       "(give one --scene per --target)")
    if args.solver not in SOLVERS:
        raise CliError(f"--solver: expected one of {list(SOLVERS)}, got {args.solver!r}")
    if args.noise is not None and not args.noise > 0:
        raise CliError(f"--noise: must be a positive number, got {args.noise}")
    if args.max_steps < 1:
        raise CliError(f"--max-steps: must be at least 1, got {args.max_steps}")
    check_out_dir(args.out, "--out")
    if args.mtl:
        check_out_dir(args.mtl, "--mtl")
    masks = args.mask or []
    if masks and len(masks) not in (1, len(args.target)):
        raise CliError(f"--mask: give one mask for all targets or one per target, got {len(masks)}")
    # Read and check everything before fitting: bad input writes nothing.
    scenes = [jp.load_scene(p) for p in args.scene]
    try:
        targets = [load_image(p, srgb=args.srgb) for p in args.target]
        mask_images = [load_mask(m) for m in masks]
        for path, scene, target in zip(args.target, scenes, targets):
            if target.shape[:2] != (scene.height, scene.width):
                raise FitError(f"{path}: target is {target.shape[1]}x{target.shape[0]} but its scene renders "
                               f"{scene.width}x{scene.height} (targets are not resized)")
        if len(mask_images) == 1:
            mask_images = mask_images * len(targets)
        for m, path, scene in zip(mask_images, masks * len(targets), scenes):
            if m.shape != (scene.height, scene.width):
                raise FitError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, scene renders {scene.width}x{scene.height}")
        if args.free.strip() != "auto":
            for s in scenes:
                resolve(args.free, s)
    except ParameterError as e:
        raise CliError(f"--free: {e}") from None
    except FitError as e:
        raise CliError(str(e)) from None

    tty = sys.stderr.isatty()

    def progress(step, loss, step_size, values):
        if tty:
            print(f"  step {step:4d}  loss {loss:.6e}  step size {step_size:.3e}", file=sys.stderr)

    try:
        result = fit(scenes, targets, args.free, solver=args.solver, max_steps=args.max_steps,
                     masks=mask_images or None, noise=args.noise, callback=progress)
    except FitError as e:
        raise CliError(str(e)) from None
    write_result(args.out, result, args.scene)
    if args.mtl:
        write_mtl(args.mtl, result.scenes[0].material)
    print(f"{result.status}: {result.message}; {result.steps} steps, {result.seconds:.3f} s "
          f"(+{result.compile_seconds:.1f} s compile, {result.trace_seconds:.1f} s trace), rmse {result.rmse:.3g}; wrote {args.out}")
    if result.unidentified:
        print("not determined by the images: " + "; ".join(result.unidentified))
    for w in result.warnings:
        print("warning: " + w)
    if result.selection:
        closing = result.selection[-1]
        print("model: kept " + ", ".join(closing["kept"]) + "; " + closing["why"])
    if result.status == "interrupted":
        return EXIT_INTERRUPTED
    return 0 if result.converged else EXIT_NOT_CONVERGED


def demo_problem():
    """The demo's truth, two targets (the lamp at two distances) and a poor initial guess."""
    import equinox as eqx
    import jax
    import numpy as np

    import jaxphong as jp

    truth = jp.load_scene(jp.example_path("spot.json"))
    near = truth.lights
    # The same lamp moved along its direction to 2.2x the distance: with one distance
    # linear and quadratic attenuation are nearly collinear; two make them identifiable.
    # (Built in NumPy: each eager jax.numpy operation would be one more compiled program.)
    target_point = np.array([0.0, 0.1, 0.15], np.float32)
    position = np.array(near.position)
    position[0, :3] = target_point + 2.2 * (position[0, :3] - target_point)
    far = eqx.tree_at(lambda l: l.position, near, jax.device_put(position))
    scenes_true = [truth, truth.replace(lights=far)]
    m = truth.material
    guess_material = jp.Material(ambient=m.ambient, diffuse=[0.3, 0.6, 0.5, 1.0], specular=[0.15, 0.15, 0.15, 1.0],
                                 emission=m.emission, shininess=10.0)

    def guess(scene):
        lights = eqx.tree_at(lambda l: (l.linear_attenuation, l.quadratic_attenuation), scene.lights,
                             tuple(jax.device_put(np.array([v], np.float32)) for v in (0.4, 0.01)))
        return scene.replace(material=guess_material, lights=lights)
    return scenes_true, [guess(s) for s in scenes_true]


def cmd_demo(args) -> int:
    import numpy as np

    import jaxphong as jp
    from jaxphong._io import write_image

    from . import fit, resolve
    from ._io import write_result

    os.makedirs(args.out, exist_ok=True)
    start = time.perf_counter()
    scenes_true, scenes_guess = demo_problem()
    # Every scene with the lighting terms it uses (the same for all four renders below), so
    # that they share one compiled renderer, and the visibility program with the fit.
    render = lambda scene: np.asarray(jp.render(jp.simplify(scene)))
    targets = [render(s) for s in scenes_true]
    print("jaxphong demo: spot.obj, one point light with attenuation, lamp at two distances, "
          f"{scenes_true[0].width}x{scenes_true[0].height}, {scenes_true[0].shading} shading")
    free = "kd,ks,shininess,attenuation"
    result = fit(scenes_guess, targets, free)
    params = resolve(free, scenes_true[0])
    print(f"\n{'parameter':34s} {'true':>22s} {'initial':>22s} {'recovered':>22s} {'std. error':>12s}")
    fmt = lambda v: " ".join(f"{x:6.4g}" for x in np.atleast_1d(v))
    for p in params:
        true = np.asarray(p.get(scenes_true[0]))
        init = np.asarray(p.get(scenes_guess[0]))
        print(f"{p.name:34s} {fmt(true):>22s} {fmt(init):>22s} {fmt(result.params[p.name]):>22s} "
              f"{max(result.stderr[p.name]):12.2g}")
    print(f"\n{result.status} in {result.steps} steps: solve {result.seconds:.3f} s, compile "
          f"{result.compile_seconds:.1f} s, trace {result.trace_seconds:.1f} s; rmse {result.initial_rmse:.3g} -> {result.rmse:.3g}")
    if result.unidentified:
        print("not determined by the images: " + "; ".join(result.unidentified))
    for w in result.warnings:
        print("warning: " + w)
    initial = render(scenes_guess[0])
    fitted = render(result.scenes[0])
    error = np.clip(np.abs(fitted - targets[0]) * 100, 0, 1)
    error[..., 3] = 1
    panel = np.concatenate([targets[0], initial, fitted, error], axis=1)
    panel[..., :3] = panel[..., :3] * panel[..., 3:] + (1 - panel[..., 3:]) * 0.15  # on grey
    panel[..., 3] = 1
    picture = os.path.join(args.out, "demo.png")
    write_image(picture, panel)
    write_result(os.path.join(args.out, "result.json"), result)
    print(f"wrote {picture} (target | initial guess | fit | error x100) and "
          f"{os.path.join(args.out, 'result.json')}; total {time.perf_counter() - start:.1f} s")
    return 0 if result.converged else EXIT_NOT_CONVERGED


def main(argv=None) -> int:
    """The `jaxphong` command: the renderer's commands (render, cache) and fit, demo."""
    from jaxphong import cli

    from . import FitError, ParameterError
    return cli.main(argv, more_commands=(add_commands,), input_errors=(FitError, ParameterError))


if __name__ == "__main__":
    sys.exit(main())
