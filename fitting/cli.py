"""`jaxphong fit`, `jaxphong fit-many` and `jaxphong demo`: thin layers over `fitting.fit` (and
`fitting.fit_many`, through `fitting._job` for a manifest)."""

from __future__ import annotations

# Only what the interpreter has loaded already, and modules that import nothing more:
# `console` sets up the handling of Ctrl-C before anything that takes time is imported.
import os
import sys


from jaxphong.exit_codes import (  # (the command's exit statuses, one table; imports nothing)
    EXIT_BAD_INPUT,
    EXIT_BAD_LINES,
    EXIT_FLAGGED,
    EXIT_INTERRUPTED,
    EXIT_NOT_CONVERGED,
    EXIT_OK,
    EXIT_TERMINATED,
)

from ._exit import exit_code
from ._inputs import check_free_in_scenes, check_images, read_inputs, read_masks, read_targets, result_json


def add_commands(sub, formatter=None) -> None:
    """Add `fit` and `demo` to the `jaxphong` command's subparsers."""
    import argparse

    formatter = formatter or argparse.HelpFormatter
    f = sub.add_parser("fit", help="recover material / light parameters from target images",
                       formatter_class=formatter, epilog=(
                           f"exit status: {EXIT_OK} a result to trust; {EXIT_BAD_INPUT} bad input (nothing "
                           f"written); {EXIT_NOT_CONVERGED} not converged; {EXIT_FLAGGED} converged but flagged "
                           f"(parameters the images do not determine, or a warning); {EXIT_INTERRUPTED} "
                           f"interrupted. RESULT.json is written in cases {EXIT_OK}, {EXIT_NOT_CONVERGED}, "
                           f"{EXIT_FLAGGED} and {EXIT_INTERRUPTED}."))
    f.add_argument("--scene", action="append", required=True, help="scene JSON (repeat, one per target)")
    f.add_argument("--target", action="append", required=True,
                   help="target image: RGB(A) PNG (8 or 16 bit), JPEG, or float .npy (H x W x 3|4) in [0, 1]; "
                        "decoded to linear by --encoding")
    f.add_argument("--free", required=True, help="comma-separated names: kd,ks,shininess,attenuation,...; exposure: "
                   "a gain per target after the first (photographs at several exposures); or 'auto' for the "
                   "smallest model the images support (diffuse, then specular/attenuation/ambient by BIC; "
                   "terms not chosen keep the scene's values)")
    f.add_argument("--solver", default="lm", help="lm | gauss-newton | dogleg | bfgs | adam")
    f.add_argument("--max-steps", type=int, default=None,
                   help="solver step limit (default: 100, or twice the number of free values when more)")
    f.add_argument("--mask", action="append", help="mask image (one for all targets, or one per target)")
    _add_encoding(f)
    f.add_argument("--noise", type=float, default=None,
                   help="the targets' noise standard deviation, linear units (default: the files' quantisation, "
                        "half a step of their bit depth after decoding, more for JPEG)")
    f.add_argument("--starts", type=int, default=1,
                   help="fit from this many starting points (the scenes' guess and spread ones) and keep the best; "
                        "RESULT.json records how many reached it")
    f.add_argument("--map-size", type=int, default=None, metavar="N",
                   help="with --free kd_map (or materials.NAME.diffuse_map) of a material without a map: the "
                        "largest side its map is refined to, coarse to fine from 1x1 (default 128)")
    f.add_argument("--out", required=True, help="RESULT.json")
    f.add_argument("--mtl", help="also write the fitted material as a Wavefront .mtl (fitted texture maps "
                                 "beside it, 16-bit PNG)")
    f.add_argument("--picture", metavar="FIT.png",
                   help="also draw the fit: per target the target, the fit and the error heat map, and the loss "
                        "at every step (`fitting.plot_fit`)")
    f.set_defaults(func=cmd_fit, check=_check_fit)
    _render_results(sub)
    _add_fit_many(sub, formatter)
    d = sub.add_parser("demo", help="render a target, fit kd, ks, shininess and attenuation, report",
                       formatter_class=formatter)
    d.add_argument("--out", default="jaxphong-demo", help="directory for the picture and result")
    d.set_defaults(func=cmd_demo, check=_check_demo)


def _add_fit_many(sub, formatter) -> None:
    """`jaxphong fit-many`: the parser (the job itself is `fitting._job`)."""
    m = sub.add_parser("fit-many", help="fit every problem of a manifest (JSON lines), resumable",
                       formatter_class=formatter, epilog=(
                           "manifest: one JSON object a line, {\"id\": optional (default: the line number), "
                           "\"scene\": S.json, \"target\": T.png (or \"scenes\" / \"targets\": lists, one scene "
                           "for all targets or one each), \"mask\": optional, and optional \"free\", \"solver\", "
                           "\"max_steps\", \"noise\", \"encoding\" (or \"srgb\": true) in place of the options}; relative paths from "
                           "the manifest's folder. Results: one JSON line a problem appended to --out, RESULT.json's "
                           "fields with the id, line and outcome; a re-run skips the ids it holds (bad-input lines "
                           "are tried again). "
                           f"exit status: {EXIT_OK} every result to trust; {EXIT_BAD_INPUT} bad input of the "
                           f"command itself (nothing written); {EXIT_NOT_CONVERGED} some fit did not converge; "
                           f"{EXIT_FLAGGED} some converged but flagged, the rest ok; {EXIT_BAD_LINES} some manifest "
                           f"lines were bad input (reported, skipped; this before {EXIT_NOT_CONVERGED} and "
                           f"{EXIT_FLAGGED}); {EXIT_INTERRUPTED} interrupted (results so far kept); "
                           f"{EXIT_TERMINATED} stopped by SIGTERM (the same). Several processes (--coordinator, or "
                           "JAX's environment): each fits its share into --out.process-I; process 0 merges them "
                           "and its status is the whole manifest's."))
    m.add_argument("manifest", help="MANIFEST.jsonl: one problem a line")
    m.add_argument("--out", required=True, help="RESULTS.jsonl: one result a line, appended")
    m.add_argument("--free", help="free parameters of every line without its own \"free\" (as for fit)")
    m.add_argument("--solver", default="lm", help="lm | gauss-newton | dogleg | bfgs | adam")
    m.add_argument("--max-steps", type=int, default=None,
                   help="solver step limit (default: 100, or twice the number of free values when more)")
    m.add_argument("--noise", type=float, default=None,
                   help="the targets' noise standard deviation, linear units (default: the files' quantisation, "
                        "as for fit)")
    _add_encoding(m)
    m.add_argument("--chunk", type=int, default=32,
                   help="problems solved together; results are written after each chunk")
    m.add_argument("--coordinator", metavar="HOST:PORT",
                   help="several processes: process 0's address (jax.distributed; also JAX_COORDINATOR_ADDRESS)")
    m.add_argument("--num-processes", type=int, help="several processes: how many")
    m.add_argument("--process-id", type=int, help="several processes: this one's, 0 to N-1")
    m.set_defaults(func=cmd_fit_many, check=_check_fit_many)


def _add_encoding(parser) -> None:
    """--encoding, and --srgb as its alias (fit and fit-many)."""
    parser.add_argument("--encoding", default="auto",
                        help="how the targets' values map to linear light: auto | linear | srgb | GAMMA (e.g. 2.2). "
                             "auto: a PNG's sRGB, iCCP or gAMA chunk and any JPEG mean sRGB (or the gamma stated); "
                             "a PNG without them and .npy are linear, as `jaxphong render` writes them")
    parser.add_argument("--srgb", dest="encoding", action="store_const", const="srgb",
                        help="the same as --encoding srgb")


def _check_encoding(args) -> None:
    """--encoding as `fitting.read_target` reads it (CliError naming the option); no JAX."""
    from jaxphong.cli import CliError

    from ._checks import FitError
    from ._encoding import parse_encoding

    try:
        parse_encoding(args.encoding, "--encoding")
    except FitError as e:
        raise CliError(str(e)) from None


def _check_solver_options(args) -> None:
    """--solver, --noise and --max-steps, as `fit` and `fit-many` share them (CliError); no JAX."""
    from jaxphong.cli import CliError

    from ._checks import FitError, check_max_steps, check_noise
    from ._names import SOLVERS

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


def _check_fit_many(args) -> None:
    """What of `jaxphong fit-many`'s own options can be checked before JAX is loaded
    (CliError); the manifest's lines are each checked as the job reads them."""
    from jaxphong.cli import CliError

    _check_solver_options(args)
    _check_encoding(args)
    if args.free is not None:
        _check_free(args.free)
    if args.chunk < 1:
        raise CliError(f"--chunk: must be at least 1, got {args.chunk}")


def _check_free(free: str, n_targets: int | None = None) -> None:
    """--free's names as any scene could have them (`fitting._names`), and `exposure` with
    targets enough for it (CliError); no JAX."""
    from jaxphong.cli import CliError

    from ._names import SHORTHANDS, ParameterError, check_exposure, check_names

    try:
        names = check_names(free)
        if n_targets is not None and "exposure" in (SHORTHANDS.get(n, n) for n in names):
            check_exposure(n_targets)
    except ParameterError as e:
        raise CliError(f"--free: {e}") from None


def cmd_fit_many(args) -> int:
    from . import _job

    process, processes = _distributed(args)
    defaults = {"free": args.free, "solver": args.solver, "max_steps": args.max_steps, "noise": args.noise,
                "encoding": args.encoding}
    return _job.run(_job.Job(args.manifest, args.out, defaults, chunk=args.chunk, command=_command(args),
                             process=process, processes=processes, allow_outside=args.allow_outside_files))


def _distributed(args) -> tuple[int, int]:
    """(this process's index, the number of processes): (0, 1) alone; with --coordinator
    (or JAX's environment for it) JAX's multi-process runtime is started first."""
    from jaxphong.cli import CliError

    given = (args.coordinator, args.num_processes, args.process_id)
    if all(g is None for g in given) and not os.environ.get("JAX_COORDINATOR_ADDRESS"):
        return 0, 1
    if args.num_processes is not None and args.num_processes < 1:
        raise CliError(f"--num-processes: must be at least 1, got {args.num_processes}")
    import math

    if args.process_id is not None and not 0 <= args.process_id < (args.num_processes or math.inf):
        raise CliError(f"--process-id: must be 0 to {(args.num_processes or 0) - 1}, got {args.process_id}")
    import jax

    try:
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    except (ValueError, TypeError, RuntimeError) as e:
        raise CliError(f"--coordinator: cannot start JAX's multi-process runtime ({e})") from None
    return jax.process_index(), jax.process_count()


def _command(args) -> list:
    """The command line as run, for the record."""
    return ["jaxphong", *sys.argv[1:]] if args.argv is None else ["jaxphong", *args.argv]


def _outputs(args) -> list:
    """(flag, path) of each file `jaxphong fit` writes."""
    outputs = [("--out", args.out)] + ([("--mtl", args.mtl)] if args.mtl else [])
    return outputs + ([("--picture", args.picture)] if args.picture else [])


def _check_fit(args) -> None:
    """What of `jaxphong fit`'s arguments can be checked before JAX is loaded (CliError,
    SceneError): counts, outputs, the options' values, --free's spelling, every scene's
    values, its OBJ, .mtl and texture files, --free against each scene's lights and
    materials, and every image file's structure, pixels and size (the target's and the
    mask's against its scene's width and height)."""
    from jaxphong.cli import CliError
    from jaxphong.cli import check_not_an_input, check_out_dir, check_scene_file, same_file

    if len(args.scene) != len(args.target):
        raise CliError(f"--scene and --target: {len(args.scene)} scenes but {len(args.target)} targets "
                       "(give one --scene per --target)")
    if args.starts < 1:
        raise CliError(f"--starts: must be at least 1, got {args.starts}")
    masks = args.mask or []
    if masks and len(masks) not in (1, len(args.target)):
        raise CliError(f"--mask: give one mask for all targets or one per target, got {len(masks)}")
    inputs = [*args.scene, *args.target, *masks]
    for flag, path in _outputs(args):
        check_out_dir(path, flag)
        check_not_an_input(path, flag, inputs)
    if args.mtl and same_file(args.out, args.mtl):
        raise CliError(f"--mtl: {args.mtl} is also --out; give them different names")
    _check_picture(args)
    _check_solver_options(args)
    _check_encoding(args)
    _check_free(args.free, len(args.target))
    read = [check_scene_file(path, args.allow_outside_files) for path in args.scene]
    check_free_in_scenes(args.free, read)
    check_images(args.target, "image")
    check_images(masks, "mask")
    sizes = [(v["width"], v["height"]) for _, v in read]
    args.targets_read = read_targets(args.target, args.encoding, sizes)
    args.masks_read = read_masks(masks, sizes)


def _check_demo(args) -> None:
    """`jaxphong demo --out DIR`, checked before JAX is loaded (CliError)."""
    from jaxphong.cli import CliError

    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise CliError(f"--out: {args.out} exists and is not a directory")


def cmd_fit(args) -> int:
    """`jaxphong fit` (what `_check_fit` checks is checked)."""
    import json

    from jaxphong.cli import CliError
    from jaxphong.cli import check_not_an_input, scene_inputs

    from jaxphong.files import atomic_write_text

    from . import FitError, fit
    from ._interrupts import current, deferred
    from ._io import write_mtl, write_outputs

    masks = args.mask or []
    outputs = _outputs(args)
    try:
        scenes, targets, mask_images = read_inputs(args.scene, args.target, masks, encoding=args.encoding,
                                                   free=args.free, allow_outside=args.allow_outside_files,
                                                   targets=getattr(args, "targets_read", None),
                                                   mask_images=getattr(args, "masks_read", None))
        for flag, path in outputs:  # the scenes' meshes and their .mtl files are inputs too
            check_not_an_input(path, flag, [f for s, p in zip(scenes, args.scene) for f in scene_inputs(s, p)])
    except FitError as e:
        raise CliError(str(e)) from None

    tty = sys.stderr.isatty()

    def progress(step, loss, step_size, values):
        print(f"  step {step:4d}  loss {loss:.6e}  step size {step_size:.3e}", file=sys.stderr)

    try:
        # Several starts run without a per-step callback (they are not one sequence of steps);
        # nor does a run whose stderr is not a terminal (the callback's values cost a
        # program of their own, and a transfer each step, to print nothing).
        result = fit(scenes, targets, args.free, solver=args.solver, max_steps=args.max_steps,
                     masks=mask_images or None, noise=args.noise, callback=progress if args.starts == 1 and tty else None,
                     starts=args.starts, map_size=args.map_size)
    except FitError as e:
        raise CliError(str(e)) from None
    read = [*args.scene, *args.target, *masks] + [f for s, p in zip(scenes, args.scene) for f in scene_inputs(s, p)]
    with deferred():  # a signal now is handled once the result is written whole
        try:
            map_files, mesh_file = write_outputs(args.out, result, read)  # beside RESULT.json, named in it
            if args.mtl:
                write_mtl(args.mtl, result.scenes[0], inputs=read)
        except FitError as e:
            raise CliError(str(e)) from None
        record = result_json(result, command=_command(args), scene_paths=args.scene, target_paths=args.target,
                             mask_paths=masks, encoding=args.encoding, free_given=args.free, map_files=map_files,
                             mesh_file=mesh_file)
        atomic_write_text(args.out, json.dumps(record, indent=2, allow_nan=False) + "\n")
        if args.picture:
            from ._plot import plot_fit
            plot_fit(result, targets, masks=mask_images or None, path=args.picture)
        _report(result)
        written = ", ".join([args.out] + [p for p in (args.mtl, args.picture) if p])
        print(f"solve {result.seconds:.3f} s (+{result.compile_seconds:.1f} s compile, "
              f"{result.trace_seconds:.1f} s trace); wrote {written}")
    code = exit_code(result)
    if code == EXIT_INTERRUPTED:
        print(f"jaxphong fit: {current().what}; the best values so far are in {args.out}", file=sys.stderr)
    return code


def _check_picture(args) -> None:
    """--picture: a .png, not one of the other outputs (CliError)."""
    from jaxphong.cli import CliError
    from jaxphong.cli import same_file

    if not args.picture:
        return
    if not args.picture.lower().endswith(".png"):
        raise CliError(f"--picture: {args.picture}: must end in .png")
    for flag, other in (("--out", args.out), ("--mtl", args.mtl)):
        if other and same_file(args.picture, other):
            raise CliError(f"--picture: {args.picture} is also {flag}; give them different names")


def _render_results(sub) -> None:
    """`jaxphong render RESULT.json [--target-index K]`: the renderer's command, which reads
    a scene file, also renders the fitted scene of a fit's result (the renderer knows no
    results: fitting hands it the scene)."""
    render = sub.choices.get("render")
    if render is None:
        return
    render.add_argument("--target-index", type=int, metavar="K",
                        help="with a RESULT.json of `jaxphong fit`: render the fitted scene of target K (default 0)")
    from ._result_scene import is_result  # (imports nothing)

    render.set_defaults(func=cmd_render, not_a_scene=is_result)


def cmd_render(args) -> int:
    """The renderer's `render`, its scene taken from a RESULT.json where one is given."""
    from jaxphong import cli

    from ._result_scene import load_scene_or_result
    return cli.cmd_render(args, load_scene=lambda path, **options: load_scene_or_result(path, args.target_index,
                                                                                          **options))


def _report(result) -> None:
    """The outcome in a few lines: whether to trust it, the values with their errors, and
    what is wrong when it is not to be trusted."""
    import numpy as np

    code = exit_code(result)
    detail = "" if result.message == result.status else f" ({result.message})"
    head = {EXIT_OK: "ok: converged", EXIT_FLAGGED: "flagged: converged, but not to be trusted",
            EXIT_NOT_CONVERGED: f"not converged: {result.status}{detail}",
            EXIT_INTERRUPTED: f"interrupted{detail}"}[code]
    level = f", noise {result.noise:.3g}" if result.noise is not None else ""
    print(f"{head}; {result.steps} steps, rmse {result.initial_rmse:.3g} -> {result.rmse:.3g}{level}")
    for source in result.sources:  # how each target file was decoded, and why
        if source.get("path"):
            bits = f", {source['bits']}-bit" if source.get("bits") else ""
            print(f"  target {os.path.basename(source['path'])}: {source['format']}{bits}, read as "
                  f"{source['encoding']} ({source['why']})")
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
    import math
    import time

    import numpy as np

    import jaxphong as jp
    from jaxphong.cli import CliError
    from jaxphong.files import atomic_write_bytes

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
    # Exact sizes: one fixed problem, compiled once for its own pixel counts, whose steps
    # then shade only its covered pixels (8x cheaper than every pixel of both images).
    result = fit(scenes_guess, targets, free, buckets=False,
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
    """The `jaxphong` command: the renderer's commands (render, export, cache) and fit,
    fit-many, demo. Returns the exit status; Ctrl-C or SIGTERM while a command runs is one
    line on stderr and 130 or 143 (`fitting._interrupts`; before that, in the `jaxphong`
    process, `console`'s handling ends it at once)."""
    import contextlib

    from jaxphong import cli

    from ._interrupts import stop_signals

    stops = []

    @contextlib.contextmanager
    def running():
        with stop_signals() as stop:
            stops.append(stop)
            yield

    try:
        code = cli.main(argv, more_commands=(add_commands,), input_errors=_fit_errors, catch_interrupt=False,
                        running=running)
    except BaseException as e:
        if not stops or stops[-1].signum is None:
            raise
        stops[-1].kept.append(e)  # (see `fitting._interrupts.keep`)
        # Whatever the interrupt broke on its way out is the interrupt: it may come as
        # another error, raised where it landed.
        print(f"jaxphong{_command_name(argv)}: {stops[-1].what}", file=sys.stderr)
        code = EXIT_INTERRUPTED
    if code == EXIT_INTERRUPTED and stops and stops[-1].code is not None:
        code = stops[-1].code  # 143 for SIGTERM
    # What an interrupt unwound (`Stop.kept`) stays alive until `console` ends the process:
    # freed here, it could free a cut-short compilation under XLA's threads.
    global _last_stop
    _last_stop = stops[-1] if stops else None
    return code


_last_stop = None  # the last command's `Stop` (see the end of `main`); one at most


def _fit_errors() -> tuple:
    """fitting's exceptions that mean bad input (imported when an error comes)."""
    from . import FitError, ParameterError

    return (FitError, ParameterError)


def _command_name(argv) -> str:
    """" fit" for `jaxphong fit ...` (for a message), else ""."""
    words = sys.argv[1:] if argv is None else list(argv)
    name = next((w for w in words if not w.startswith("-")), "")
    return f" {name}" if name in ("render", "export", "cache", "fit", "fit-many", "demo") else ""


def console():
    """The `jaxphong` command as a process (`python -m fitting.cli` too): `main`, then its
    exit status. Until `main` handles them, and after, SIGINT and SIGTERM end the process
    at once (one line, 128 + the signal's number): nothing is written then. A run that
    loaded JAX ends with `os._exit`, skipping the interpreter's teardown (an interrupted
    one: `fitting._interrupts`; a finished one: `end_without_teardown`)."""
    import signal

    def at_once(signum, frame):  # (until `exit_at_once` below: `_interrupts` takes a moment to load)
        os.write(2, f"jaxphong{_command_name(None)}: interrupted\n".encode())
        os._exit(128 + signum)

    signal.signal(signal.SIGINT, at_once)
    signal.signal(signal.SIGTERM, at_once)
    from ._interrupts import end_without_teardown, exit_at_once, flush

    exit_at_once(f"jaxphong{_command_name(None)}")
    code = main()
    flush()
    if code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        os._exit(code)
    if "jax" in sys.modules:
        end_without_teardown(code)
    sys.exit(code)


if __name__ == "__main__":
    console()
