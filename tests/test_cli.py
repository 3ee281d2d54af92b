"""The command line, end to end: in a subprocess as a user runs it, and in this process
(the same `main`) where a new process would only add JAX's start-up."""

import contextlib
import io
import json
import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

import jaxphong as jp
from fitting.cli import main


def run_process(*args, timeout=300):
    """The command as a user runs it: a new process."""
    return subprocess.run([sys.executable, "-m", "fitting.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def run(*args, cwd=None):
    """The command run in this process (`fitting.cli.main`, in `cwd`): a new process would
    pay JAX's import and loading the compiled programs again. The same exit code, stdout
    and stderr."""
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as e:  # argparse's usage errors
                code = e.code
    finally:
        os.chdir(here)
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def test_render_builtin_example_to_png(tmp_path):
    out = tmp_path / "spot.png"
    r = run_process("render", "--out", str(out))
    assert r.returncode == 0, r.stderr
    image = iio.imread(out)
    assert image.shape == (256, 256, 4) and image.dtype == np.uint8
    assert (image[..., 3] > 0).mean() > 0.1


def test_render_npy_with_overrides(tmp_path):
    out = tmp_path / "spot.npy"
    r = run("render", jp.example_path("spot.json"), "--out", str(out), "--size", "40x30", "--shading", "flat")
    assert r.returncode == 0, r.stderr
    image = np.load(out)
    assert image.shape == (30, 40, 4) and image.dtype == np.float32
    assert 0 <= image.min() and image.max() <= 1


@pytest.mark.parametrize("args,message", [
    (["render", "missing.json", "--out", "x.png"], "missing.json: scene file not found"),
    (["render", "--out", "x.jpg"], "must end in .png"),
    (["render", "--out", "x.png", "--size", "12by4"], "--size: expected WIDTHxHEIGHT"),
    (["render", "--out", "x.png", "--size", "0x4"], "must be positive"),
    (["render", "--out", "x.png", "--shading", "toon"], "--shading: expected one of"),
    (["render", "--out", "nodir/x.png"], "does not exist"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    r = run(*args, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert not any(p.name.startswith("x.") for p in tmp_path.iterdir())


def test_bad_scene_key_names_file_and_key(tmp_path):
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps({"mesh": {"path": jp.example_path("meshes/spot.obj")},
                                 "lights": [{"spot_cutoff": 100}]}))
    r = run("render", str(scene), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "s.json: lights[0].spot_cutoff: 100 is not in [0, 90] and not 180" in r.stderr


def test_existing_output_is_not_overwritten_on_error(tmp_path):
    out = tmp_path / "keep.png"
    out.write_bytes(b"precious")
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps({"mesh": {"path": "nothing.obj"}}))
    r = run("render", str(scene), "--out", str(out))
    assert r.returncode == 2 and out.read_bytes() == b"precious"


def test_the_renderer_does_not_import_the_fitting_layer():
    # Every jaxphong module, the command line's included: fitting builds on jaxphong, never
    # the other way round (the `jaxphong` command is fitting.cli.main).
    # One process: import them all, then run `python -m jaxphong.cli --help` (the
    # renderer's own command line, as __main__), then list what of fitting got imported.
    code = ("import contextlib, importlib, io, pkgutil, runpy, sys, jaxphong\n"
            "for m in pkgutil.iter_modules(jaxphong.__path__):\n"
            "    if m.name != '__main__':  # (runs the command line)\n"
            "        importlib.import_module('jaxphong.' + m.name)\n"
            "sys.argv = ['jaxphong.cli', '--help']\n"
            "shown = io.StringIO()\n"
            "with contextlib.redirect_stdout(shown), contextlib.suppress(SystemExit):\n"
            "    runpy.run_module('jaxphong.cli', run_name='__main__')\n"
            "print(shown.getvalue())\n"
            "print(sorted(n for n in sys.modules if n == 'fitting' or n.startswith('fitting.')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout
    commands = [line.split()[0] for line in r.stdout.split("COMMAND\n", 1)[1].split("\n\n")[0].splitlines()]
    assert commands == ["render", "export", "cache"], r.stdout


def test_files_are_written_and_replaced_with_the_umasks_mode(tmp_path):
    from jaxphong._io import atomic_write_text
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "new.txt", "x")
        existing = tmp_path / "old.txt"
        existing.write_text("y")
        os.chmod(existing, 0o604)
        atomic_write_text(existing, "z")
    finally:
        os.umask(old)
    assert os.stat(tmp_path / "new.txt").st_mode & 0o777 == 0o640  # 0666 less the umask, not 0600
    # A replaced file gets the umask's mode too, as README and docs/cli.md say.
    assert os.stat(existing).st_mode & 0o777 == 0o640 and existing.read_text() == "z"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.txt", "old.txt"]  # no temporary left


def test_the_package_list_does_not_take_folders_that_merely_start_with_jaxphong(tmp_path):
    # `jaxphong demo` writes ./jaxphong-demo/; a build from that tree must not package it.
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    from setuptools import find_packages
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with open(os.path.join(root, "pyproject.toml"), "rb") as fh:
        include = tomllib.load(fh)["tool"]["setuptools"]["packages"]["find"]["include"]
    for name in ("jaxphong", "jaxphong_demo", "fitting"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("")
    (tmp_path / "jaxphong-demo").mkdir()
    (tmp_path / "jaxphong-demo" / "__init__.py").write_text("")
    assert sorted(find_packages(str(tmp_path), include=include)) == ["fitting", "jaxphong"]
