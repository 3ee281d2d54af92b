"""Fuzzing what strangers' files and manifests can hold, where it is cheap (nothing compiles):
a manifest's ids, the paths a mesh's `mtllib` names, and files read as material libraries."""

import json
import os
import warnings

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxphong as jp
from fitting import _job
from jaxphong._mtl import MaterialFileError, _known, read_mtl


def fuzz(examples):
    """Fixed examples (derandomised: CI sees the same inputs every run)."""
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


DEFAULTS = {"free": "kd", "solver": "lm", "max_steps": 100, "noise": None, "srgb": False}


@fuzz(60)
@given(st.lists(st.one_of(st.none(), st.sampled_from(["a", "b", "1", "2", "3"]), st.integers(1, 4)),
                min_size=1, max_size=8))
def test_every_id_is_one_problem_and_each_repeat_is_bad_input(tmp_path, ids):
    rows = [{"scene": "s.json", "target": "t.npy", **({} if i is None else {"id": i})} for i in ids]
    manifest = tmp_path / "m.jsonl"
    manifest.write_text("".join(json.dumps(r) + "\n" for r in rows))
    problems = _job.read_manifest(str(manifest), DEFAULTS)
    # A line without an id is its line number; each id's first line is its problem.
    given_ids = [str(number if i is None else i) for number, i in enumerate(ids, start=1)]
    first = {}
    for number, pid in enumerate(given_ids, start=1):
        first.setdefault(pid, number)
    assert [p.id for p in problems] == given_ids
    for p in problems:
        assert p.duplicate == (first[p.id] != p.line)
        assert (p.error is not None) == p.duplicate, p.error
    assert sum(not p.duplicate for p in problems) == len(first)


_PARTS = st.sampled_from(["..", ".", "sub", "lib.mtl", "deeper"])


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    """/root/asset/sub/deeper (folders), lib.mtl in each, and the quad OBJ in asset."""
    root = tmp_path_factory.mktemp("fuzz-mtllib")
    folder = root / "asset"
    (folder / "sub" / "deeper").mkdir(parents=True)
    for where in (root, folder, folder / "sub", folder / "sub" / "deeper"):
        (where / "lib.mtl").write_text("newmtl m\nKd 0.5 0.5 0.5\n")
    return folder


@fuzz(40)
@given(st.lists(_PARTS, min_size=1, max_size=5), st.booleans())
def test_an_mtllib_is_read_only_inside_the_mesh_folder(asset, parts, absolute):
    name = os.path.join(*parts)
    if absolute:
        name = os.path.join(str(asset), name)
    (asset / "quad.obj").write_text(f"mtllib {name}\nv -1 -1 0\nv 1 -1 0\nv 1 1 0\nusemtl m\nf 1 2 3\n")
    scene = asset / "scene.json"
    scene.write_text(json.dumps({"image": {"width": 4, "height": 4}, "mesh": {"path": "quad.obj"}}))
    real = os.path.realpath(os.path.join(str(asset), name))
    inside = real == str(asset) or real.startswith(str(asset) + os.sep)
    try:
        with warnings.catch_warnings():  # (a folder named as a library, a missing one: warnings)
            warnings.simplefilter("ignore", jp.SceneWarning)
            jp.load_scene(scene)
    except jp.SceneError as e:
        assert "outside the mesh's folder" in str(e) and not inside, str(e)
        return
    assert inside


@fuzz(80)
@given(st.lists(st.text(st.characters(min_codepoint=32, max_codepoint=126), min_size=1, max_size=30),
                min_size=1, max_size=5))
def test_a_file_that_is_no_material_library_is_never_quoted(tmp_path, lines):
    statements = [(n, line.split("#", 1)[0].split()) for n, line in enumerate(lines, start=1)]
    statements = [(n, words) for n, words in statements if words]
    if not statements or statements[0][1][0] == "newmtl" or _known(statements[0][1][0]):
        return  # (a file that starts as a .mtl file does: not this property)
    path = tmp_path / "secret"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MaterialFileError) as e:
        read_mtl(path)
    message = str(e.value)[len(str(path)):]
    assert message.startswith(f":{statements[0][0]}: not a material library"), message
    template = message.split(":", 2)[2]
    for word in " ".join(lines).split():
        if len(word) >= 4 and word not in template:
            assert word not in message, (word, message)
