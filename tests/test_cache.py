"""The persistent compilation cache: where it lives, who can read it, and that it is used."""

import os
import shutil
import stat
import subprocess
import sys
import textwrap

import pytest

import jaxphong as jp


def python(code: str, env: dict, timeout=300):
    full = {k: v for k, v in os.environ.items() if not k.startswith(("JAXPHONG_CACHE", "XDG_CACHE"))}
    full.update(env)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          env=full, timeout=timeout)


def cli(*args, env: dict):
    full = {k: v for k, v in os.environ.items() if not k.startswith(("JAXPHONG_CACHE", "XDG_CACHE"))}
    full.update(env)
    return subprocess.run([sys.executable, "-m", "fitting.cli", *args], capture_output=True, text=True,
                          env=full, timeout=300)


# One compiled function, and how many programs JAX loaded from the disk cache for it.
_COMPILE_ONE = """
    import jax, jax.numpy as jnp, jaxphong as jp
    hits = []
    jax.monitoring.register_event_listener(lambda e, **k: hits.append(e) if e == "/jax/compilation_cache/cache_hits" else None)
    print("enabled", jp.enable_cache())
    jax.block_until_ready(jax.jit(lambda x: jnp.sin(x) * 2 + 1)(jnp.arange(7.0)))
    print("hits", len(hits))
    info = jp.cache_info()
    print("path", info.path)
    print("entries", info.entries)
"""


def _lines(out: str) -> dict:
    return dict(line.split(" ", 1) for line in out.strip().splitlines())


def test_cache_is_private_keyed_by_machine_and_reused_by_the_next_process(tmp_path):
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    first = python(_COMPILE_ONE, env)
    assert first.returncode == 0, first.stderr
    got = _lines(first.stdout)
    assert got["enabled"] == "True" and got["hits"] == "0" and int(got["entries"]) >= 1
    root = tmp_path / "xdg" / "jaxphong"
    folder = os.path.basename(got["path"])
    import jax
    import jaxlib
    assert os.path.dirname(got["path"]) == str(root)
    assert folder.startswith(f"jax-{jax.__version__}-jaxlib-{jaxlib.__version__}-")
    for d in (root, root / folder):
        assert stat.S_IMODE(os.stat(d).st_mode) == 0o700, oct(os.stat(d).st_mode)
    second = python(_COMPILE_ONE, env)
    assert second.returncode == 0, second.stderr
    assert _lines(second.stdout)["hits"] == got["entries"]  # every program came from the disk


def test_a_cache_directory_others_can_write_is_made_private(tmp_path):
    root = tmp_path / "shared"
    root.mkdir()
    os.chmod(root, 0o777)
    r = python(_COMPILE_ONE, {"JAXPHONG_CACHE_DIR": str(root)})
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(os.stat(root).st_mode) == 0o700


def test_an_unusable_cache_directory_is_one_line_and_the_run_goes_on(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    env = {"JAXPHONG_CACHE_DIR": str(blocker / "cache")}
    r = python(_COMPILE_ONE, env)
    assert r.returncode == 0, r.stderr
    assert _lines(r.stdout)["enabled"] == "False"
    assert r.stderr.count("\n") == 1 and "compilation cache not used" in r.stderr, r.stderr
    out = tmp_path / "x.npy"
    r = cli("render", "--size", "32x24", "--out", str(out), env=env)
    assert r.returncode == 0 and out.exists(), r.stderr
    assert "compilation cache not used" in r.stderr and "Traceback" not in r.stderr


def test_importing_changes_no_jax_setting(tmp_path):
    r = python("""
        import jax
        before = dict(jax.config.values)
        import jaxphong, fitting
        changed = {k for k in before if jax.config.values.get(k) != before[k]}
        print("changed", sorted(changed))
    """, {"XDG_CACHE_HOME": str(tmp_path)})
    assert r.returncode == 0, r.stderr
    assert _lines(r.stdout)["changed"] == "[]"
    assert not (tmp_path / "jaxphong").exists()


def test_cli_cache_command_shows_and_clears_and_can_be_switched_off(tmp_path):
    env = {"JAXPHONG_CACHE_DIR": str(tmp_path / "c")}
    assert python(_COMPILE_ONE, env).returncode == 0
    shown = cli("cache", env=env)
    assert shown.returncode == 0, shown.stderr
    assert str(tmp_path / "c") in shown.stdout and " 0 programs" not in shown.stdout
    folder = next((tmp_path / "c").iterdir())
    assert any(folder.iterdir())
    cleared = cli("cache", "--clear", env=env)
    assert cleared.returncode == 0 and "cleared" in cleared.stdout
    assert list((tmp_path / "c").iterdir()) == []
    # Switched off, a command does not even create the directory (it would, before its
    # work starts, when on: the bad input below is found after that).
    for extra_env, flag in (({"JAXPHONG_CACHE": "off"}, ()), ({}, ("--no-cache",)), ({}, ())):
        shutil.rmtree(tmp_path / "c", ignore_errors=True)
        r = cli(*flag, "render", str(tmp_path / "missing.json"), "--out", str(tmp_path / "x.npy"),
                env={**env, **extra_env})
        assert r.returncode == 2 and "scene file not found" in r.stderr, r.stderr
        assert (tmp_path / "c").exists() == (not extra_env and not flag)


def test_clear_removes_only_what_jaxphong_made(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "jax-0-jaxlib-0-x-y").mkdir()
    (tmp_path / "jax-0-jaxlib-0-x-y" / "k-cache").write_bytes(b"1234")
    assert jp.clear_cache(str(tmp_path)) == 4
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_a_bad_size_bound_is_refused_clearly(tmp_path):
    r = python(_COMPILE_ONE, {"JAXPHONG_CACHE_DIR": str(tmp_path), "JAXPHONG_CACHE_MAX_MB": "lots"})
    assert r.returncode == 0, r.stderr
    assert "JAXPHONG_CACHE_MAX_MB" in r.stderr and _lines(r.stdout)["enabled"] == "False"


@pytest.mark.parametrize("value", ["0", "-5"])
def test_size_bound_must_be_positive(value, monkeypatch):
    from jaxphong import _cache
    monkeypatch.setenv("JAXPHONG_CACHE_MAX_MB", value)
    with pytest.raises(ValueError, match="positive"):
        _cache._max_bytes()


# A fit, and which functions JAX traced, lowered and compiled (or loaded from its
# compilation cache) to do it (from its monitoring events).
_FIT_TRACES = """
    import json, sys, jax, numpy as np, jaxphong as jp, fitting
    traced, lowered, compiled = [], [], []
    def on(e, s, fun_name="?", **k):
        if e.endswith("jaxpr_trace_duration"):
            traced.append((fun_name, s))
        elif e.endswith("jaxpr_to_mlir_module_duration"):
            lowered.append(fun_name)
        elif e.endswith("backend_compile_duration"):
            compiled.append(fun_name)
    jax.monitoring.register_event_duration_secs_listener(on)
    jp.enable_cache()
    truth = jp.load_scene(jp.example_path("spot.json")).replace(width=48, height=40)
    target = np.asarray(jp.render(jp.simplify(truth)))
    guess = truth.replace(material=jp.Material(ambient=truth.material.ambient, diffuse=[0.4, 0.4, 0.4, 1],
                                               specular=[0.3, 0.3, 0.3, 1], shininess=12.0))
    r = fitting.fit(guess, target, "kd,ks,shininess")
    print(json.dumps({"traced": traced, "lowered": lowered, "compiled": compiled, "params": r.params,
                      "steps": r.steps, "ok": r.ok}))
"""


def test_a_new_process_loads_the_kept_traces_and_gets_the_same_fit(tmp_path):
    import json
    env = {"JAXPHONG_CACHE_DIR": str(tmp_path)}
    runs = []
    for _ in range(2):
        r = python(_FIT_TRACES, env)
        assert r.returncode == 0, r.stderr
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    first, second = runs
    kept = {"visibility", "shade", "surface", "fit_init", "fit_step", "fit_state_jacobian"}
    assert kept <= {name for name, _ in first["traced"]}, first["traced"]
    # The second process traced none of the big functions (it loaded what the first kept),
    # only the thin wrappers that call them.
    assert not [n for n, _ in second["traced"] if n in kept], second["traced"]
    seconds = [sum(s for _, s in run["traced"]) for run in runs]
    assert seconds[1] < 0.25 * seconds[0], seconds
    # Nor did it lower them or look them up in XLA's cache: it loaded their compiled
    # programs (`program-*.xla`), the solver step's included, whose LAPACK calls (QR)
    # need JAX's LAPACK set up first (else a crash).
    kept_names = {f"jit(kept_{n})" for n in kept}
    assert kept_names <= set(first["lowered"]) and kept_names <= set(first["compiled"]), first["lowered"]
    assert not kept_names & set(second["lowered"] + second["compiled"]), (second["lowered"], second["compiled"])
    folder = next(p for p in tmp_path.iterdir() if p.is_dir())
    assert {f"program-{n.replace('_', '-')}" for n in kept} <= {p.name.rsplit("-", 1)[0] for p in folder.iterdir()}
    assert second["params"] == first["params"] and second["steps"] == first["steps"] and second["ok"]


def test_a_kept_trace_is_keyed_by_the_code_and_versions(tmp_path, monkeypatch):
    import jax.numpy as jnp

    from jaxphong import _kept
    fun = lambda x, k: (x * k,)
    leaves, treedef = jax_flatten((jnp.arange(3.0), 2))
    keys = tuple(_kept._leaf_key(x) for x in leaves)
    traces = lambda: sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("trace-"))
    _kept._load_or_export(str(tmp_path), "t", fun, leaves, treedef, keys)
    _kept._load_or_export(str(tmp_path), "t", fun, leaves, treedef, keys)
    assert len(traces()) == 1
    monkeypatch.setattr(_kept, "_environment", lambda source: "another version of the code")
    _kept._load_or_export(str(tmp_path), "t", fun, leaves, treedef, keys)
    assert len(traces()) == 2
    other = jax_flatten((jnp.arange(3.0), 3))  # a static value: part of the key
    _kept._load_or_export(str(tmp_path), "t", fun, other[0], other[1], tuple(_kept._leaf_key(x) for x in other[0]))
    assert len(traces()) == 3


def jax_flatten(tree):
    import jax
    return jax.tree.flatten(tree)


def _double_plus_one(x):
    return (x * 2 + 1,)


def _plus(x, k):
    return (x + k,)


def _unique() -> int:
    """A number no run before used: fixed in a program (a static argument), it makes one
    that neither JAX's compilation cache (the suite's, kept between runs) nor any kept
    file has seen, so that it is compiled here."""
    import time
    return time.time_ns() % 1_000_003


def _programs(folder):
    return sorted(p for p in folder.iterdir() if p.name.startswith("program-"))


@pytest.fixture
def kept_folder(tmp_path, monkeypatch):
    """`kept_call` keeping its programs in `tmp_path`, with an in-process table of its own."""
    from jaxphong import _cache, _kept
    monkeypatch.setitem(_cache._state, "path", str(tmp_path))
    monkeypatch.setattr(_kept, "_memory", _kept._Programs())
    return tmp_path


def test_a_damaged_compiled_program_is_removed_and_not_loaded(kept_folder):
    import jax.numpy as jnp
    import numpy as np

    from jaxphong import _kept
    tmp_path = kept_folder
    x, k = jnp.arange(5.0), _unique()
    first = _kept.kept_call("t", _plus, x, k)[0]
    (program,) = _programs(tmp_path)
    whole = program.read_bytes()
    assert whole.startswith(_kept._PROGRAM_MAGIC) and whole.split(b"\n")[1] == b"1 0"  # 1 result, no custom call
    # Cut short, of an older format, empty: not loaded but removed, and the same values
    # from the kept trace (XLA's program from JAX's cache, so not written again: see below).
    for damaged in (whole[:len(whole) // 2], b"jaxphong compiled program 2\n1 0\n" + whole.split(b"\n", 2)[2], b""):
        program.write_bytes(damaged)
        _kept._memory.clear()
        np.testing.assert_array_equal(_kept.kept_call("t", _plus, x, k)[0], first)
        assert _programs(tmp_path) == []
    program.write_bytes(whole)
    # Loaded whole: what runs inputs placed on another device is made from the kept trace
    # and the inputs' shapes (not the first call's arrays, which it does not hold).
    _kept._memory.clear()
    np.testing.assert_array_equal(_kept.kept_call("t", _plus, x, k)[0], first)
    (loaded,) = _kept._memory.values()
    np.testing.assert_array_equal(loaded._jitted()(x)[0], first)


def test_compiled_programs_stay_within_a_quarter_of_the_size_bound(tmp_path, monkeypatch):
    import os

    from jaxphong import _cache, _kept
    monkeypatch.setattr(_cache, "_max_bytes", lambda: 4000)
    for k in range(6):  # 6 x 300 bytes, oldest first
        p = tmp_path / f"program-x-{k}.xla"
        p.write_bytes(b"x" * 300)
        os.utime(p, (k, k))
    (tmp_path / "trace-x-0.jaxexport").write_bytes(b"y" * 3000)  # not a compiled program: kept
    _kept._evict_programs(str(tmp_path), 400)
    left = [p.name for p in _programs(tmp_path)]
    assert left == ["program-x-4.xla", "program-x-5.xla"]  # 2 x 300 + 400 <= 1000
    assert (tmp_path / "trace-x-0.jaxexport").exists()


def test_jax_clear_caches_lets_go_of_the_loaded_programs(tmp_path, monkeypatch):
    import jax
    import jax.numpy as jnp

    from jaxphong import _cache, _kept
    # (The module's own table, not the fixture's: what JAX's registry knows is that one.)
    monkeypatch.setitem(_cache._state, "path", str(tmp_path))
    _kept.kept_call("t", _double_plus_one, jnp.arange(3.0))
    assert len(_kept._memory) > 0
    jax.clear_caches()  # also what tests/conftest.py does to return memory mappings
    assert len(_kept._memory) == 0


def test_a_loaded_program_given_inputs_on_another_device_runs_them_where_they_are():
    from jaxphong import _kept

    class Refuses:
        def __call__(self, *arrays):
            raise ValueError("Computation was compiled for input shardings that disagree")

    calls = []
    program = _kept._OnDefaultDevice(Refuses(), lambda: calls.append(1) or (lambda *a: ("elsewhere", a)))
    assert program(1, 2) == ("elsewhere", (1, 2)) and program(3) == ("elsewhere", (3,))
    assert calls == [1]  # the jitted program is made once


def test_a_program_jax_loaded_from_its_cache_is_not_written_and_one_that_fails_to_run_is_removed(
        kept_folder, monkeypatch):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxphong import _kept
    tmp_path = kept_folder
    x, k = jnp.arange(6.0) - 2, _unique()
    first = _kept.kept_call("u", _plus, x, k)[0]  # compiled here: written
    (program,) = _programs(tmp_path)
    program.unlink()
    _kept._memory.clear()
    jax.clear_caches()
    # Compiled again, found in JAX's compilation cache (the suite's, tests/conftest.py):
    # such an executable serialises without its kernels' code, which a new process would
    # then miss ("Function ... not found"), so nothing is written.
    np.testing.assert_array_equal(_kept.kept_call("u", _plus, x, k)[0], first)
    assert _programs(tmp_path) == []

    class FailsToRun:
        def __call__(self, *arrays):
            raise RuntimeError("NOT_FOUND: Function iota.6_kernel not found")

    program.write_bytes(b"a file that loads and then fails")
    monkeypatch.setattr(_kept, "_read_program", lambda path, n_in: FailsToRun())
    _kept._memory.clear()
    np.testing.assert_array_equal(_kept.kept_call("u", _plus, x, k)[0], first)
    assert not program.exists()  # removed; the result came from the kept trace
