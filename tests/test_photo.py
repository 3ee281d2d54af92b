"""Photographs as targets: colour encodings, JPEG, EXIF orientation, the noise a file implies,
the tone-curve check, and fits of Mesa renders saved as a camera would save them."""

import io
import json
import math

import numpy as np
import pytest
from PIL import Image, ImageOps, PngImagePlugin

import fitting
import jaxphong as jp
import scenes
from fitting._photo import SRGB, Encoding, orient, parse_encoding
from test_cli import run

MATERIAL = {"ambient": [0.2, 0.2, 0.2, 1], "diffuse": [0.62, 0.41, 0.28, 1], "specular": [0.3, 0.3, 0.3, 1],
            "shininess": 20}
KD = np.array(MATERIAL["diffuse"][:3])
DARK = 0.55  # the second photograph's exposure, relative to the first


def u8(x):
    return np.round(np.clip(x, 0, 1) * 255).astype(np.uint8)


def save_png(path, data, chunks=()):
    info = PngImagePlugin.PngInfo()
    for kind, payload in chunks:
        info.add(kind, payload)
    Image.fromarray(data).save(path, pnginfo=info)
    return str(path)


# -- encodings and reading --------------------------------------------------------------

def test_encodings_round_trip_and_match_the_standard():
    x = np.linspace(0, 1, 1001)
    for enc in (SRGB, Encoding("gamma", 2.2), Encoding("linear")):
        np.testing.assert_allclose(enc.decode(enc.encode(x)), x, atol=1e-12)
    # IEC 61966-2-1's figures: 0.5 encoded is 0.2140 linear; the toe is linear below 0.04045
    assert SRGB.decode(np.array(0.5)) == pytest.approx(0.21404, abs=1e-5)
    assert SRGB.decode(np.array(0.04)) == pytest.approx(0.04 / 12.92)
    assert Encoding("gamma", 2.2).decode(np.array(0.5)) == pytest.approx(0.5 ** 2.2)


@pytest.mark.parametrize("value, message", [
    ("foo", "expected auto, linear, srgb or a gamma"), ("0", "positive finite"), ("-2.2", "positive finite"),
    ("nan", "positive finite"), ("inf", "positive finite"), (float("nan"), "positive finite"), ("40", "0.2 to 5"),
    (True, "expected auto"), (None, "expected auto"), ([2.2], "expected auto")])
def test_bad_encodings_are_refused_in_one_line(value, message):
    with pytest.raises(fitting.FitError, match=message) as e:
        parse_encoding(value)
    assert "\n" not in str(e.value) and str(e.value).startswith("encoding: ")


def test_encoding_names():
    assert parse_encoding("sRGB") == SRGB and parse_encoding(" linear ") == Encoding("linear")
    assert parse_encoding("2.2") == parse_encoding(2.2) == parse_encoding("gamma 2.2") == Encoding("gamma", 2.2)
    assert parse_encoding("1") == Encoding("linear") and parse_encoding("auto") == "auto"
    assert str(Encoding("gamma", 2.2)) == "2.2"


@pytest.fixture(scope="module")
def picture():
    """An asymmetric 8-bit RGB picture (rows and columns tell apart every orientation)."""
    rng = np.random.default_rng(1)
    return rng.integers(0, 256, size=(5, 7, 3)).astype(np.uint8)


def test_jpeg_is_read_as_srgb_and_gives_linear_values(tmp_path, picture):
    path = tmp_path / "p.jpg"
    Image.fromarray(picture).save(path, quality=95)
    t = fitting.read_target(path)
    stored = np.asarray(Image.open(path).convert("RGB"), np.float64) / 255
    assert (t.format, t.bits, str(t.encoding)) == ("jpeg", 8, "srgb") and "JPEG" in t.why
    np.testing.assert_allclose(t.image, SRGB.decode(stored), atol=1e-12)
    # given explicitly, another encoding decodes the same file otherwise
    np.testing.assert_allclose(fitting.read_target(path, "linear").image, stored, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fitting.read_target(path, 2.2)), stored ** 2.2, atol=1e-12)


@pytest.mark.parametrize("orientation", range(1, 9))
def test_exif_orientation_is_applied_as_pillow_does(tmp_path, picture, orientation):
    exif = Image.Exif()
    exif[0x0112] = orientation
    path = tmp_path / f"o{orientation}.png"
    Image.fromarray(picture).save(path, exif=exif.tobytes())
    t = fitting.read_target(path, "linear")
    expected = np.asarray(ImageOps.exif_transpose(Image.open(path)).convert("RGB"), np.float64) / 255
    assert t.orientation == orientation
    np.testing.assert_array_equal(t.image, expected)
    np.testing.assert_array_equal(orient(picture, orientation), np.asarray(
        ImageOps.exif_transpose(Image.open(path)).convert("RGB")))


def test_png_chunks_decide_the_encoding(tmp_path, picture):
    plain = save_png(tmp_path / "plain.png", picture)
    srgb = save_png(tmp_path / "srgb.png", picture, [(b"sRGB", b"\x00")])
    gama = save_png(tmp_path / "gama.png", picture, [(b"gAMA", (45455).to_bytes(4, "big"))])
    gama1 = save_png(tmp_path / "gama1.png", picture, [(b"gAMA", (100000).to_bytes(4, "big"))])
    icc = tmp_path / "icc.png"
    Image.fromarray(picture).save(icc, icc_profile=b"\0" * 128)
    stored = picture / 255.0
    cases = [(plain, "linear", "without colour chunks"), (srgb, "srgb", "sRGB chunk"),
             (gama, "2.2", "gAMA"), (gama1, "linear", "gAMA"), (str(icc), "srgb", "ICC profile")]
    for path, name, why in cases:
        t = fitting.read_target(path)
        assert str(t.encoding) == name and why in t.why, (path, t.encoding, t.why)
        np.testing.assert_allclose(t.image, parse_encoding(name).decode(stored), atol=1e-12)
    assert fitting.read_target(srgb, "linear").why == "given"


@pytest.mark.parametrize("greyscale, alpha, interlace", [(False, False, False), (False, True, True),
                                                     (True, False, True), (True, True, False)])
def test_8_bit_png_samples_are_pypngs_whoever_decodes_them(tmp_path, greyscale, alpha, interlace):
    # Pillow decodes plain 8-bit files, pypng the rest: the samples must be pypng's exactly.
    import png

    from fitting._photo import _plain_8_bit_png, _read_png

    planes = (1 if greyscale else 3) + alpha
    data = np.random.default_rng(planes).integers(0, 256, size=(5, 7 * planes))
    path = tmp_path / "p.png"
    with open(path, "wb") as fh:
        png.Writer(7, 5, greyscale=greyscale, alpha=alpha, bitdepth=8, interlace=interlace).write(fh, data.tolist())
    assert _plain_8_bit_png(path.read_bytes()) == planes  # (Pillow's path)
    image, grey, bits = _read_png(str(path))
    assert (grey, bits, image.dtype) == (greyscale, 8, np.float64)
    assert np.array_equal(image, data.reshape(5, 7, planes) / 255.0)
    rgb = np.random.default_rng(0).integers(0, 256, size=(5, 7, 3)).astype(np.uint8)
    Image.fromarray(rgb).save(path, transparency=(1, 2, 3))  # a tRNS chunk: pypng's path, alpha made
    assert _plain_8_bit_png(path.read_bytes()) == 0
    assert _read_png(str(path))[0].shape == (5, 7, 4)


def test_16_bit_png_and_npy(tmp_path):
    import png

    rng = np.random.default_rng(2)
    data = rng.integers(0, 65536, size=(4, 6, 3)).astype(np.uint16)
    path = tmp_path / "deep.png"
    with open(path, "wb") as fh:
        png.Writer(6, 4, greyscale=False, bitdepth=16).write(fh, data.reshape(4, -1).tolist())
    t = fitting.read_target(path)
    assert (t.bits, str(t.encoding)) == (16, "linear")
    np.testing.assert_allclose(t.image, data / 65535.0, atol=1e-12)
    np.testing.assert_allclose(t.noise_map, 0.5 / 65535, rtol=1e-9)
    array = rng.random((4, 6, 4)).astype(np.float32)
    np.save(tmp_path / "t.npy", array)
    t = fitting.read_target(tmp_path / "t.npy")
    assert (t.format, t.bits, str(t.encoding)) == ("npy", None, "linear")
    np.testing.assert_allclose(t.noise_map, 0.5 * np.finfo(np.float32).eps, rtol=1e-6)


def test_noise_map_is_half_a_step_after_decoding(tmp_path, picture):
    path = save_png(tmp_path / "s.png", picture, [(b"sRGB", b"\x00")])
    t = fitting.read_target(path)
    v = picture / 255.0
    h = 0.5 / 255
    lo, hi = np.clip(v - h, 0, 1), np.clip(v + h, 0, 1)
    np.testing.assert_allclose(t.noise_map, (SRGB.decode(hi) - SRGB.decode(lo)) / (hi - lo) * h, rtol=1e-9)
    # in linear units the darks' steps are the small ones; relative to the value, the large
    assert t.noise_map[v < 0.05].max() < t.noise_map[v > 0.5].min()
    jpeg = tmp_path / "s.jpg"
    Image.fromarray(picture).save(jpeg, quality=95)
    tj = fitting.read_target(jpeg)
    assert tj.quantum > 1.5 * t.quantum  # the blocks' rounding comes on top of the 8-bit steps


@pytest.mark.parametrize("make, message", [
    (lambda p: Image.fromarray(np.zeros((4, 4), np.uint8)).save(p, format="JPEG"), "greyscale JPEG"),
    (lambda p: open(p, "wb").write(b"GIF89a" + b"\0" * 20), "a GIF file"),
    (lambda p: open(p, "wb").write(b"\xff\xd8\xff\xe0 broken"), "damaged jpeg file"),
    (lambda p: None, "file not found")])
def test_bad_files_are_one_line(tmp_path, make, message):
    path = tmp_path / "bad.jpg"
    make(path)
    with pytest.raises(fitting.FitError, match=message) as e:
        fitting.read_target(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)


# -- fits of Mesa renders, encoded as a camera would ------------------------------------------

@pytest.fixture(scope="module")
def mesa_files(mesa, tmp_path_factory):
    """A hidden scene drawn by Mesa (64x64), saved as sRGB JPEG (quality 95), sRGB PNG (with
    its chunk) and pure gamma 2.2 PNG (no chunk); and the guess scene to fit from."""
    d = tmp_path_factory.mktemp("photo")
    truth = scenes.make("spot", "directional", "gouraud", size=(64, 64), material=MATERIAL)
    rgb = np.clip(mesa.render(truth)[..., :3], 0, 1)
    Image.fromarray(u8(SRGB.encode(rgb))).save(d / "photo.jpg", quality=95)
    save_png(d / "srgb.png", u8(SRGB.encode(rgb)), [(b"sRGB", b"\x00")])
    save_png(d / "gamma22.png", u8(Encoding("gamma", 2.2).encode(rgb)))
    save_png(d / "dark.png", u8(SRGB.encode(rgb * DARK)), [(b"sRGB", b"\x00")])  # another exposure
    guess = truth.replace(material=jp.Material(ambient=[0.2, 0.2, 0.2, 1], diffuse=[0.5, 0.5, 0.5, 1],
                                               specular=[0.3, 0.3, 0.3, 1], shininess=20.0))
    (d / "guess.json").write_text(json.dumps(jp.scene_to_dict(guess, jp.example_path("meshes/spot.obj"))))
    return d, guess


def test_mesa_jpeg_and_srgb_png_fitted_with_the_default_encoding(mesa_files):
    d, guess = mesa_files
    jpeg = fitting.fit(guess, str(d / "photo.jpg"), "kd")
    assert np.abs(np.array(jpeg.params["material.diffuse"]) - KD).max() <= 1e-2
    assert jpeg.sources[0]["encoding"] == "srgb" and jpeg.sources[0]["format"] == "jpeg"
    assert jpeg.ok, jpeg.warnings
    png_fit = fitting.fit(guess, fitting.read_target(d / "srgb.png"), "kd")
    assert np.abs(np.array(png_fit.params["material.diffuse"]) - KD).max() <= 3e-3
    assert png_fit.ok and "sRGB chunk" in png_fit.sources[0]["why"]
    # the default noise follows the file: larger for JPEG's blocks than for the PNG's steps
    assert jpeg.noise > 2 * png_fit.noise and png_fit.noise > 0.5 / 255 * 0.3
    assert not png_fit.tone_curve["flagged"] and png_fit.tone_curve["fits"] == "srgb"


def test_mesa_gamma_22_png_read_as_srgb_is_flagged_naming_the_encoding(mesa_files, tmp_path):
    d, _ = mesa_files
    out = tmp_path / "r.json"
    r = run("fit", "--scene", str(d / "guess.json"), "--target", str(d / "gamma22.png"), "--free", "kd",
            "--encoding", "srgb", "--out", str(out))
    assert r.returncode in (3, 4), r.stdout + r.stderr
    assert "warning: tone curve:" in r.stdout and "read them with encoding 2.2" in r.stdout, r.stdout
    assert "read as srgb (given)" in r.stdout
    result = json.loads(out.read_text())
    assert result["tone_curve"]["flagged"] and result["tone_curve"]["fits"] == "2.2"
    assert result["targets_read"][0]["encoding"] == "srgb" and result["inputs"]["encoding"] == "srgb"
    # --srgb is the same option
    r = run("fit", "--scene", str(d / "guess.json"), "--target", str(d / "gamma22.png"), "--free", "kd",
            "--srgb", "--out", str(out))
    assert r.returncode in (3, 4) and "encoding 2.2" in r.stdout
    r = run("fit", "--scene", str(d / "guess.json"), "--target", str(d / "gamma22.png"), "--free", "kd",
            "--encoding", "2.2", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    result = json.loads(out.read_text())
    assert np.abs(np.array(result["params"]["material.diffuse"]) - KD).max() <= 3e-3
    assert not result["tone_curve"]["flagged"] and result["targets_read"][0]["why"] == "given"


def test_linear_read_of_an_srgb_array_is_flagged(mesa_files):
    """The commonest mistake, from Python: 8-bit sRGB values divided by 255 as if linear."""
    d, guess = mesa_files
    values = np.asarray(Image.open(d / "srgb.png").convert("RGB"), np.float64) / 255
    r = fitting.fit(guess, values, "kd")
    assert not r.ok and any(w.startswith("tone curve:") for w in r.warnings), r.warnings
    right = fitting.fit(guess, values, "kd", encoding="srgb")
    assert np.abs(np.array(right.params["material.diffuse"]) - KD).max() <= 3e-3 and right.ok


def test_the_power_law_check_is_made_where_the_encoding_check_is_not(mesa_files, monkeypatch):
    # A fit of a file's target leaves its power-law check to the encoding check that
    # replaces it; where that one cannot be made, the power law's finding is the one an
    # array's fit reports, at the same place among the warnings.
    d, guess = mesa_files
    path = d / "gamma22.png"  # (no colour chunk: read as linear, which it is not)
    by_array = fitting.fit(guess, fitting.read_target(path).image, "kd", noise=0.002)
    monkeypatch.setattr(fitting._tone, "encoding_check", lambda *args, **kwargs: None)
    by_file = fitting.fit(guess, str(path), "kd", noise=0.002)
    assert by_array.tone_curve is not None and "exponent" in by_array.tone_curve
    assert by_file.tone_curve == by_array.tone_curve
    assert by_file.warnings == by_array.warnings
    assert by_file.params == by_array.params


@pytest.mark.parametrize("flag, value, message", [
    ("--encoding", "foo", "--encoding: expected auto, linear, srgb or a gamma"),
    ("--encoding", "0", "--encoding: a gamma must be a positive finite number"),
    ("--encoding", "nan", "--encoding: a gamma must be a positive finite number")])
def test_cli_refuses_bad_encodings_in_one_line(mesa_files, tmp_path, flag, value, message):
    d, _ = mesa_files
    out = tmp_path / "r.json"
    r = run("fit", "--scene", str(d / "guess.json"), "--target", str(d / "srgb.png"), "--free", "kd",
            flag, value, "--out", str(out))
    assert r.returncode == 2 and message in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert not out.exists()


def test_implausible_reflectance_is_a_warning(mesa_files):
    """A light too dim for the picture: k_d must rise above 1, and the fit says so."""
    d, guess = mesa_files
    import equinox as eqx

    dim = guess.replace(lights=eqx.tree_at(lambda l: l.diffuse, guess.lights, guess.lights.diffuse * 0.3))
    r = fitting.fit(dim, str(d / "srgb.png"), "kd")
    assert max(r.params["material.diffuse"]) > 1
    assert not r.ok and any("reflectance above 1" in w for w in r.warnings), r.warnings
    assert math.isfinite(r.rmse)


def test_fit_many_lines_take_an_encoding(mesa_files, tmp_path):
    d, _ = mesa_files
    manifest = tmp_path / "m.jsonl"
    lines = [{"id": "a", "scene": str(d / "guess.json"), "target": str(d / "gamma22.png"), "encoding": "2.2"},
             {"id": "b", "scene": str(d / "guess.json"), "target": str(d / "gamma22.png"), "encoding": "srgb"},
             {"id": "c", "scene": str(d / "guess.json"), "target": str(d / "gamma22.png"), "encoding": "x"}]
    manifest.write_text("".join(json.dumps(x) + "\n" for x in lines))
    out = tmp_path / "r.jsonl"
    r = run("fit-many", str(manifest), "--free", "kd", "--out", str(out))
    results = {x["id"]: x for x in map(json.loads, out.read_text().splitlines())}
    assert results["a"]["outcome"] == "ok" and results["a"]["targets_read"][0]["encoding"] == "2.2"
    assert results["b"]["outcome"] == "flagged" and results["b"]["tone_curve"]["fits"] == "2.2"
    assert results["c"]["outcome"] == "bad input" and "encoding: expected" in results["c"]["message"]
    assert r.returncode == 5


# -- a picture of every fit; rendering a result ------------------------------------------------

def test_picture_and_render_of_a_result(mesa_files, tmp_path):
    d, _ = mesa_files
    out, picture = tmp_path / "r.json", tmp_path / "fit.png"
    r = run("fit", "--scene", str(d / "guess.json"), "--target", str(d / "photo.jpg"), "--free", "kd",
            "--out", str(out), "--picture", str(picture))
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"wrote {out}, {picture}" in r.stdout and "read as srgb (a JPEG" in r.stdout
    image = np.asarray(Image.open(picture).convert("RGB"))
    assert image.shape[0] >= 192 + 60 and image.shape[1] > 3 * 192
    # the target panel is the photograph as it looks (sRGB), drawn 3x: a 64x64 fit is legible
    photo = np.asarray(Image.open(d / "photo.jpg").convert("RGB")).astype(int)
    panel = image[30:30 + 192:3, 30:30 + 192:3].astype(int)
    assert np.abs(panel - photo).mean() < 2
    result = json.loads(out.read_text())
    assert len(result["losses"]) == result["steps"] + 1 and result["losses"][-1] < result["losses"][0]
    # the fitted scene rendered as fitted, from the result itself
    rendered = tmp_path / "fitted.npy"
    r = run("render", str(out), "--out", str(rendered))
    assert r.returncode == 0, r.stderr
    fitted = jp.scene_from_dict(result["scenes"][0], base_dir=str(tmp_path))
    np.testing.assert_allclose(np.load(rendered), np.asarray(jp.render(jp.simplify(fitted))), atol=1e-6)
    r = run("render", str(out), "--out", str(rendered), "--target-index", "1")
    assert r.returncode == 2 and "--target-index: " in r.stderr and "1 fitted scene (0 to 0), got 1" in r.stderr


@pytest.mark.parametrize("picture, message", [
    ("photo.jpg", "is an input of this command"), ("out.json", "must end in .png"), ("fit.gif", "must end in .png")])
def test_picture_refuses_bad_paths_and_writes_nothing(mesa_files, tmp_path, picture, message):
    d, _ = mesa_files
    out = tmp_path / "out.json"
    path = d / picture if picture == "photo.jpg" else tmp_path / picture
    before = (d / "photo.jpg").read_bytes()
    r = run("fit", "--scene", str(d / "guess.json"), "--target", str(d / "photo.jpg"), "--free", "kd",
            "--out", str(out), "--picture", str(path))
    assert r.returncode == 2 and f"--picture: {path}" in r.stderr and message in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and not out.exists() and (d / "photo.jpg").read_bytes() == before


def test_plot_fit_of_arrays_needs_the_targets(mesa_files):
    d, guess = mesa_files
    target = fitting.read_target(d / "srgb.png")
    r = fitting.fit(guess, target.image, "kd", encoding="linear")
    with pytest.raises(fitting.FitError, match="give the targets"):
        fitting.plot_fit(r)
    picture = fitting.plot_fit(r, target.image)
    assert picture.size[0] > 3 * 192


def test_photographs_at_several_exposures(mesa_files, tmp_path):
    d, guess = mesa_files
    paths = [str(d / "srgb.png"), str(d / "dark.png")]
    r = fitting.fit([guess, guess], paths, "kd,exposure")
    assert r.ok, r.warnings + r.unidentified
    assert list(r.params) == ["material.diffuse", "exposure[1]"]
    assert r.params["exposure[1]"][0] == pytest.approx(DARK, abs=3e-3)
    assert np.abs(np.array(r.params["material.diffuse"]) - KD).max() <= 3e-3
    assert r.tone_curve["fits"] == "srgb" and not r.tone_curve["flagged"]  # the encoding check ran
    # the second fitted scene is the first photographed darker: its light scaled by the gain
    np.testing.assert_allclose(np.asarray(r.scenes[1].lights.diffuse)[..., :3],
                               np.asarray(r.scenes[0].lights.diffuse)[..., :3] * r.params["exposure[1]"][0], rtol=1e-6)
    # a gain common to all targets is the light's intensity times k_d: the first is held at 1
    out = tmp_path / "r.json"
    r = run("fit", "--scene", str(d / "guess.json"), "--target", paths[0], "--free", "kd,exposure", "--out", str(out))
    assert r.returncode == 2 and "exposure: a gain per target after the first" in r.stderr and not out.exists()


def test_values_no_material_has_are_named():
    from types import SimpleNamespace

    from fitting._tone import implausible

    scene = scenes.make("spot", "directional", "gouraud", size=(32, 32), material=MATERIAL)
    params = fitting.resolve("kd,ka,light_model.ambient", scene)
    problem = SimpleNamespace(params=params)
    ok = implausible(problem, [np.array([0.6, 0.4, 0.3]), np.array([0.2, 0.2, 0.2]), np.array([0.2, 0.2, 0.2])], scene)
    assert ok == []
    bad = implausible(problem, [np.array([1.2, 0.4, 0.3]), np.array([0.2, 2.7, 0.2]), np.array([1.5, 1.5, 1.5])], scene)
    assert len(bad) == 3
    assert bad[0].startswith("material.diffuse = (1.2, 0.4, 0.3): a reflectance above 1")
    assert bad[1].startswith("material.ambient = (0.2, 2.7, 0.2): a reflectance above 1")
    assert bad[2].startswith("light_model.ambient = (1.5, 1.5, 1.5): ambient light brighter than every light (1)")


def test_fit_many_refuses_a_bad_encoding_option(mesa_files, tmp_path):
    d, _ = mesa_files
    manifest = tmp_path / "m.jsonl"
    manifest.write_text(json.dumps({"scene": str(d / "guess.json"), "target": str(d / "srgb.png")}) + "\n")
    out = tmp_path / "r.jsonl"
    r = run("fit-many", str(manifest), "--free", "kd", "--encoding", "-1", "--out", str(out))
    assert r.returncode == 2 and "--encoding: a gamma must be a positive finite number" in r.stderr
    assert r.stderr.count("\n") == 1 and not out.exists()


def test_a_target_read_one_way_is_not_fitted_as_another(mesa_files):
    d, guess = mesa_files
    target = fitting.read_target(d / "srgb.png")
    with pytest.raises(fitting.FitError, match=r"encoding: .*srgb.png was read as srgb \(the PNG's sRGB chunk\)"):
        fitting.fit(guess, target, "kd", encoding="2.2")


def test_auto_model_of_one_scene_with_a_mask(mesa_files):
    """free='auto' with one scene and its mask (an array, not a list of them); the photo's
    selection says ok only where nothing is implausible."""
    d, guess = mesa_files
    mask = np.ones((64, 64), bool)
    mask[:, :8] = False
    r = fitting.fit(guess, str(d / "srgb.png"), "auto", masks=mask)
    assert r.selection and "material.diffuse" in r.free
    assert np.abs(np.array(r.params["material.diffuse"]) - KD).max() <= 1e-2
    assert r.ok == (not r.warnings and not r.unidentified)
    assert not any("reflectance above 1" in w for w in r.warnings)
