"""The `jaxphong` command line: a thin layer over the library.

    jaxphong render [SCENE.json] --out OUT.png|OUT.npy [--shading S] [--size WxH]
    jaxphong fit --scene S.json --target T.png ... --free kd,ks,shininess --out RESULT.json
    jaxphong demo [--out DIR]            (fit and demo come from `fitting.cli`)
    jaxphong export SCENE.json --obj OUT.obj   (and OUT.mtl beside it)
    jaxphong cache [--clear]

Compiled programs are kept on disk between runs (see `jaxphong cache`); `--no-cache` or
JAXPHONG_CACHE=off turns that off. Errors in the input are one readable line on stderr and exit code 2,
before JAX is loaded wherever they can be found without it (each command's `check`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

from ._errors import CliError  # (one class, also when run as __main__)
from .exit_codes import EXIT_BAD_INPUT, EXIT_INTERRUPTED


def _size(text: str) -> tuple[int, int]:
    from ._limits import MAX_IMAGE_SIDE

    try:
        w, h = text.lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise CliError(f"--size: expected WIDTHxHEIGHT such as 512x384, got {text[:40]!r}") from None
    if w <= 0 or h <= 0:
        raise CliError(f"--size: width and height must be positive, got {text[:40]!r}")
    if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE:
        raise CliError(f"--size: width and height must be at most {MAX_IMAGE_SIDE}, got {text[:40]!r}")
    return w, h


def check_out_dir(path: str, flag: str) -> None:
    """An output's directory must exist and be writable before any work starts, and the
    output must not be a directory (nothing half-written, no work lost at the end)."""
    if os.path.isdir(path):
        raise CliError(f"{flag}: {path} is a directory; give a file name")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise CliError(f"{flag}: {path}: directory {directory} does not exist")
    if not os.access(directory, os.W_OK | os.X_OK):
        raise CliError(f"{flag}: {path}: directory {directory} is not writable")


def same_file(a: str, b: str) -> bool:
    """Whether two paths name one file (through links too), existing or not."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    return os.path.exists(a) and os.path.exists(b) and os.path.samefile(a, b)


def mesh_file(scene, scene_path: str) -> str:
    """The path of `scene`'s mesh file, a relative one taken from the scene file's directory."""
    return os.path.join(os.path.dirname(os.path.abspath(scene_path)), scene.mesh_path or "")


def mesh_files(scene, scene_path: str) -> list[str]:
    """Every mesh file `scene` was read from: its `mesh`, or each of its `meshes`."""
    if scene.origin is not None and scene.origin.objects:
        return [o.path for o in scene.origin.objects]
    return [mesh_file(scene, scene_path)]


def scene_inputs(scene, scene_path: str) -> list[str]:
    """Every file a scene read from `scene_path` comes from: the scene file, its meshes,
    and the material libraries they name (read or not): what no output may replace."""
    from ._obj import mtllib_paths

    meshes = mesh_files(scene, scene_path)
    return [scene_path, *meshes, *(lib for m in meshes for lib in mtllib_paths(m))]


def check_not_an_input(path: str, flag: str, inputs) -> None:
    """Refuse an output that would replace one of the command's input files."""
    for given in inputs:
        if given and same_file(path, given):
            raise CliError(f"{flag}: {path} is an input of this command ({given}); "
                           "outputs never replace inputs, give another name")


def check_scene_file(path: str, allow_outside: bool = False, not_a_scene=None):
    """A scene file must be there, be JSON, hold values a scene may have, and name OBJ,
    .mtl and texture files that read as `jaxphong.load_scene` reads them (SceneError
    naming it, the key and the value, or the file:line): checked without JAX
    (`jaxphong._scene_values`, `jaxphong._scene_meshes`), what is read kept for
    `load_scene`. `not_a_scene(data)`: whether parsed JSON is another kind of file the
    command reads (the layer above's; its values are checked as it is read).

    Returns:
        (`_scene_meshes.Outline`, the values `_scene_values.scene_values` reads: "lights",
        "width", "height", ...), or None for what `not_a_scene` takes."""
    from ._scene_json import read_scene_json
    from ._scene_meshes import check_meshes
    from ._scene_values import default_dtype, scene_values

    data = read_scene_json(path)
    if not_a_scene is not None and not_a_scene(data):
        return None
    base_dir = os.path.dirname(os.path.abspath(path))
    r, top, values = scene_values(data, source=path, base_dir=base_dir, dtype=default_dtype(),
                                  allow_outside=allow_outside)
    return check_meshes(r, top, values, base_dir), values


def check_input_file(path: str, what: str = "an image file") -> None:
    """An input file must be there, not a folder, and readable (CliError, in the words of
    the readers themselves): checked without JAX, before any work. What it holds is
    checked as it is read."""
    if os.path.isdir(path):
        raise CliError(f"{path}: is a directory, not {what}")
    if not os.path.lexists(path):
        raise CliError(f"{path}: file not found")
    try:
        with open(path, "rb"):
            pass
    except OSError as e:
        raise CliError(f"{path}: cannot open ({e.strerror or e})") from None


def check_render(args) -> None:
    """`jaxphong render`'s arguments, checked before JAX is loaded (CliError, SceneError):
    the output's name and folder, --shading, --size, and that the scene file is JSON."""
    from ._examples import example_path
    from ._limits import SHADINGS

    out = args.out
    if not (out.lower().endswith(".png") or out.lower().endswith(".npy")):
        raise CliError(f"--out: {out}: must end in .png (8-bit) or .npy (float32)")
    check_out_dir(out, "--out")
    scene_path = args.scene or example_path("spot.json")
    check_not_an_input(out, "--out", [scene_path])
    if args.shading and args.shading not in SHADINGS:
        raise CliError(f"--shading: expected one of {list(SHADINGS)}, got {args.shading!r}")
    if args.size:
        _size(args.size)
    check_scene_file(scene_path, args.allow_outside_files, getattr(args, "not_a_scene", None))


def cmd_render(args, load_scene=None) -> int:
    """`jaxphong render` (its arguments checked by `check_render`); `load_scene(path)` reads
    the scene (default `jaxphong.load_scene`: the layer above passes its own, for files it
    knows)."""
    import jaxphong as jp
    from jaxphong._io import write_image

    out = args.out
    scene_path = args.scene or jp.example_path("spot.json")
    scene = (load_scene or jp.load_scene)(scene_path, allow_outside=args.allow_outside_files)
    check_not_an_input(out, "--out", scene_inputs(scene, scene_path))
    changes = {}
    if args.shading:
        changes["shading"] = args.shading
    if args.size:
        changes["width"], changes["height"] = _size(args.size)
    if changes:
        scene = scene.replace(**changes)
    # Eagerly: two programs, visibility (the mesh padded to its size bucket) and lighting,
    # each reused by any scene of similar size (and kept on disk, see `jaxphong cache`).
    image = jp.render(jp.simplify(scene))
    write_image(out, image)
    print(f"wrote {out} ({scene.width}x{scene.height}, {scene.shading} shading, "
          f"{scene.mesh.faces.shape[0]} triangles)")
    return 0


def check_export(args) -> None:
    """`jaxphong export`'s arguments, checked before JAX is loaded (CliError, SceneError)."""
    out = args.obj
    if not out.lower().endswith(".obj"):
        raise CliError(f"--obj: {out}: must end in .obj")
    check_out_dir(out, "--obj")
    mtl = os.path.splitext(out)[0] + ".mtl"
    if any(c.isspace() for c in os.path.basename(mtl)):
        raise CliError(f"--obj: {out}: a file name with spaces cannot be named by the OBJ's mtllib line")
    for path in (out, mtl):
        check_not_an_input(path, "--obj", [args.scene])
    check_scene_file(args.scene, args.allow_outside_files)


def cmd_export(args) -> int:
    """The scene's mesh as OBJ (placed and concatenated as it is drawn) and its materials
    as an .mtl of the same name beside it (its arguments checked by `check_export`)."""
    import warnings

    import jaxphong as jp
    from jaxphong._errors import SceneWarning
    from jaxphong._io import atomic_write_text
    from jaxphong._obj import obj_text
    from jaxphong._mtl import mtl_text, scene_materials

    out = args.obj
    mtl = os.path.splitext(out)[0] + ".mtl"
    scene = jp.load_scene(args.scene, allow_outside=args.allow_outside_files)
    for path in (out, mtl):
        check_not_an_input(path, "--obj", scene_inputs(scene, args.scene))
    one = os.path.splitext(os.path.basename(scene.mesh_path or ""))[0].strip() or "material"
    materials, illum = scene_materials(scene, name=one.replace("#", "_"))
    if scene.back_material is not None:
        warnings.warn(f"{args.scene}: the back material is not written (an .mtl material has one side)",
                      SceneWarning, stacklevel=2)
    m = scene.mesh
    maps = _export_maps(scene, materials, mtl, [args.scene, *scene_inputs(scene, args.scene)])
    atomic_write_text(mtl, mtl_text(materials, illum, header=f"exported by jaxphong from {os.path.basename(args.scene)}",
                                    maps=maps))
    atomic_write_text(out, obj_text(m.vertices, m.normals, m.faces, m.face_material, list(materials),
                                    mtllib=os.path.basename(mtl),
                                    header=f"exported by jaxphong from {os.path.basename(args.scene)}",
                                    texcoords=m.texcoords, face_texcoords=m.face_texcoords,
                                    vertex_colors=m.vertex_colors))
    print(f"wrote {out} and {mtl} ({m.faces.shape[0]} triangles, {len(materials)} material"
          f"{'' if len(materials) == 1 else 's'})")
    return 0


def _export_maps(scene, materials, mtl: str, inputs) -> dict:
    """Write each material's texture map beside the .mtl as a 16-bit PNG (MTL-NAME.png);
    name -> (file name, wrap) for `mtl_text`."""
    from jaxphong._io import atomic_write_bytes
    from jaxphong._scene_save import diffuse_maps
    from jaxphong._texture_file import png_bytes

    out = {}
    stem = os.path.splitext(mtl)[0]
    for name, texture in zip(materials, diffuse_maps(scene)):
        if texture is None:
            continue
        path = f"{stem}-{''.join(c if c.isalnum() or c in '-_.' else '_' for c in name)}.png"
        check_not_an_input(path, "--obj", inputs)
        atomic_write_bytes(path, png_bytes(texture.texels))
        out[name] = (os.path.basename(path), texture.wrap)
    return out


def cmd_cache(args) -> int:
    from jaxphong._compile.cache import cache_info, clear_cache, disabled_by_environment

    if args.clear:
        freed = clear_cache()
        print(f"cleared {cache_info().root} ({freed / 2**20:.1f} MiB freed)")
        return 0
    info = cache_info()
    state = "off (JAXPHONG_CACHE=off)" if disabled_by_environment() else "on"
    print(f"compilation cache: {state}\n"
          f"  location: {info.root}\n"
          f"  this machine and JAX version: {os.path.basename(info.path)} ({info.entries} programs, "
          f"{info.kept} kept traces)\n"
          f"  size on disk: {info.bytes / 2**20:.1f} MiB (all versions; at most "
          f"JAXPHONG_CACHE_MAX_MB per version, default 2048)")
    return 0


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Help that shows an option's default where it has one worth showing."""

    def _get_help_string(self, action):
        if action.default in (None, False, argparse.SUPPRESS) or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def build_parser(more_commands=()) -> argparse.ArgumentParser:
    """The parser of the renderer's commands (render, export, cache), and of each `more_commands`
    callable's (given the subparsers: how the layer above adds `fit` and `demo`)."""
    formatter = _Formatter
    p = argparse.ArgumentParser(prog="jaxphong", formatter_class=formatter,
                                description="Render meshes with OpenGL's fixed-function lighting, and fit "
                                            "materials and lights to images.",
                                epilog="exit status: 0 success; 2 bad input (one line on stderr, nothing "
                                       "written); 130 interrupted (143 by SIGTERM). `jaxphong COMMAND --help` "
                                       "lists a command's options and the exit statuses of its own.")
    p.add_argument("--version", action=_Version, nargs=0, help="show the versions of jaxphong, JAX and optimistix, and exit")
    p.add_argument("--no-cache", action="store_true",
                   help="do not keep compiled programs on disk (also: JAXPHONG_CACHE=off)")
    p.add_argument("--allow-outside-files", action="store_true",
                   help="read the material libraries a mesh names (mtllib) outside the mesh's own folder too")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    r = sub.add_parser("render", help="render a scene file to PNG or .npy", formatter_class=formatter)
    r.add_argument("scene", nargs="?", help="scene JSON (default: the shipped spot example)")
    r.add_argument("--out", required=True, help="OUT.png (8-bit RGBA) or OUT.npy (float32 H x W x 4)")
    r.add_argument("--shading", help="flat | gouraud | phong (overrides the file)")
    r.add_argument("--size", help="WIDTHxHEIGHT (overrides the file)")
    r.set_defaults(func=cmd_render, check=check_render)
    e = sub.add_parser("export", help="write a scene's mesh (placed, as drawn) as OBJ + MTL",
                       formatter_class=formatter)
    e.add_argument("scene", help="scene JSON")
    e.add_argument("--obj", required=True, help="OUT.obj; its materials go to OUT.mtl beside it")
    e.set_defaults(func=cmd_export, check=check_export)
    c = sub.add_parser("cache", help="show where compiled programs are kept, and their size",
                       formatter_class=formatter)
    c.add_argument("--clear", action="store_true", help="remove every kept program")
    c.set_defaults(func=cmd_cache)
    for add in more_commands:
        add(sub, formatter)
    return p


class _Version(argparse.Action):
    """--version, its text looked up only when it is asked for (reading the installed
    packages' metadata takes a tenth of a second that every other command would pay)."""

    def __call__(self, parser, namespace, values, option_string=None):
        print(_version())  # on stdout, as argparse's own "version" action prints
        parser.exit()


def _version() -> str:
    from ._compile.versions import package_versions

    v = {k: x or "not installed" for k, x in package_versions(("jaxphong", "jax", "jaxlib", "optimistix")).items()}
    return f"jaxphong {v['jaxphong']} (jax {v['jax']}, jaxlib {v['jaxlib']}, optimistix {v['optimistix']})"


def _warnings_as_lines(command: str) -> None:
    """Show jaxphong's warnings about input files (`SceneWarning`) as one line each on
    stderr, "jaxphong COMMAND: warning: ...", without Python's source line."""
    import warnings

    from ._errors import SceneWarning

    previous = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, SceneWarning):
            print(f"jaxphong {command}: warning: {message}", file=sys.stderr)
        else:
            previous(message, category, filename, lineno, file, line)
    warnings.showwarning = show


def main(argv=None, more_commands=(), input_errors=(), catch_interrupt: bool = True,
         running=contextlib.nullcontext) -> int:
    """Run a command line. `more_commands`: see `build_parser`; `input_errors`: further
    exception types that mean bad input (one line on stderr, exit 2), or a function that
    returns them (imported only when an error comes); `catch_interrupt`: Ctrl-C is one
    line and 130 here (False: it propagates, for a caller that handles it); `running`:
    a context the command itself runs in (once JAX is loaded). The `jaxphong` command is
    `fitting.cli.main`, which adds fitting's commands and errors, and its own handling of
    signals: the renderer does not know the layer above it. Nothing that imports JAX
    runs before the arguments are read: `--help`, `--version` and a usage error answer
    at once."""
    parser = build_parser(more_commands)
    # argparse's own usage errors exit 2 with its message; that is one readable line too.
    args = parser.parse_args(argv)
    if args.command is None:  # `jaxphong` alone: what it can do
        parser.print_help()
        return 0
    args.argv = argv
    try:
        # What can be checked without JAX is checked first: bad input answers at once,
        # not after the seconds that loading JAX takes.
        if getattr(args, "check", None) is not None:
            args.check(args)
        # JAX and its C extension are loaded here, before `running`: a KeyboardInterrupt
        # raised inside a C extension's set-up can crash the process.
        import jax  # noqa: F401

        _warnings_as_lines(args.command)
        if args.command != "cache" and not args.no_cache:
            from jaxphong._compile.cache import disabled_by_environment, enable_cache
            if not disabled_by_environment():
                enable_cache()  # on failure: one line on stderr, and the run goes on
        with running(), _announcing(args.command != "cache" and sys.stderr.isatty()):
            return args.func(args)
    except KeyboardInterrupt:
        if not catch_interrupt:
            raise
        print(f"jaxphong {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        if not isinstance(e, _bad_input_errors(input_errors, e)):
            raise
        print(f"jaxphong {args.command}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


@contextlib.contextmanager
def _announcing(on: bool):
    """While the command runs, at a terminal, a first compilation of more than a second
    says what it is doing on stderr (`jaxphong.announce_compilation`); piped or captured,
    stderr holds only what went wrong."""
    if not on:
        yield
        return
    from jaxphong._compile.notice import announce_compilation

    announce_compilation(sys.stderr)
    try:
        yield
    finally:
        announce_compilation(None)


def _bad_input_errors(more, error) -> tuple:
    """The exception types that mean bad input: the renderer's and, unless `error` is one
    of those, `more` (see `main`: a function of the layer above may import JAX)."""
    from ._errors import MeshError, OutputError, SceneError

    own = (CliError, SceneError, MeshError, OutputError)
    return own if isinstance(error, own) else own + tuple(more() if callable(more) else more)


if __name__ == "__main__":
    sys.exit(main())
