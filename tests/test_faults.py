"""Faults and hostile inputs: Ctrl-C and SIGTERM at any moment, outputs that would replace
an input, files a mesh names from outside its folder, and a manifest's repeated ids."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from test_cli import run
from test_fit_cli import write_scene

import jaxphong as jp
from jaxphong._io import write_image

EXAMPLES = os.path.dirname(jp.example_path("spot.json"))


def _env(cache: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAXPHONG_CACHE", "XDG_CACHE"))}
    env["JAXPHONG_CACHE_DIR"] = cache
    return env


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    """A guess scene and a target (the shipped spot at 64x64) to fit."""
    d = tmp_path_factory.mktemp("faults")
    truth = write_scene(d / "truth.json", diffuse=[0.7, 0.35, 0.2, 1], specular=[0.5, 0.5, 0.5, 1], shininess=30)
    write_image(d / "target.npy", jp.render(jp.simplify(jp.load_scene(truth))))
    write_scene(d / "guess.json", diffuse=[0.3, 0.6, 0.5, 1], specular=[0.2, 0.2, 0.2, 1], shininess=12)
    return d


# ------------------------------------------------------------------------- interrupts

def _signalled(argv, delay: float, sig, cache: str, cwd):
    """Start `python -m fitting.cli ARGV` on the cache folder `cache`, send `sig` after
    `delay` seconds; (exit status, stdout, stderr)."""
    p = subprocess.Popen([sys.executable, "-m", "fitting.cli", *argv], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=_env(cache), cwd=cwd)
    time.sleep(delay)
    p.send_signal(sig)
    out, err = p.communicate(timeout=300)
    return p.returncode, out, err


# A first run, every moment of which is spent before the solver starts: Python's start-up
# and importing JAX (from 1 s on: Python's own start-up, before any of jaxphong's code runs,
# took up to 0.3 s on the loaded CI machine), then tracing and compiling. The later moments
# are taken from the fit's own start (a timer started as `fitting.fit` is called, in the real
# process), since the time before it (importing, reading) differs from machine to machine
# more than a first fit's tracing and compiling take (about 1.8 s on the quiet CI machine).
_SIGINT_AFTER_FIT_STARTS = """
    import os, signal, sys, threading, fitting, fitting.cli
    fit = fitting.fit
    def interrupted_while_compiling(*args, **kwargs):
        threading.Timer(float(os.environ["AFTER_S"]), os.kill, (os.getpid(), signal.SIGINT)).start()
        return fit(*args, **kwargs)
    fitting.fit = interrupted_while_compiling
    sys.argv[0] = "jaxphong"
    fitting.cli.console()
"""


@pytest.mark.parametrize("moment", ["1.0 s", "2.0 s", "fit + 0.2 s", "fit + 0.8 s"])
def test_ctrl_c_in_a_first_fit_exits_130_with_one_line(problem, tmp_path, moment):
    out = tmp_path / "r.json"
    argv = ["fit", "--scene", "guess.json", "--target", "target.npy", "--free", "kd,ks,shininess", "--out", str(out)]
    if moment.startswith("fit"):
        env = {**_env(str(tmp_path / "cache")), "AFTER_S": moment.split()[-2]}
        p = subprocess.run([sys.executable, "-c", textwrap.dedent(_SIGINT_AFTER_FIT_STARTS), *argv],
                           capture_output=True, text=True, cwd=problem, timeout=300, env=env)
        code, stdout, stderr = p.returncode, p.stdout, p.stderr
    else:
        code, stdout, stderr = _signalled(argv, float(moment.split()[0]), signal.SIGINT, str(tmp_path / "cache"),
                                          problem)
    if code == 0:  # (a machine fast enough to finish first: nothing to check)
        pytest.fail(f"the fit finished before {moment}; choose an earlier moment ({stdout})")
    assert code == 130, (code, stderr)
    assert "Traceback" not in stderr and stderr.count("\n") == 1 and "interrupted" in stderr, stderr
    if out.exists():  # the solver had started: its best values so far
        assert json.loads(out.read_text())["status"] == "interrupted"


# SIGTERM while the solver runs (sent from its second step, in the real process: exit by
# os._exit, as a user's kill would end it), then a fit-many stopped while it compiles.
_SIGTERM_MID_SOLVE = """
    import os, signal, fitting, fitting.cli
    fit = fitting.fit
    def stopped_at_step_2(*args, callback=None, **kwargs):
        def step(i, *rest):
            if i == 2:
                os.kill(os.getpid(), signal.SIGTERM)
        return fit(*args, callback=step, **kwargs)
    fitting.fit = stopped_at_step_2
    fitting.cli.console()
"""


def test_sigterm_mid_solve_exits_143_with_the_best_values_so_far(problem, tmp_path):
    out = tmp_path / "r.json"
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(_SIGTERM_MID_SOLVE), "fit", "--scene", "guess.json",
                        "--target", "target.npy", "--free", "kd,ks,shininess", "--out", str(out)],
                       capture_output=True, text=True, cwd=problem, timeout=300,
                       env=_env(os.environ["JAXPHONG_CACHE_DIR"]))
    assert p.returncode == 143, p.stderr
    assert "Traceback" not in p.stderr and "stopped (SIGTERM)" in p.stderr, p.stderr
    result = json.loads(out.read_text())
    assert result["status"] == "interrupted" and result["steps"] == 2
    assert result["rmse"] < result["initial_rmse"]


@pytest.mark.parametrize("delay", [1.5, 4.0])
def test_ctrl_c_in_a_first_fit_many_exits_130_and_writes_only_what_it_fitted(problem, tmp_path, delay):
    manifest = tmp_path / "m.jsonl"
    manifest.write_text("".join(json.dumps({"id": f"p{i}", "scene": str(problem / "guess.json"),
                                            "target": str(problem / "target.npy")}) + "\n" for i in range(3)))
    out = tmp_path / "out.jsonl"
    code, stdout, stderr = _signalled(["fit-many", str(manifest), "--out", str(out), "--free", "kd"], delay,
                                      signal.SIGINT, str(tmp_path / "cache"), tmp_path)
    assert code == 130, (code, stdout, stderr)
    assert "Traceback" not in stderr and "interrupted" in stderr, stderr
    for line in (json.loads(x) for x in out.read_text().splitlines()) if out.exists() else ():
        assert line["status"] not in ("bad-input", "interrupted"), line


def test_a_second_signal_ends_the_process_at_once(tmp_path):
    # The first signal comes while a result is being written (`deferred`, which it does
    # not cut short), the second ends the process at once, with the first one's code.
    code = """
        import os, signal, time
        from fitting._interrupts import deferred, stop_signals
        with stop_signals():
            with deferred():
                os.kill(os.getpid(), signal.SIGINT)
                print("deferred", flush=True)
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(60)
    """
    start = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 130 and time.perf_counter() - start < 30, p.stderr
    assert p.stdout == "deferred\n" and "SIGINT again: stopping now" in p.stderr, (p.stdout, p.stderr)


def test_an_interrupt_python_swallowed_is_raised_again():
    from fitting._interrupts import stop_signals

    class Deleted:
        def __del__(self):  # Python ignores what is raised here ("Exception ignored in")
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(10**5):  # the handler runs in here
                pass

    before = signal.getsignal(signal.SIGINT)
    with stop_signals() as stop:
        with pytest.raises(KeyboardInterrupt):
            Deleted()
            for _ in range(500):
                time.sleep(0.01)
    assert stop.signum == signal.SIGINT and stop.redelivered >= 1
    assert signal.getsignal(signal.SIGINT) is before


def test_an_interrupt_lost_in_a_run_of_deletions_is_raised_at_the_next_step():
    # Freeing a compilation's objects is a long run of `__del__`s: the interrupt, and each
    # redelivery of it, can land in one, where Python swallows it. The solver loop's check
    # (`raise_if_lost`) raises it at its next step; no redelivery recurses.
    code = """
        import os, signal, sys, time
        from fitting._interrupts import raise_if_lost, stop_signals
        sent = []
        class Deleted:
            def __del__(self):
                if not sent:
                    sent.append(1)
                    os.kill(os.getpid(), signal.SIGINT)
                for _ in range(20000):  # the handler, and its redeliveries, run in here
                    pass
        with stop_signals() as stop:
            start = time.perf_counter()
            try:
                while time.perf_counter() - start < 20:
                    objs = [Deleted() for _ in range(200)]
                    del objs  # (no bytecode of this loop runs between the deletions)
                    raise_if_lost()  # a step
                print("not interrupted")
            except KeyboardInterrupt:
                print(f"interrupted {time.perf_counter() - start:.2f}", flush=True)
            time.sleep(0.2)  # (a redelivery still on its way lands here)
        print("done", stop.signum)
    """
    for _ in range(3):
        p = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=60)
        lines = p.stdout.split()
        assert p.returncode == 0 and lines[0] == "interrupted" and float(lines[1]) < 5, (p.stdout, p.stderr)
        assert lines[2:] == ["done", str(int(signal.SIGINT))], (p.stdout, p.stderr)
        assert "RecursionError" not in p.stderr and "Exception ignored" not in p.stderr, p.stderr


def test_problems_not_started_when_interrupted_are_not_setup_failures(problem, monkeypatch):
    import fitting
    from fitting import _many

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(_many, "_loop_cases", interrupted)
    scene = jp.load_scene(problem / "guess.json")
    target = np.load(problem / "target.npy")
    results = fitting.fit_many([scene, scene], [target, target], "kd")
    assert [r.status for r in results] == ["interrupted", "interrupted"]
    assert [r.setup_error for r in results] == [None, None]


# ------------------------------------------------------------------------- outputs and inputs

def _cornell(tmp_path, mtllib: str | None = None):
    """The shipped Cornell box copied to `tmp_path` (its OBJ naming `mtllib` if given)."""
    for name in ("cornell-box.obj", "cornell-box.mtl"):
        shutil.copy(os.path.join(EXAMPLES, "meshes", name), tmp_path / name)
    if mtllib is not None:
        obj = tmp_path / "cornell-box.obj"
        obj.write_text("\n".join(f"mtllib {mtllib}" if line.startswith("mtllib") else line
                                 for line in obj.read_text().splitlines()) + "\n")
    scene = json.load(open(jp.example_path("cornell-box.json")))
    scene["mesh"]["path"] = "cornell-box.obj"
    scene["image"] = {"width": 24, "height": 24}
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    return tmp_path / "scene.json"


def test_fit_mtl_onto_the_library_its_mesh_reads_is_refused_and_the_file_kept(tmp_path):
    scene = _cornell(tmp_path)
    write_image(tmp_path / "t.npy", np.zeros((24, 24, 4), np.float32))
    library = tmp_path / "cornell-box.mtl"
    before = library.read_bytes()
    r = run("fit", "--scene", str(scene), "--target", str(tmp_path / "t.npy"), "--free", "kd",
            "--out", str(tmp_path / "r.json"), "--mtl", str(library))
    assert r.returncode == 2 and "--mtl" in r.stderr and "is an input of this command" in r.stderr, r.stderr
    assert library.read_bytes() == before and not (tmp_path / "r.json").exists()
    r = run("render", str(scene), "--out", str(tmp_path / "cornell-box.mtl"))
    assert r.returncode == 2 and library.read_bytes() == before, r.stderr


def test_an_mtllib_outside_the_mesh_folder_is_refused_and_never_quoted(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\n")
    mesh_dir = tmp_path / "asset"
    mesh_dir.mkdir()
    for name in ("../secret.txt", str(secret)):
        scene = _cornell(mesh_dir, mtllib=name)
        r = run("render", str(scene), "--out", str(tmp_path / "x.npy"))
        assert r.returncode == 2 and "outside the mesh's folder" in r.stderr, r.stderr
        assert "root:x" not in r.stderr
        with pytest.raises(jp.SceneError, match="outside the mesh's folder"):
            jp.load_scene(scene)
    # Allowed, it is read; it is no material library, and not a word of it is shown.
    r = run("--allow-outside-files", "render", str(scene), "--out", str(tmp_path / "x.npy"))
    assert r.returncode == 2 and "not a material library" in r.stderr and "root:x" not in r.stderr, r.stderr
    assert "/bin/bash" not in r.stderr
    with pytest.raises(jp.SceneError, match="not a material library") as e:
        jp.load_scene(scene, allow_outside=True)
    assert "root:x" not in str(e.value)


@pytest.mark.parametrize("what", ["a directory", "a device or pipe"])
def test_an_mtllib_that_is_no_file_is_named_as_what_it_is(tmp_path, what):
    target = tmp_path / "lib.mtl"
    if what == "a directory":
        target.mkdir()
    else:
        os.mkfifo(target)  # opened, it would block the reader
    scene = _cornell(tmp_path, mtllib="lib.mtl")
    with pytest.warns(jp.SceneWarning, match=f"lib.mtl: {what}"):
        jp.load_scene(scene)


# ------------------------------------------------------------------------- fit-many ids

def test_a_repeated_id_is_bad_input_counted_and_never_replaces_the_first(problem, tmp_path):
    line = {"scene": str(problem / "guess.json"), "target": str(problem / "target.npy")}
    # Line 2 has no id (its id is "2") and line 3 names "2" too; line 4 repeats "a".
    rows = [{"id": "a", **line}, line, {"id": "2", **line}, {"id": "a", **line}]
    manifest = tmp_path / "m.jsonl"
    manifest.write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "out.jsonl"
    for attempt in range(2):  # and again, resumed: the same outcome
        r = run("fit-many", str(manifest), "--out", str(out), "--free", "kd,ks,shininess")
        assert r.returncode == 5, (r.stdout, r.stderr)
        assert "4 problems: 2 ok, 0 flagged, 0 not converged, 2 bad input" in r.stdout, r.stdout
        assert r.stderr.count("ids must be unique") == 2, r.stderr
        written = [json.loads(x) for x in out.read_text().splitlines()]
        assert [(w["id"], w["line"], w["outcome"]) for w in written] == [("a", 1, "ok"), ("2", 2, "ok")]


def test_an_output_the_disk_cannot_hold_is_one_line_and_the_old_file_kept(problem, tmp_path):
    # Files of at most 8 KB (a write past that fails as on a full disk): the image is 16 KB.
    out = tmp_path / "image.npy"
    out.write_bytes(b"the old file")
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192)); "
            "import fitting.cli; sys.argv[0] = 'jaxphong'; fitting.cli.console()")
    p = subprocess.run([sys.executable, "-c", code, "--no-cache", "render", "--size", "32x32", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, env=_env(os.environ["JAXPHONG_CACHE_DIR"]))
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and "cannot write" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert out.read_bytes() == b"the old file" and sorted(x.name for x in tmp_path.iterdir()) == ["image.npy"]


def test_an_interrupt_in_the_report_still_returns_the_solves_values(problem, monkeypatch):
    import fitting
    from fitting import _report

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # as Ctrl-C while the report's Jacobian compiles

    monkeypatch.setattr(_report, "_state_jacobian", interrupted)
    monkeypatch.setattr(_report, "identifiability", interrupted)
    scene = jp.load_scene(problem / "guess.json")
    r = fitting.fit(scene, np.load(problem / "target.npy"), "kd,ks,shininess")
    assert r.status == "interrupted" and "in the report" in r.message and r.steps > 0 and not r.ok
    np.testing.assert_allclose(r.params["material.diffuse"], [0.7, 0.35, 0.2], atol=2e-3)
    assert all(np.isinf(v).all() for v in r.stderr.values())


def test_an_interrupt_in_the_encoding_check_still_returns_the_solves_values(problem, tmp_path, monkeypatch):
    import fitting
    from fitting import _tone

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # as Ctrl-C while the check's refit compiles

    monkeypatch.setattr(_tone, "encoding_check", interrupted)
    target = tmp_path / "target.png"
    write_image(target, np.load(problem / "target.npy"))
    r = fitting.fit(jp.load_scene(problem / "guess.json"), str(target), "kd,ks,shininess")
    assert r.status == "interrupted" and "encoding check" in r.message and r.steps > 0 and not r.ok
    np.testing.assert_allclose(r.params["material.diffuse"], [0.7, 0.35, 0.2], atol=1e-2)
