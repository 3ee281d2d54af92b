"""The arguments every fitting entry point shares (max_steps, free), refused in the
library as on the command line, before anything is compiled."""

import json

import numpy as np
import pytest
from test_cli import run  # the command in this process

import fitting
import jaxphong as jp
from fitting import _fit, _many, _multistart, _target

SPOT = jp.example_path("meshes/spot.obj")


def scene(size=32):
    return jp.scene_from_dict({"image": {"width": size, "height": size}, "mesh": {"path": SPOT},
                               "shading": "gouraud", "lights": [{"position": [1.5, 2.0, 2.5, 1]}],
                               "camera": {"eye": [2.2, 1.0, 2.6], "target": [0, 0.1, 0.15], "fovy_deg": 35}})


@pytest.fixture
def no_work(monkeypatch):
    """Any setup past the argument checks (targets, visibility) fails the test."""
    def compiled(*args, **kwargs):
        raise AssertionError("the arguments were checked after the fit's setup began")
    for module in (_fit, _many, _multistart):
        monkeypatch.setattr(module, "_problem", compiled)
    for module in (_fit, _target):  # (coarse_to_fine rasterises in _fit)
        monkeypatch.setattr(module, "_visibility", compiled)


def entry_points():
    s, t = scene(), np.zeros((32, 32, 3))
    return {
        "fit": lambda **kw: fitting.fit(s, t, **{"free": "kd", **kw}),
        "fit coarse_to_fine": lambda **kw: fitting.fit(s, t, coarse_to_fine=True, **{"free": "kd", **kw}),
        "fit starts": lambda **kw: fitting.fit(s, t, starts=3, **{"free": "kd", **kw}),
        "fit_many": lambda **kw: fitting.fit_many([s, s], [t, t], **{"free": "kd", **kw}),
        "fit_multistart": lambda **kw: fitting.fit_multistart(s, t, starts=2, **{"free": "kd", **kw}),
    }


@pytest.mark.parametrize("where", list(entry_points()) + ["fit auto", "select_model"])
@pytest.mark.parametrize("max_steps", [0, -1, 2.5, 10.0, True, "10"])
def test_max_steps_below_one_or_not_a_whole_number_is_refused(where, max_steps, no_work):
    s, t = scene(), np.zeros((32, 32, 3))
    calls = {**entry_points(),
             "fit auto": lambda **kw: fitting.fit(s, t, "auto", **kw),
             "select_model": lambda **kw: fitting.select_model(s, t, **kw)}
    with pytest.raises(fitting.FitError, match=rf"^max_steps: expected a whole number >= 1, got {max_steps!r}$"):
        calls[where](max_steps=max_steps)


def test_the_default_step_limit_grows_with_the_free_values():
    from fitting._loop import DEFAULT_MAX_STEPS, step_limit
    assert DEFAULT_MAX_STEPS == 100
    assert step_limit(None, 7) == 100 and step_limit(None, 50) == 100 and step_limit(None, 56) == 112
    assert step_limit(30, 56) == 30  # one given is kept, whatever the count


@pytest.mark.parametrize("where", list(entry_points()))
@pytest.mark.parametrize("free", ["kd,", ",kd", "kd,,ks", "kd, ,ks", "kd,ks,"])
def test_an_empty_name_in_free_is_refused(where, free, no_work):
    with pytest.raises(fitting.ParameterError, match=rf"^'{free}': an empty parameter name \(names are separated "
                                                     r"by single commas, as in 'kd,ks,shininess'\)$"):
        entry_points()[where](free=free)


@pytest.mark.parametrize("where", list(entry_points()))
@pytest.mark.parametrize("free", ["", "  ", ",", " , "])
def test_no_names_at_all_is_refused(where, free, no_work):
    with pytest.raises(fitting.ParameterError, match=rf"^no free parameters given \('{free}'\)$"):
        entry_points()[where](free=free)


@pytest.mark.parametrize("free,message", [
    ([], r"no free parameters given \(\[\]\)"),
    (["kd", ""], r"\['kd', ''\]: '' is not a parameter name"),
    (["kd", 3], r"\['kd', 3\]: 3 is not a parameter name"),
])
def test_a_list_of_names_with_an_empty_one_is_refused(free, message, no_work):
    with pytest.raises(fitting.ParameterError, match=message):
        fitting.fit(scene(), np.zeros((32, 32, 3)), free)


def test_resolve_refuses_empty_names_and_keeps_good_ones():
    s = scene()
    with pytest.raises(fitting.ParameterError, match="'kd,': an empty parameter name"):
        fitting.resolve("kd,", s)
    assert [p.name for p in fitting.resolve(" kd , ks ", s)] == ["material.diffuse", "material.specular"]
    assert [p.name for p in fitting.resolve([" kd"], s)] == ["material.diffuse"]


def test_command_line_gives_the_library_s_rules(tmp_path):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(jp.scene_to_dict(scene())))
    np.save(tmp_path / "target.npy", np.zeros((32, 32, 3)))
    common = ["fit", "--scene", str(path), "--target", str(tmp_path / "target.npy"), "--out", str(tmp_path / "r.json")]
    r = run(*common, "--free", "kd", "--max-steps", "0")
    assert r.returncode == 2 and r.stderr.strip().endswith("--max-steps: must be at least 1, got 0"), r.stderr
    r = run(*common, "--free", "kd,")
    assert r.returncode == 2 and r.stderr.strip().endswith(
        "--free: 'kd,': an empty parameter name (names are separated by single commas, as in "
        "'kd,ks,shininess')"), r.stderr
    assert not (tmp_path / "r.json").exists()
