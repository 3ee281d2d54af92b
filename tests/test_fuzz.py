"""Fuzzing the command line with damaged input: scene files, OBJ text, target arrays.

Whatever the input, `jaxphong render` and `jaxphong fit` end in one of two ways:

- exit 2 with one line on stderr naming the problem, and no output file; or
- a result: for render exit 0 and an image of the scene's size with every value finite
  and in [0, 1]; for fit an exit code that says whether to trust it (0 only when the
  result file says `ok`), and never 0 for a target the scene cannot explain.

Never a traceback (an exception out of `main`), never NaN. The commands run in this
process (`fitting.cli.main`), so that an escaping exception is seen as one, and the
programs a valid scene compiles are shared between examples.
"""

import contextlib
import copy
import io
import json
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fitting.cli import main

def fuzz(examples):
    """Hypothesis settings: fixed examples (derandomised: CI sees the same inputs every run)."""
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

QUAD = "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3 4\n"

BASE = {
    "image": {"width": 16, "height": 12},
    "background": [0, 0, 0, 0],
    "mesh": {"path": "quad.obj"},
    "shading": "gouraud",
    "specular_model": "blinn",
    "camera": {"eye": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fovy_deg": 45, "near": 0.1, "far": 10},
    "light_model": {"ambient": [0.2, 0.2, 0.2, 1], "local_viewer": False, "two_side": False},
    "lights": [{"position": [1, 1, 2, 1], "diffuse": [1, 1, 1, 1], "specular": [1, 1, 1, 1],
                "spot_direction": [0, 0, -1], "spot_cutoff": 180, "spot_exponent": 0,
                "constant_attenuation": 1, "linear_attenuation": 0.1, "quadratic_attenuation": 0}],
    "material": {"ambient": [0.2, 0.2, 0.2, 1], "diffuse": [0.6, 0.4, 0.3, 1], "specular": [0.5, 0.5, 0.5, 1],
                 "emission": [0, 0, 0, 1], "shininess": 20},
}


def run(*argv):
    """(exit code, stdout, stderr) of the command, run in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(["--no-cache", *argv])
        except SystemExit as e:  # argparse's usage errors
            code = e.code
    return code, out.getvalue(), err.getvalue()


def _paths(tree, prefix=()):
    """Every key path into a JSON tree (dict keys and list indices)."""
    yield prefix
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for k, v in items:
        yield from _paths(v, prefix + (k,))


PATHS = [p for p in _paths(BASE) if p]

# Numbers at the edges: past float32, subnormal, past int32, a boundary plus a hair.
EDGES = [0, -0.0, 1e-45, 1e-20, 1e39, -1e39, 3.5e38, 2 ** 31, 2 ** 63, 10 ** 400, 90.0000001, 180, 1e-7,
         float("nan"), float("inf"), -float("inf"), 16385, 0.5, -1]
json_leaf = (st.none() | st.booleans() | st.integers(-2 ** 70, 2 ** 70) | st.sampled_from(EDGES)
             | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=4))
json_value = st.recursive(json_leaf, lambda inner: st.lists(inner, max_size=5)
                          | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=8)


@st.composite
def damaged_scene_text(draw):
    doc = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS))
        parent = doc
        try:
            for k in path[:-1]:
                parent = parent[k]
            action = draw(st.sampled_from(["replace", "edge", "delete", "extend"]))
            if action == "delete":
                del parent[path[-1]]
            elif action == "extend" and isinstance(parent[path[-1]], list):
                parent[path[-1]].append(draw(json_leaf))
            elif action == "edge":
                parent[path[-1]] = draw(st.sampled_from(EDGES))
            else:
                parent[path[-1]] = draw(json_value)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier change removed this path
    text = json.dumps(doc)  # NaN and Infinity as Python writes them; big ints in full
    how = draw(st.sampled_from(["as is", "as is", "as is", "truncated", "nested", "top-level"]))
    if how == "truncated":
        text = text[:draw(st.integers(0, len(text) - 1))]
    elif how == "nested":
        text = "[" * 100_000 + "]" * 100_000
    elif how == "top-level":
        text = draw(st.sampled_from(["[]", "3", '"scene"', "null", ""]))
    return text


def check_render(code, out, err, path, expected_shape=None):
    if code == 0:
        image = np.load(path)
        assert image.ndim == 3 and image.shape[2] == 4, image.shape
        if expected_shape:
            assert image.shape[:2] == expected_shape
        assert np.all(np.isfinite(image)) and image.min() >= 0 and image.max() <= 1, (image.min(), image.max())
    else:
        assert code == 2, (code, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("jaxphong render: error: "), err
        assert not os.path.exists(path)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    (d / "quad.obj").write_text(QUAD)
    return d


@fuzz(60)
@given(text=damaged_scene_text())
def test_scene_files(workdir, text):
    scene, out = workdir / "scene.json", workdir / "out.npy"
    scene.write_text(text)
    if out.exists():
        out.unlink()
    check_render(*run("render", str(scene), "--out", str(out)), out)


obj_line = st.one_of(
    st.builds(lambda xs: "v " + " ".join(xs), st.lists(st.sampled_from(
        ["0", "1", "-1", "0.5", "1e39", "nan", "inf", "1e-30", "x", ""]), max_size=5)),
    st.builds(lambda xs: "f " + " ".join(xs), st.lists(st.sampled_from(
        ["1", "2", "3", "4", "5", "0", "-1", "-9", "1/1", "2//1", "3/1/1", "1//", "a", "99999999999"]), max_size=6)),
    st.builds(lambda xs: "vn " + " ".join(xs), st.lists(st.sampled_from(["0", "1", "-1", "nan"]), max_size=4)),
    st.sampled_from(["# comment", "o thing", "g group", "s 1", "usemtl red", "mtllib none.mtl", "vt 0 0", "",
                     "\\", "f", "v", "\x00", "\udcff"]),
)


valid_obj_line = st.one_of(
    st.builds(lambda xyz: "v " + " ".join(f"{c:g}" for c in xyz),
              st.lists(st.floats(-2, 2, allow_nan=False), min_size=3, max_size=3)),
    st.builds(lambda ids: "f " + " ".join(ids), st.lists(st.sampled_from(["1", "2", "3", "4", "-1", "-2", "-3"]),
                                                        min_size=3, max_size=5)),
    st.sampled_from(["# comment", "g part", "s off", "usemtl red", "o thing", "vt 0.5 0.5", "vn 0 0 1"]),
)


@fuzz(60)
@given(lines=st.lists(valid_obj_line, max_size=10), bad=st.lists(obj_line, max_size=1),
       where=st.integers(0, 10), keep_quad=st.booleans())
def test_obj_files(workdir, lines, bad, where, keep_quad):
    # Mostly valid statements (a valid mesh or one refused for one reason), at most one
    # arbitrary line among them.
    lines[where:where] = bad
    text = (QUAD if keep_quad else "") + "\n".join(lines) + "\n"
    (workdir / "fuzz.obj").write_bytes(text.encode("utf-8", "surrogateescape"))
    scene, out = workdir / "obj-scene.json", workdir / "obj-out.npy"
    scene.write_text(json.dumps({**BASE, "mesh": {"path": "fuzz.obj"}}))
    if out.exists():
        out.unlink()
    check_render(*run("render", str(scene), "--out", str(out)), out, expected_shape=(12, 16))


@pytest.fixture(scope="module")
def fit_files(workdir):
    scene = workdir / "fit-scene.json"
    scene.write_text(json.dumps(BASE))
    truth = workdir / "truth.npy"
    code, out, err = run("render", str(scene), "--out", str(truth))
    assert code == 0, err
    return scene, np.load(truth)


@st.composite
def damaged_target(draw, truth):
    kind = draw(st.sampled_from(["noise", "scaled", "dtype", "shape", "nonfinite", "bytes", "channels"]))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    if kind == "noise":  # the right shape and range, but not this scene
        return rng.random(truth.shape).astype(np.float32)
    if kind == "scaled":
        return truth * draw(st.sampled_from([2.0, -1.0, 255.0]))
    if kind == "dtype":
        dtype = draw(st.sampled_from([np.int64, np.uint8, bool, np.complex64, object]))
        return (truth * 255).astype(dtype) if dtype is not object else truth.astype(object)
    if kind == "shape":
        shape = draw(st.sampled_from([truth.shape[:2], (12, 16, 2), (12, 16, 5), (16, 12, 4), (0, 16, 4),
                                      (12, 16, 4, 1), ()]))
        return rng.random(shape)
    if kind == "nonfinite":
        t = truth.copy()
        t.reshape(-1)[rng.integers(t.size)] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        return t
    if kind == "channels":
        return truth[..., :draw(st.integers(1, 2))]
    return bytes(draw(st.binary(max_size=64)))


@fuzz(40)
@given(data=st.data())
def test_fit_targets(workdir, fit_files, data):
    scene, truth = fit_files
    target_value = data.draw(damaged_target(truth))
    target, result = workdir / "target.npy", workdir / "result.json"
    if isinstance(target_value, bytes):
        target.write_bytes(target_value)
    else:
        np.save(target, target_value, allow_pickle=target_value.dtype == object)
    if result.exists():
        result.unlink()
    code, out, err = run("fit", "--scene", str(scene), "--target", str(target), "--free", "kd",
                         "--out", str(result))
    assert code != 0, out  # every target here is damaged or not of this scene
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("jaxphong fit: error: "), err
        assert not result.exists()
    else:
        assert code in (3, 4), (code, out, err)
        record = json.loads(result.read_text())  # strict JSON: would fail on NaN
        assert record["ok"] is False and np.all(np.isfinite(record["params"]["material.diffuse"]))
