"""A fit never reports a wrong answer as right, and refuses what it cannot fit.

Each test here is a case that once returned `ok=True` with wrong values, named the wrong
parameters, or took a damaged input without a word.
"""

import json

import equinox as eqx
import numpy as np
import pytest

import fitting
import fitting.cli
import jaxphong as jp
import scenes
from fitting._io import load_image, load_mask, write_result

SIZE = (48, 40)


@pytest.fixture(scope="module")
def truth():
    return scenes.make("spot", "point", "gouraud", size=SIZE)


@pytest.fixture(scope="module")
def target(truth):
    return np.asarray(jp.render(truth))


def with_material(scene, **fields):
    m = scene.material
    names = tuple(fields)
    values = tuple(np.asarray(fields[n], np.float32) for n in names)
    return scene.replace(material=eqx.tree_at(lambda m: tuple(getattr(m, n) for n in names), m, values))


# ------------------------------------------------------------------ fewer residuals than unknowns

def test_fewer_residuals_than_free_parameters_is_refused(truth, target):
    # One pixel: 3 residuals for 7 unknowns. The thin SVD would drop the null space and
    # the noise estimate SSR / (n - p) collapse: "determined" to 1e-10, values at the guess.
    covered = np.flatnonzero(np.asarray(target[..., 3]).reshape(-1) > 0)
    mask = np.zeros(SIZE[::-1], bool)
    mask.reshape(-1)[covered[len(covered) // 2]] = True
    with pytest.raises(fitting.FitError, match=r"1 fitted pixel\(s\) give 3 residuals for 7 free scalars"):
        fitting.fit(truth, target, "kd,ks,shininess", masks=mask)
    # Three pixels, 9 residuals, are enough for k_d alone (3 scalars)...
    mask.reshape(-1)[covered[:3]] = True
    assert fitting.fit(truth, target, "kd", masks=mask).converged
    # ... and exactly as many residuals as unknowns is not.
    one = np.zeros_like(mask)
    one.reshape(-1)[covered[0]] = True
    with pytest.raises(fitting.FitError, match="more residuals than unknowns"):
        fitting.fit(truth, target, "kd", masks=one)


# ------------------------------------------------------------------ error propagation

def test_a_parameter_no_pixel_depends_on_is_the_only_one_named(truth, target):
    # A back material without two-sided lighting changes no pixel: its Jacobian column is
    # zero. 0 * inf in the error propagation once made every parameter "unidentified".
    two_materials = truth.replace(back_material=truth.material)
    guess = with_material(two_materials, diffuse=[0.4, 0.4, 0.4, 1])
    r = fitting.fit(guess, target, "material.front.diffuse,material.back.diffuse")
    back = [f"material.back.diffuse[{c}]" for c in "rgb"]
    assert r.converged
    assert r.unidentified == back, r.unidentified
    np.testing.assert_allclose(r.params["material.front.diffuse"], np.asarray(truth.material.diffuse[:3]), rtol=1e-4)
    assert all(np.isfinite(r.stderr["material.front.diffuse"]))
    assert all(e == np.inf for e in r.stderr["material.back.diffuse"])
    assert not r.ok and fitting.cli.exit_code(r) == fitting.cli.EXIT_FLAGGED
    assert r.singular_values[-3:] == [0.0, 0.0, 0.0] and len(r.singular_values) == 6


def test_stderr_that_is_unbounded_is_written_as_null(truth, target, tmp_path):
    two_materials = truth.replace(back_material=truth.material)
    r = fitting.fit(two_materials, target, "material.front.diffuse,material.back.diffuse")
    out = tmp_path / "r.json"
    write_result(out, r)
    data = json.loads(out.read_text())  # strict JSON: no Infinity, no NaN
    assert data["stderr"]["material.back.diffuse"] == [None, None, None]
    assert data["ok"] is False and data["free"] == ["material.front.diffuse", "material.back.diffuse"]


def test_stated_noise_bounds_the_standard_errors_from_below(truth, target):
    # A noise-free target gives SSR / (n - p) ~ 1e-15; a user who says the images have
    # noise 0.01 must get errors at that noise, not at float rounding.
    guess = with_material(truth, diffuse=[0.4, 0.4, 0.4, 1])
    quiet = fitting.fit(guess, target, "kd")
    stated = fitting.fit(guess, target, "kd", noise=0.01)
    assert max(quiet.stderr["material.diffuse"]) < 1e-5
    assert min(stated.stderr["material.diffuse"]) > 1e-4
    assert stated.noise == 0.01 and stated.free == ["material.diffuse"] and stated.solver == "lm"


# ------------------------------------------------------------------ free="auto"

def test_auto_keeps_the_scenes_values_for_the_terms_it_does_not_fit():
    # The shipped example, the material changed, its attenuation left as it is: the models
    # "auto" compares once switched attenuation off, k_d took the lamp's fall-off, and a
    # stated noise of 0.01 hid the misfit: ok=True, k_d 37% off, errors of 2e-4.
    truth = jp.load_scene(jp.example_path("spot.json")).replace(width=64, height=64)
    target = np.asarray(jp.render(truth))
    guess = with_material(truth, diffuse=[0.3, 0.6, 0.5, 1], specular=[0.15, 0.15, 0.15, 1], shininess=10.0)
    r = fitting.fit(guess, target, "auto", noise=0.01)
    kd = np.asarray(truth.material.diffuse[:3])
    np.testing.assert_allclose(r.params["material.diffuse"], kd, rtol=1e-3)
    if r.ok:  # whatever it claims, the truth lies within it
        assert np.all(np.abs(np.asarray(r.params["material.diffuse"]) - kd)
                      <= 3 * np.asarray(r.stderr["material.diffuse"]) + 1e-6)
    attenuation = np.asarray(r.scenes[0].lights.linear_attenuation)
    np.testing.assert_allclose(attenuation, np.asarray(truth.lights.linear_attenuation), rtol=1e-6)


def test_auto_stops_at_ctrl_c():
    # Each stage's fit catches the interrupt (and returns its best values, "interrupted");
    # the selection used to go on with the next stage.
    truth = scenes.make("spot", "point", "gouraud", size=SIZE)
    target = np.asarray(jp.render(truth))
    calls = []

    def interrupt(step, *_):
        calls.append(step)
        raise KeyboardInterrupt

    r = fitting.fit(with_material(truth, diffuse=[0.4, 0.4, 0.4, 1]), target, "auto", callback=interrupt)
    assert r.status == "interrupted" and calls == [1]
    assert "model selection" in r.message and not r.ok


# ------------------------------------------------------------------ names and numbers

@pytest.mark.parametrize("free,message", [
    ("material.diffuse,material.front.diffuse", "material.front.diffuse: the same parameter as material.diffuse"),
    ("kd,material.diffuse", "material.diffuse: given twice"),
    ("lights[0].linear_attenuation,lights[00].linear_attenuation", "lights[0].linear_attenuation: given twice"),
    ("attenuation,lights[0].quadratic_attenuation", "lights[0].quadratic_attenuation: given twice"),
])
def test_two_names_of_one_parameter_are_refused(truth, free, message):
    with pytest.raises(fitting.ParameterError, match=message.replace("[", r"\[").replace("]", r"\]")):
        fitting.resolve(free, truth)


def test_light_indices_are_read_as_numbers(truth):
    assert [p.name for p in fitting.resolve("lights[00].linear_attenuation", truth)] == ["lights[0].linear_attenuation"]


@pytest.mark.parametrize("noise", [float("inf"), float("nan"), 0.0, -0.01, "loud"])
def test_noise_must_be_a_positive_finite_number(truth, target, noise):
    with pytest.raises(fitting.FitError, match="noise"):
        fitting.fit(truth, target, "kd", noise=noise)


@pytest.mark.parametrize("make,message", [
    (lambda t: t[..., :3] + 0j, "complex values"),
    (lambda t: (t * 255).astype(np.int64), "int64 values"),
    (lambda t: t > 0.5, "bool values"),
    (lambda t: t[..., 0], r"shape \(H, W, 3\) or \(H, W, 4\)"),
    (lambda t: t * 2, "values from 0 to 2"),
    (lambda t: t - 0.5, "values from -0.5"),
    (lambda t: np.where(t > 0.9, np.nan, t), "not finite"),
])
def test_damaged_target_arrays_are_refused(truth, target, make, message):
    with pytest.raises(fitting.FitError, match=message):
        fitting.fit(truth, make(target.astype(np.float64)), "kd")


# ------------------------------------------------------------------ target and mask files

def _png(path, array, bitdepth, greyscale=False, alpha=False):
    import png
    h, w = array.shape[:2]
    png.Writer(w, h, bitdepth=bitdepth, greyscale=greyscale, alpha=alpha).write_array(
        open(path, "wb"), array.reshape(-1).tolist())
    return str(path)


def test_16_bit_png_targets_keep_their_16_bits(tmp_path):
    rng = np.random.default_rng(0)
    rgba = rng.integers(0, 65536, size=(5, 7, 4), dtype=np.uint16)
    path = _png(tmp_path / "t16.png", rgba, 16, alpha=True)
    np.testing.assert_array_equal(load_image(path), rgba / 65535.0)
    rgb = rng.integers(0, 65536, size=(5, 7, 3), dtype=np.uint16)
    path = _png(tmp_path / "t16rgb.png", rgb, 16)
    np.testing.assert_array_equal(load_image(path), rgb / 65535.0)
    # 8-bit files read as before
    import imageio.v3 as iio
    rgb8 = rng.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)
    iio.imwrite(tmp_path / "t8.png", rgb8)
    np.testing.assert_array_equal(load_image(str(tmp_path / "t8.png")), rgb8 / 255.0)


def test_damaged_or_wrong_kind_of_target_file_is_one_line(tmp_path):
    import imageio.v3 as iio
    grey = _png(tmp_path / "grey.png", np.zeros((4, 4), np.uint8), 8, greyscale=True)
    (tmp_path / "photo.png.gif").write_bytes(b"GIF89a" + bytes(20))  # JPEG is read (tests/test_photo.py)
    good = tmp_path / "good.png"
    iio.imwrite(good, np.zeros((16, 16, 3), np.uint8))
    (tmp_path / "cut.png").write_bytes(good.read_bytes()[:60])
    (tmp_path / "empty.png").write_bytes(b"")
    np.save(tmp_path / "flat.npy", np.zeros((4, 4)))
    np.save(tmp_path / "ints.npy", np.zeros((4, 4, 3), np.int64))
    (tmp_path / "dir.png").mkdir()
    cases = {grey: "greyscale PNG", str(tmp_path / "photo.png.gif"): "a GIF file",
             str(tmp_path / "cut.png"): "cannot read image", str(tmp_path / "empty.png"): "an empty file",
             str(tmp_path / "flat.npy"): "shape (H, W, 3) or (H, W, 4)", str(tmp_path / "ints.npy"): "int64 values",
             str(tmp_path / "dir.png"): "is a directory", str(tmp_path / "none.png"): "file not found"}
    for path, message in cases.items():
        with pytest.raises(fitting.FitError) as e:
            load_image(path)
        text = str(e.value)
        assert text.startswith(path) and message in text and "\n" not in text, text


def test_masks_may_be_greyscale_or_bool(tmp_path):
    m = np.zeros((4, 6), bool)
    m[1, 2] = True
    np.save(tmp_path / "m.npy", m)
    np.testing.assert_array_equal(load_mask(str(tmp_path / "m.npy")), m)
    path = _png(tmp_path / "m.png", m.astype(np.uint8) * 255, 8, greyscale=True)
    np.testing.assert_array_equal(load_mask(path), m)
    np.save(tmp_path / "c.npy", np.zeros((4, 6), complex))
    with pytest.raises(fitting.FitError, match="complex"):
        load_mask(str(tmp_path / "c.npy"))
