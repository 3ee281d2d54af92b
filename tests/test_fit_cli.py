"""`jaxphong fit` and `jaxphong demo` end to end, as a user runs them."""

import json

import numpy as np
import pytest

import jaxphong as jp
from test_cli import run, run_process  # in this process, and in a new one

SPOT = jp.example_path("meshes/spot.obj")


def write_scene(path, **material):
    data = {"image": {"width": 64, "height": 64}, "mesh": {"path": SPOT}, "shading": "gouraud",
            "camera": {"eye": [2.2, 1.0, 2.6], "target": [0, 0.1, 0.15], "fovy_deg": 35},
            "lights": [{"position": [1.5, 2.0, 2.5, 1], "linear_attenuation": 0.2}],
            "material": {"diffuse": [0.7, 0.35, 0.2, 1], "specular": [0.5, 0.5, 0.5, 1], "shininess": 30,
                         **material}}
    path.write_text(json.dumps(data))
    return str(path)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    truth = write_scene(d / "truth.json")
    guess = write_scene(d / "guess.json", diffuse=[0.3, 0.6, 0.5, 1], specular=[0.2, 0.2, 0.2, 1], shininess=12)
    assert run("render", truth, "--out", str(d / "target.png")).returncode == 0
    assert run("render", truth, "--out", str(d / "target.npy")).returncode == 0
    return d, truth, guess


def test_fit_png_writes_result_and_mtl(files):
    d, truth, guess = files
    r = run_process("fit", "--scene", guess, "--target", str(d / "target.png"), "--free", "kd,ks,shininess",
            "--out", str(d / "result.json"), "--mtl", str(d / "out.mtl"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok: converged;") and "material.shininess" in r.stdout, r.stdout
    result = json.loads((d / "result.json").read_text())
    # what is needed to repeat it
    assert result["ok"] is True and result["free"] == ["material.diffuse", "material.specular", "material.shininess"]
    assert result["solver"] == "lm" and result["max_steps"] == 100
    # the default noise is the file's: half a step of its 8 bits (a PNG without colour chunks: linear)
    assert result["noise"] == pytest.approx(0.5 / 255)
    assert [(t["encoding"], t["format"], t["bits"]) for t in result["targets_read"]] == [("linear", "png", 8)]
    assert result["inputs"]["targets"] == [str(d / "target.png")] and result["inputs"]["scenes"] == [guess]
    assert result["inputs"]["command"][:2] == ["jaxphong", "fit"] and result["versions"]["jax"]
    for key in ("status", "steps", "seconds", "compile_seconds", "trace_seconds", "setup_seconds", "report_seconds", "rmse", "params", "stderr", "unidentified", "scenes"):
        assert key in result
    assert result["status"] == "converged"
    assert (result["starts"], result["starts_agreeing"], result["best_start"], result["start_status"]) == (1, None, 0, [])
    np.testing.assert_allclose(result["params"]["material.diffuse"], [0.7, 0.35, 0.2], atol=3e-3)
    mtl = (d / "out.mtl").read_text()
    lines = dict(line.split(" ", 1) for line in mtl.splitlines() if line and not line.startswith("#"))
    np.testing.assert_allclose([float(x) for x in lines["Kd"].split()], [0.7, 0.35, 0.2], atol=3e-3)
    assert float(lines["Ns"]) == pytest.approx(30, rel=0.02)
    assert {"Ka", "Ks", "Ke", "d"} <= set(lines)
    # the fitted scene in RESULT.json is a valid scene file
    (d / "fitted.json").write_text(json.dumps(result["scenes"][0]))
    jp.load_scene(d / "fitted.json")


def test_fit_not_converged_exit_code_still_writes(files):
    d, truth, guess = files
    out = d / "partial.json"
    r = run("fit", "--scene", guess, "--target", str(d / "target.npy"), "--free", "kd,ks,shininess",
            "--max-steps", "1", "--out", str(out))
    assert r.returncode == 3, r.stderr
    assert json.loads(out.read_text())["status"] == "max_steps"


@pytest.mark.parametrize("extra,message", [
    (["--free", "kd,glow"], "--free: glow: unknown parameter"),
    (["--free", "kd", "--solver", "newton"], "--solver: expected one of"),
])
def test_fit_bad_input_one_line(files, extra, message):
    d, truth, guess = files
    r = run("fit", "--scene", guess, "--target", str(d / "target.png"), *extra, "--out", str(d / "bad.json"))
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (d / "bad.json").exists()


def test_fit_missing_target_wrong_size_and_empty_mask(files):
    d, truth, guess = files
    out = str(d / "bad.json")
    r = run("fit", "--scene", guess, "--target", str(d / "nope.png"), "--free", "kd", "--out", out)
    assert r.returncode == 2 and "nope.png: file not found" in r.stderr
    small = d / "small.npy"
    np.save(small, np.zeros((10, 12, 3), np.float32))
    r = run("fit", "--scene", guess, "--target", str(small), "--free", "kd", "--out", out)
    assert r.returncode == 2 and "target is 12x10 but its scene renders 64x64" in r.stderr
    mask = d / "mask.npy"
    np.save(mask, np.zeros((64, 64, 3), np.float32))
    r = run("fit", "--scene", guess, "--target", str(d / "target.npy"), "--free", "kd", "--mask", str(mask), "--out", out)
    assert r.returncode == 2 and "mask covers no pixel" in r.stderr
    r = run("fit", "--scene", guess, "--scene", guess, "--target", str(d / "target.npy"), "--free", "kd", "--out", out)
    assert r.returncode == 2 and "2 scenes but 1 targets" in r.stderr
    r = run("fit", "--scene", guess, "--target", str(d / "target.npy"), "--free", "attenuation,lights[0].spot_exponent", "--out", out)
    assert r.returncode == 2 and "not a spot light" in r.stderr
    assert not (d / "bad.json").exists()


def test_demo_runs_and_recovers(tmp_path):
    r = run_process("demo", "--out", str(tmp_path / "demo"), timeout=600)
    assert r.returncode == 0, r.stderr
    assert "converged" in r.stdout and "lights[0].quadratic_attenuation" in r.stdout
    result = json.loads((tmp_path / "demo" / "result.json").read_text())
    np.testing.assert_allclose(result["params"]["material.shininess"], [40.0], rtol=1e-3)
    # The picture: two rows (near and far lamp) of four 256x256 panels, the error panel's
    # colour bar under them and the convergence plot beside them.
    from PIL import Image

    from fitting._picture import GAP, LEFT, TOP

    picture = Image.open(tmp_path / "demo" / "demo.png")
    assert picture.mode == "RGB" and picture.width >= 4 * 256 + 300 and picture.height >= 2 * 256 + 40
    # The error panel (fourth column, first row) shows the silhouette: the heat map's
    # colours inside it, light grey around it, never one flat colour.
    x = LEFT + 3 * (256 + GAP)
    error = np.asarray(picture)[TOP:TOP + 256, x:x + 256].reshape(-1, 3)
    grey = np.all(error == error[0], axis=1)
    assert error[0].tolist() == [235, 235, 235] and 0.1 < 1 - grey.mean() < 0.9
    # Its scenes name their mesh so that they load from anywhere, not relative to nothing.
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "again.json").write_text(json.dumps(result["scenes"][0]))
    assert jp.load_scene(elsewhere / "again.json").mesh.faces.shape[0] > 1000


def test_exit_codes_tell_a_flagged_result_from_a_trustworthy_one(files):
    d, truth, guess = files
    out = d / "flagged.json"
    # An 8-bit target with a stated noise far below its quantisation: converged, but the
    # residual is many times the noise, so not to be trusted: exit 4, and the file says why.
    r = run("fit", "--scene", guess, "--target", str(d / "target.png"), "--free", "kd", "--noise", "1e-5",
            "--out", str(out))
    assert r.returncode == 4, (r.stdout, r.stderr)
    assert r.stdout.startswith("flagged: converged, but not to be trusted") and "warning: residual" in r.stdout
    result = json.loads(out.read_text())
    assert result["ok"] is False and result["status"] == "converged" and result["noise"] == 1e-5


@pytest.mark.parametrize("noise", ["inf", "nan", "0", "-1"])
def test_noise_must_be_positive_and_finite(files, noise):
    d, truth, guess = files
    r = run("fit", "--scene", guess, "--target", str(d / "target.npy"), "--free", "kd", "--noise", noise,
            "--out", str(d / "n.json"))
    assert r.returncode == 2 and "--noise: must be a positive finite number" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (d / "n.json").exists()


def test_outputs_never_replace_inputs(files, tmp_path):
    d, truth, guess = files
    target = d / "target.png"
    before = {p: p.read_bytes() for p in (target, d / "guess.json")}
    base = ["fit", "--scene", guess, "--target", str(target), "--free", "kd"]
    for extra, message in [(["--out", str(target)], "--out: "), (["--out", guess], "--out: "),
                           (["--out", str(d / "ok.json"), "--mtl", guess], "--mtl: "),
                           (["--out", str(d / "same"), "--mtl", str(d / "same")], "is also --out"),
                           (["--out", str(d / "." / "target.png")], "is an input"),
                           (["--out", SPOT], "is an input"),
                           (["--out", str(tmp_path)], "is a directory")]:
        r = run(*base, *extra)
        assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, (extra, r.stderr)
    assert {p: p.read_bytes() for p in before} == before
    assert not (d / "ok.json").exists() and not (d / "same").exists()
    named_like_an_image = tmp_path / "scene.npy"
    named_like_an_image.write_bytes(before[d / "guess.json"])
    r = run("render", str(named_like_an_image), "--out", str(named_like_an_image))
    assert r.returncode == 2 and "is an input" in r.stderr
    assert named_like_an_image.read_bytes() == before[d / "guess.json"]


def test_command_without_arguments_shows_help_and_version():
    r = run_process()  # as a user runs it
    assert r.returncode == 0 and "usage: jaxphong" in r.stdout and "render" in r.stdout and "fit" in r.stdout
    r = run("--version")  # the same `main` in this process (argparse's exit caught)
    assert r.returncode == 0 and r.stdout.startswith("jaxphong ") and "jax " in r.stdout
    r = run("fit", "--help")
    words = " ".join(r.stdout.split())  # (wrapped to the terminal's width)
    assert "(default: lm)" in words and "exit status: 0 a result to trust" in words
