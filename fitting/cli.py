"""`jaxphong fit`, `jaxphong fit-many` and `jaxphong demo`: thin layers over `fitting.fit` (and
`fitting.fit_many`, through `fitting._job` for a manifest)."""

from __future__ import annotations

import json
import math
import os
import sys
import time


# Exit codes of `jaxphong fit` and `jaxphong demo` (2, bad input, is the renderer's too):
EXIT_OK = 0             # converged, every parameter determined, no warning: `result.ok`
EXIT_NOT_CONVERGED = 3  # the solver did not converge (step limit, diverged, failed)
EXIT_FLAGGED = 4        # converged, but the result is not to be trusted (see its report)
EXIT_INTERRUPTED = 130  # Ctrl-C: the best values so far are written, marked "interrupted"


def exit_code(result) -> int:
    """The exit code for a fit's result: 0 only for a result to trust (`result.ok`)."""
    if result.status == "interrupted":
        return EXIT_INTERRUPTED
    if not result.converged:
        return EXIT_NOT_CONVERGED
    return EXIT_OK if result.ok else EXIT_FLAGGED


def add_commands(sub, formatter=None) -> None:
    """Add `fit` and `demo` to the `jaxphong` command's subparsers."""
    import argparse

    formatter = formatter or argparse.HelpFormatter
    f = sub.add_parser("fit", help="recover material / light parameters from target images",
                       formatter_class=formatter, epilog=(
                           f"exit status: {EXIT_OK} a result to trust; 2 bad input (nothing written); "
                           f"{EXIT_NOT_CONVERGED} not converged; {EXIT_FLAGGED} converged but flagged "
                           f"(parameters the images do not determine, or a warning); {EXIT_INTERRUPTED} "
                           "interrupted. RESULT.json is written in cases 0, 3, 4 and 130."))
    f.add_argument("--scene", action="append", required=True, help="scene JSON (repeat, one per target)")
    f.add_argument("--target", action="append", required=True,
                   help="target image: RGB(A) PNG, 8 or 16 bit, or float .npy (H x W x 3|4), linear values in [0, 1]")
    f.add_argument("--free", required=True, help="comma-separated names: kd,ks,shininess,attenuation,...; or 'auto' for the "
                   "smallest model the images support (diffuse, then specular/attenuation/ambient by BIC; "
                   "terms not chosen keep the scene's values)")
    f.add_argument("--solver", default="lm", help="lm | gauss-newton | dogleg | bfgs | adam")
    f.add_argument("--max-steps", type=int, default=100, help="solver step limit")
    f.add_argument("--mask", action="append", help="mask image (one for all targets, or one per target)")
    f.add_argument("--srgb", action="store_true", help="targets are sRGB-encoded (photographs)")
    f.add_argument("--noise", type=float, default=None,
                   help="the targets' noise standard deviation, linear units (default: half an 8-bit step)")
    f.add_argument("--starts", type=int, default=1,
                   help="fit from this many starting points (the scenes' guess and spread ones) and keep the best; "
                        "RESULT.json records how many reached it")
    f.add_argument("--out", required=True, help="RESULT.json")
    f.add_argument("--mtl", help="also write the fitted material as a Wavefront .mtl")
    f.set_defaults(func=cmd_fit)
    _add_fit_many(sub, formatter)
    d = sub.add_parser("demo", help="render a target, fit kd, ks, shininess and attenuation, report",
                       formatter_class=formatter)
    d.add_argument("--out", default="jaxphong-demo", help="directory for the picture and result")
    d.set_defaults(func=cmd_demo)


def _add_fit_many(sub, formatter) -> None:
    """`jaxphong fit-many`: the parser (the job itself is `fitting._job`)."""
    m = sub.add_parser("fit-many", help="fit every problem of a manifest (JSON lines), resumable",
                       formatter_class=formatter, epilog=(
                           "manifest: one JSON object a line, {\"id\": optional (default: the line number), "
                           "\"scene\": S.json, \"target\": T.png (or \"scenes\" / \"targets\": lists, one scene "
                           "for all targets or one each), \"mask\": optional, and optional \"free\", \"solver\", "
                           "\"max_steps\", \"noise\", \"srgb\" in place of the options}; relative paths from "
                           "the manifest's folder. Results: one JSON line a problem appended to --out, RESULT.json's "
                           "fields with the id, line and outcome; a re-run skips the ids it holds (bad-input lines "
                           "are tried again). "
                           f"exit status: {EXIT_OK} every result to trust; 2 bad input of the command itself "
                           f"(nothing written); {EXIT_NOT_CONVERGED} some fit did not converge; {EXIT_FLAGGED} "
                           "some converged but flagged, the rest ok; 5 some manifest lines were bad input "
                           f"(reported, skipped; this before 3 and 4); {EXIT_INTERRUPTED} interrupted (results so "
                           "far kept); 143 stopped by SIGTERM (the same). Several processes (--coordinator, or "
                           "JAX's environment): each fits its share into --out.process-I; process 0 merges them "
                           "and its status is the whole manifest's."))
    m.add_argument("manifest", help="MANIFEST.jsonl: one problem a line")
    m.add_argument("--out", required=True, help="RESULTS.jsonl: one result a line, appended")
    m.add_argument("--free", help="free parameters of every line without its own \"free\" (as for fit)")
    m.add_argument("--solver", default="lm", help="lm | gauss-newton | dogleg | bfgs | adam")
    m.add_argument("--max-steps", type=int, default=100, help="solver step limit")
    m.add_argument("--noise", type=float, default=None,
                   help="the targets' noise standard deviation, linear units (default: half an 8-bit step)")
    m.add_argument("--srgb", action="store_true", help="targets are sRGB-encoded (photographs)")
    m.add_argument("--chunk", type=int, default=32,
                   help="problems solved together; results are written after each chunk")
    m.add_argument("--coordinator", metavar="HOST:PORT",
                   help="several processes: process 0's address (jax.distributed; also JAX_COORDINATOR_ADDRESS)")
    m.add_argument("--num-processes", type=int, help="several processes: how many")
    m.add_argument("--process-id", type=int, help="several processes: this one's, 0 to N-1")
    m.set_defaults(func=cmd_fit_many)


def _check_solver_options(args) -> None:
    """--solver, --noise and --max-steps, as `fit` and `fit-many` share them (CliError)."""
    from jaxphong._errors import CliError

    from ._fit import SOLVERS, FitError, check_max_steps, check_noise

    if args.solver not in SOLVERS:
        raise CliError(f"--solver: expected one of {list(SOLVERS)}, got {args.solver!r}")
    try:
        check_noise(args.noise)  # the library's rule, so that the two never disagree
    except FitError:
        raise CliError(f"--noise: must be a positive finite number, got {args.noise}") from None
    try:
        check_max_steps(args.max_steps)
    except FitError:
        raise CliError(f"--max-steps: must be at least 1, got {args.max_steps}") from None


def cmd_fit_many(args) -> int:
    from jaxphong._errors import CliError

    from . import _job

    _check_solver_options(args)
    if args.chunk < 1:
        raise CliError(f"--chunk: must be at least 1, got {args.chunk}")
    process, processes = _distributed(args)
    defaults = {"free": args.free, "solver": args.solver, "max_steps": args.max_steps, "noise": args.noise,
                "srgb": args.srgb}
    return _job.run(_job.Job(args.manifest, args.out, defaults, chunk=args.chunk, command=_command(args),
                             process=process, processes=processes))


def _distributed(args) -> tuple[int, int]:
    """(this process's index, the number of processes): (0, 1) alone; with --coordinator
    (or JAX's environment for it) JAX's multi-process runtime is started first."""
    from jaxphong._errors import CliError

    given = (args.coordinator, args.num_processes, args.process_id)
    if all(g is None for g in given) and not os.environ.get("JAX_COORDINATOR_ADDRESS"):
        return 0, 1
    if args.num_processes is not None and args.num_processes < 1:
        raise CliError(f"--num-processes: must be at least 1, got {args.num_processes}")
    if args.process_id is not None and not 0 <= args.process_id < (args.num_processes or math.inf):
        raise CliError(f"--process-id: must be 0 to {(args.num_processes or 0) - 1}, got {args.process_id}")
    import jax

    try:
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    except (ValueError, TypeError, RuntimeError) as e:
        raise CliError(f"--coordinator: cannot start JAX's multi-process runtime ({e})") from None
    return jax.process_index(), jax.process_count()


def read_inputs(scene_paths, target_paths, mask_paths, *, srgb: bool, free: str, free_label: str = "--free"):
    """(scenes, targets, masks) of one fit, every file read and checked before any work:
    bad input writes nothing. `mask_paths`: none, one for all targets, or one per target;
    `free_label` names where `free` came from in a message."""
    import jaxphong as jp

    from . import FitError, ParameterError, resolve
    from ._io import load_image, load_mask

    scenes = [jp.load_scene(p) for p in scene_paths]
    masks = list(mask_paths or [])
    try:
        targets = [load_image(p, srgb=srgb) for p in target_paths]
        mask_images = [load_mask(m) for m in masks]
        for path, scene, target in zip(target_paths, scenes, targets):
            if target.shape[:2] != (scene.height, scene.width):
                raise FitError(f"{path}: target is {target.shape[1]}x{target.shape[0]} but its scene renders "
                               f"{scene.width}x{scene.height} (targets are not resized)")
        if len(mask_images) == 1:
            mask_images = mask_images * len(targets)
        for m, path, scene in zip(mask_images, masks * len(targets), scenes):
            if m.shape != (scene.height, scene.width):
                raise FitError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, scene renders {scene.width}x{scene.height}")
        if free.strip() != "auto":
            for s in scenes:
                resolve(free, s)
    except ParameterError as e:
        from jaxphong._errors import CliError
        raise CliError(f"{free_label}: {e}") from None
    return scenes, targets, mask_images


def result_json(result, *, command, scene_paths, target_paths, mask_paths=(), srgb: bool = False,
                free_given: str) -> dict:
    """What RESULT.json holds for one fit (`fitting._io.result_to_dict`): the outcome, the
    values, and the inputs that repeat it, the scenes naming their meshes by full path."""
    from ._io import result_to_dict

    record = {"command": list(command), "scenes": [os.path.abspath(p) for p in scene_paths],
              "targets": [os.path.abspath(p) for p in target_paths],
              "masks": [os.path.abspath(p) for p in mask_paths], "srgb": srgb, "free_given": free_given}
    return result_to_dict(result, mesh_dirs=[os.path.dirname(os.path.abspath(p)) for p in scene_paths],
                          inputs=record)


def _command(args) -> list:
    """The command line as run, for the record."""
    return ["jaxphong", *sys.argv[1:]] if args.argv is None else ["jaxphong", *args.argv]


def cmd_fit(args) -> int:
    from jaxphong._errors import CliError
    from jaxphong.cli import check_not_an_input, check_out_dir, mesh_files, same_file

    from . import FitError, fit
    from jaxphong._io import atomic_write_text

    from ._io import write_mtl

    if len(args.scene) != len(args.target):
        raise CliError(f"--scene and --target: {len(args.scene)} scenes but {len(args.target)} targets "
                       "(give one --scene per --target)")
    _check_solver_options(args)
    if args.starts < 1:
        raise CliError(f"--starts: must be at least 1, got {args.starts}")
    masks = args.mask or []
    if masks and len(masks) not in (1, len(args.target)):
        raise CliError(f"--mask: give one mask for all targets or one per target, got {len(masks)}")
    inputs = [*args.scene, *args.target, *masks]
    outputs = [("--out", args.out)] + ([("--mtl", args.mtl)] if args.mtl else [])
    for flag, path in outputs:
        check_out_dir(path, flag)
        check_not_an_input(path, flag, inputs)
    if args.mtl and same_file(args.out, args.mtl):
        raise CliError(f"--mtl: {args.mtl} is also --out; give them different names")
    try:
        scenes, targets, mask_images = read_inputs(args.scene, args.target, masks, srgb=args.srgb, free=args.free)
        for flag, path in outputs:  # the scenes' meshes are inputs too
            check_not_an_input(path, flag, [m for s, p in zip(scenes, args.scene) for m in mesh_files(s, p)])
    except FitError as e:
        raise CliError(str(e)) from None

    tty = sys.stderr.isatty()

    def progress(step, loss, step_size, values):
        if tty:
            print(f"  step {step:4d}  loss {loss:.6e}  step size {step_size:.3e}", file=sys.stderr)

    try:
        # Several starts run without a per-step callback (they are not one sequence of steps).
        result = fit(scenes, targets, args.free, solver=args.solver, max_steps=args.max_steps,
                     masks=mask_images or None, noise=args.noise, callback=progress if args.starts == 1 else None,
                     starts=args.starts)
    except FitError as e:
        raise CliError(str(e)) from None
    record = result_json(result, command=_command(args), scene_paths=args.scene, target_paths=args.target,
                         mask_paths=masks, srgb=args.srgb, free_given=args.free)
    atomic_write_text(args.out, json.dumps(record, indent=2, allow_nan=False) + "\n")
    if args.mtl:
        write_mtl(args.mtl, result.scenes[0])
    _report(result)
    written = args.out + (f" and {args.mtl}" if args.mtl else "")
    print(f"solve {result.seconds:.3f} s (+{result.compile_seconds:.1f} s compile, "
          f"{result.trace_seconds:.1f} s trace); wrote {written}")
    return exit_code(result)


def _report(result) -> None:
    """The outcome in a few lines: whether to trust it, the values with their errors, and
    what is wrong when it is not to be trusted."""
    import numpy as np

    code = exit_code(result)
    detail = "" if result.message == result.status else f" ({result.message})"
    head = {EXIT_OK: "ok: converged", EXIT_FLAGGED: "flagged: converged, but not to be trusted",
            EXIT_NOT_CONVERGED: f"not converged: {result.status}{detail}",
            EXIT_INTERRUPTED: f"interrupted{detail}"}[code]
    level = f", stated noise {result.noise:.3g}" if result.noise is not None else ""
    print(f"{head}; {result.steps} steps, rmse {result.initial_rmse:.3g} -> {result.rmse:.3g}{level}")
    width = max((len(n) for n in result.params), default=0)
    fmt = lambda xs: " ".join(f"{x:.6g}" if np.isfinite(x) else "unknown" for x in xs)
    for name, value in result.params.items():
        print(f"  {name:{width}s}  {fmt(value)}  (std. error {fmt(result.stderr.get(name, []))})")
    if result.unidentified:
        print("not determined by the images: " + "; ".join(result.unidentified))
    for w in result.warnings:
        print("warning: " + w)
    if result.selection:
        closing = result.selection[-1]
        print("model: kept " + ", ".join(closing["kept"]) + "; " + closing["why"])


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
    import io

    import numpy as np

    import jaxphong as jp
    from jaxphong._errors import CliError
    from jaxphong._io import atomic_write_bytes

    from . import fit, resolve
    from ._io import write_result
    from ._picture import demo_picture

    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise CliError(f"--out: {args.out} exists and is not a directory")
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as e:
        raise CliError(f"--out: cannot make directory {args.out} ({e.strerror or e})") from None
    start = time.perf_counter()
    scenes_true, scenes_guess = demo_problem()
    # Every scene with the lighting terms it uses (the same for all six renders below), so
    # that they share one compiled renderer, and the visibility program with the fit.
    render = lambda scene: np.asarray(jp.render(jp.simplify(scene)))
    targets = [render(s) for s in scenes_true]
    print("jaxphong demo: spot.obj, one point light with attenuation, lamp at two distances, "
          f"{scenes_true[0].width}x{scenes_true[0].height}, {scenes_true[0].shading} shading")
    free = "kd,ks,shininess,attenuation"
    params = resolve(free, scenes_true[0])
    truth = {p.name: np.asarray(p.get(scenes_true[0]), np.float64) for p in params}

    def parameter_error(values):  # the largest relative error over every fitted scalar
        return max(float(np.max(np.abs(np.asarray(values[n], np.float64) - t) / np.abs(t)))
                   for n, t in truth.items())

    history = []  # (step, sum of squared residuals, largest relative parameter error)
    result = fit(scenes_guess, targets, free,
                 callback=lambda step, loss, step_size, values: history.append(
                     (step, loss, parameter_error(values))))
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
    # The picture: for each lamp distance the target, initial guess, fit and error; beside
    # them the loss and the parameter error at every step.
    labels = ("near lamp", "far lamp (2.2x the distance)")
    rows = [(label, target, render(guess), render(fitted)) for label, target, guess, fitted
            in zip(labels, targets, scenes_guess, result.scenes)]
    initial_error = parameter_error({p.name: p.get(scenes_guess[0]) for p in params})
    steps = [0] + [h[0] for h in history]
    curves = [("RMSE, both images", steps,
               [result.initial_rmse] + [math.sqrt(max(h[1], 0.0) / result.n_residuals) for h in history]),
              ("largest relative parameter error", steps, [initial_error] + [h[2] for h in history])]
    picture = os.path.join(args.out, "demo.png")
    buffer = io.BytesIO()
    demo_picture(rows, curves).save(buffer, format="PNG")
    atomic_write_bytes(picture, buffer.getvalue())
    # The scenes' mesh is the shipped example's: recorded by its full path, so that the
    # result's scenes can be rendered again from wherever result.json is.
    example_dir = os.path.dirname(jp.example_path("spot.json"))
    write_result(os.path.join(args.out, "result.json"), result, mesh_dirs=[example_dir] * len(result.scenes),
                 inputs={"command": ["jaxphong", "demo", "--out", args.out], "free_given": free})
    print(f"wrote {picture} (near and far lamp: target | initial guess | fit | error; convergence) and "
          f"{os.path.join(args.out, 'result.json')}; total {time.perf_counter() - start:.1f} s")
    return exit_code(result)


def main(argv=None) -> int:
    """The `jaxphong` command: the renderer's commands (render, cache) and fit, demo."""
    from jaxphong import cli

    from . import FitError, ParameterError
    return cli.main(argv, more_commands=(add_commands,), input_errors=(FitError, ParameterError))


if __name__ == "__main__":
    sys.exit(main())
