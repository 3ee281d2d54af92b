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


def test_a_cache_directory_others_can_write_is_refused_and_keeps_its_mode(tmp_path):
    root = tmp_path / "shared"
    root.mkdir()
    os.chmod(root, 0o777)
    r = python(_COMPILE_ONE, {"JAXPHONG_CACHE_DIR": str(root)})
    assert r.returncode == 0, r.stderr
    assert _lines(r.stdout)["enabled"] == "False"
    assert r.stderr.count("\n") == 1 and "group or others can write it" in r.stderr and str(root) in r.stderr
    assert stat.S_IMODE(os.stat(root).st_mode) == 0o777 and list(root.iterdir()) == []


def test_a_shared_sticky_folder_keeps_its_mode_and_holds_a_private_one(tmp_path):
    root = tmp_path / "tmp-like"
    root.mkdir()
    os.chmod(root, 0o1777)
    r = python(_COMPILE_ONE, {"JAXPHONG_CACHE_DIR": str(root)})
    assert r.returncode == 0 and _lines(r.stdout)["enabled"] == "True", r.stderr
    assert stat.S_IMODE(os.stat(root).st_mode) == 0o1777
    (folder,) = root.iterdir()
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700


class _Plant:
    """A file that runs code when unpickled (as a compiled program once was): it must never be."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):  # unpickled, it is `os.system("touch MARKER")`: nothing of this module
        return (os.system, ("touch " + self.marker,))


@pytest.fixture(scope="module")
def rendered_cache(tmp_path_factory):
    """(a cache root that one render filled, that render's image): copied by each test
    that spoils it, so that the render runs in one process, not one per test."""
    root = tmp_path_factory.mktemp("rendered") / "cache"
    clean = root.parent / "clean.npy"
    r = cli("render", "--size", "24x20", "--out", str(clean), env={"JAXPHONG_CACHE_DIR": str(root)})
    assert r.returncode == 0 and r.stderr == "", r.stderr
    return root, clean


@pytest.mark.parametrize("how", ["world-writable folder", "group-writable file", "another user's file", "a link"])
def test_a_planted_file_makes_the_cache_unused_runs_nothing_and_the_image_is_clean(tmp_path, how, rendered_cache):
    import pickle

    import numpy as np

    root = tmp_path / "cache"
    shutil.copytree(rendered_cache[0], root, symlinks=True)  # (modes kept: the folder's is 0o700)
    env = {"JAXPHONG_CACHE_DIR": str(root)}
    clean = rendered_cache[1]
    (folder,) = root.iterdir()
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700
    marker = tmp_path / "it-ran"
    planted = pickle.dumps(_Plant(marker))
    for entry in folder.iterdir():  # every kept program replaced by the plant
        entry.write_bytes(planted)
    target = folder / ("program-visibility-0.xla" if how != "a link" else "trace-visibility-0.jaxexport")
    target.write_bytes(planted)
    if how == "world-writable folder":
        os.chmod(folder, 0o777)
    elif how == "group-writable file":
        os.chmod(folder, 0o755)  # others may enter: the file's mode matters
        os.chmod(target, 0o664)
    elif how == "another user's file":
        if os.geteuid() != 0:
            pytest.skip("making a file of another user needs root (CI runs as root)")
        os.chown(target, 65534, 65534)
    else:
        target.unlink()
        target.symlink_to(tmp_path / "elsewhere")
    again = tmp_path / "again.npy"
    r = cli("render", "--size", "24x20", "--out", str(again), env=env)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("\n") == 1 and "compilation cache not used" in r.stderr and str(folder) in r.stderr, r.stderr
    assert not marker.exists()
    np.testing.assert_array_equal(np.load(again), np.load(clean))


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


def test_cli_cache_command_shows_and_clears_and_can_be_switched_off(tmp_path, rendered_cache):
    env = {"JAXPHONG_CACHE_DIR": str(tmp_path / "c")}
    shutil.copytree(rendered_cache[0], tmp_path / "c", symlinks=True)  # a cache that holds programs
    shown = cli("cache", env=env)
    assert shown.returncode == 0, shown.stderr
    assert str(tmp_path / "c") in shown.stdout and " 0 programs" not in shown.stdout
    folder = next((tmp_path / "c").iterdir())
    assert any(folder.iterdir())
    cleared = cli("cache", "--clear", env=env)
    assert cleared.returncode == 0 and "cleared" in cleared.stdout
    assert list((tmp_path / "c").iterdir()) == []
    # Bad input is refused before the cache is touched: no directory, even switched on.
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene = tmp_path / "s.json"
    scene.write_text('{"mesh": {"path": "tri.obj"}, "materials": {"nowhere": {"shininess": 10}}}')
    shutil.rmtree(tmp_path / "c", ignore_errors=True)
    r = cli("render", str(scene), "--out", str(tmp_path / "x.npy"), env=env)
    assert r.returncode == 2 and "no usemtl groups" in r.stderr and not (tmp_path / "c").exists(), r.stderr
    # Switched off, a command that runs does not even create the directory; on, it does.
    for extra_env, flag in (({"JAXPHONG_CACHE": "off"}, ()), ({}, ("--no-cache",)), ({}, ())):
        shutil.rmtree(tmp_path / "c", ignore_errors=True)
        r = cli(*flag, "render", "--size", "8x6", "--out", str(tmp_path / "x.npy"), env={**env, **extra_env})
        assert r.returncode == 0, r.stderr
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
    from jaxphong._compile import cache as _cache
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
    events = []
    jax.monitoring.register_event_listener(lambda e, **k: events.append(e))
    jp.enable_cache()
    truth = jp.load_scene(jp.example_path("spot.json")).replace(width=48, height=40)
    target = np.asarray(jp.render(jp.simplify(truth)))
    guess = truth.replace(material=jp.Material(ambient=truth.material.ambient, diffuse=[0.4, 0.4, 0.4, 1],
                                               specular=[0.3, 0.3, 0.3, 1], shininess=12.0))
    r = fitting.fit(guess, target, "kd,ks,shininess")
    print(json.dumps({"traced": traced, "lowered": lowered, "compiled": compiled, "params": r.params,
                      "steps": r.steps, "ok": r.ok,
                      "misses": events.count("/jax/compilation_cache/cache_misses")}))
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
    # Nor did XLA compile anything again: every program came from the compilation cache.
    kept_names = {f"jit(kept_{n})" for n in kept}
    assert kept_names <= set(first["compiled"]), first["compiled"]
    assert first["misses"] > len(kept) and second["misses"] == 0, (first["misses"], second["misses"])
    folder = next(p for p in tmp_path.iterdir() if p.is_dir())
    assert {f"trace-{n.replace('_', '-')}" for n in kept} <= {p.name.rsplit("-", 1)[0] for p in folder.iterdir()}
    assert second["params"] == first["params"] and second["steps"] == first["steps"] and second["ok"]


def test_a_kept_trace_is_keyed_by_the_code_and_versions(tmp_path, monkeypatch):
    import jax.numpy as jnp

    from jaxphong._compile import kept as _kept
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
    # What the caller passes as `key` (fitting: its solver libraries' versions) keys it too.
    _kept._load_or_export(str(tmp_path), "t", fun, leaves, treedef, keys, (("optimistix", "9.9"),))
    assert len(traces()) == 4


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


@pytest.fixture
def kept_folder(tmp_path, monkeypatch):
    """`kept_call` keeping its programs in `tmp_path`, with an in-process table of its own."""
    from jaxphong._compile import cache as _cache, kept as _kept
    os.chmod(tmp_path, 0o700)
    monkeypatch.setitem(_cache._state, "path", str(tmp_path))
    monkeypatch.setattr(_kept, "_memory", {})
    return tmp_path


def _times_two(x, k):
    return (x * k,)


def test_swapped_kept_traces_are_misses_and_the_values_right(kept_folder):
    import jax.numpy as jnp
    import numpy as np

    from jaxphong._compile import kept as _kept
    x, k = jnp.arange(5.0), _unique()
    plus, times = _kept.kept_call("p", _plus, x, k)[0], _kept.kept_call("q", _times_two, x, k)[0]
    (a,) = kept_folder.glob("trace-p-*")
    (b,) = kept_folder.glob("trace-q-*")
    data_a, data_b = a.read_bytes(), b.read_bytes()
    a.write_bytes(data_b)
    b.write_bytes(data_a)
    _kept._memory.clear()
    np.testing.assert_array_equal(_kept.kept_call("p", _plus, x, k)[0], plus)
    np.testing.assert_array_equal(_kept.kept_call("q", _times_two, x, k)[0], times)
    # Each file was a miss (another key's), removed and written again for its own key.
    head = lambda data: data.split(b"\n", 1)[0]
    assert head(a.read_bytes()) == head(data_a) and head(b.read_bytes()) == head(data_b)
    assert head(data_a) != head(data_b)


def test_a_kept_program_is_one_program_whether_its_inputs_are_committed_or_not(kept_folder):
    # A fit's first step takes its start (uncommitted), later steps the last step's output
    # (committed): JAX would lower and compile (or load) a second program for them.
    import jax
    import numpy as np

    from jaxphong._compile import kept as _kept
    lowered = []
    on = lambda event, seconds, fun_name="?", **_: lowered.append(fun_name) if event.endswith(
        "jaxpr_to_mlir_module_duration") else None
    jax.monitoring.register_event_duration_secs_listener(on)
    try:
        k = _unique()
        loose = jax.device_put(np.arange(4.0, dtype=np.float32))
        placed = jax.device_put(np.arange(4.0, dtype=np.float32), jax.devices()[0])
        assert not loose.committed and placed.committed
        first = _kept.kept_call("c", _plus, loose, k)[0]
        second = _kept.kept_call("c", _plus, placed, k)[0]
        third = _kept.kept_call("c", _plus, np.arange(4.0, dtype=np.float32), k)[0]
    finally:
        jax.monitoring.unregister_event_duration_listener(on)
    assert lowered.count("jit(kept_c)") == 1, lowered
    for out in (first, second, third):
        np.testing.assert_array_equal(np.asarray(out), np.arange(4.0) + k)


def test_a_kept_trace_others_could_write_is_not_loaded(kept_folder):
    import jax.numpy as jnp

    from jaxphong._compile import kept as _kept
    _kept.kept_call("g", _plus, jnp.arange(4.0), _unique())
    (path,) = kept_folder.glob("trace-g-*")
    key = path.read_bytes().split(b"\n", 1)[0][len(_kept._TRACE_MAGIC):].decode()
    assert _kept._read_trace(str(path), key) is not None
    os.chmod(kept_folder, 0o755)  # others may enter the folder: then a file's mode matters
    os.chmod(path, 0o664)
    assert _kept._read_trace(str(path), key) is None
    os.chmod(path, 0o644)
    assert _kept._read_trace(str(path), key) is not None
    os.chmod(kept_folder, 0o700)  # no one else can enter: a umask of 002's files are safe
    os.chmod(path, 0o664)
    assert _kept._read_trace(str(path), key) is not None


_FULL_DISK = """
    import resource, sys
    # Files of at most 1 KB (a write past that fails as on a full disk, EFBIG; Python
    # ignores the SIGXFSZ it comes with): every compiled program is larger.
    resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))
    import jax, jax.numpy as jnp, jaxphong as jp
    print("enabled", jp.enable_cache())
    jax.block_until_ready(jax.jit(lambda x: jnp.cumsum(jnp.sin(x) * 3))(jnp.arange(300.0)))
    jax.block_until_ready(jax.jit(lambda x: jnp.cumsum(jnp.cos(x) * 5))(jnp.arange(300.0)))
    print("path", jp.cache_info().path)
"""


def test_a_full_disk_is_one_line_and_leaves_no_part_of_an_entry(tmp_path):
    r = python(_FULL_DISK, {"JAXPHONG_CACHE_DIR": str(tmp_path / "c")})
    assert r.returncode == 0, r.stderr
    assert _lines(r.stdout)["enabled"] == "True"
    assert r.stderr.count("\n") == 1 and "compilation cache: cannot write" in r.stderr, r.stderr
    assert "Warning" not in r.stderr
    folder = _lines(r.stdout)["path"]
    names = set(os.listdir(folder))
    entries = [n for n in names if n.endswith("-cache")]
    assert all(n[:-len("-cache")] + "-atime" in names for n in entries), names
    assert not [n for n in names if n.startswith(".tmp-")], names


def test_a_part_entry_left_by_a_crash_is_removed_at_start(tmp_path):
    from jaxphong._compile import cache as _cache
    (tmp_path / "abc-cache").write_bytes(b"cut sho")
    (tmp_path / "def-cache").write_bytes(b"whole")
    (tmp_path / "def-atime").write_bytes(b"12345678")
    assert _cache.remove_partial_entries(str(tmp_path)) == 1
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == ["def-atime", "def-cache"]


def test_kept_call_inside_jit_is_the_function_itself():
    # (A compiled program of its own there would be a nested jit with XLA options, which
    # JAX refuses.)
    import jax
    import jax.numpy as jnp
    import numpy as np

    double = jax.jit(lambda x: jp.kept_call("inside-jit", lambda y: (y * 2,), x)[0])
    np.testing.assert_array_equal(np.asarray(double(jnp.arange(3.0))), [0.0, 2.0, 4.0])
    grad = jax.grad(lambda x: jp.kept_call("inside-grad", lambda y: (jnp.sum(y ** 2),), x)[0])
    np.testing.assert_array_equal(np.asarray(grad(jnp.arange(3.0))), [0.0, 2.0, 4.0])
