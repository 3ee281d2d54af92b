"""The command answers at once where it can: --help, --version and every refusal of bad
input that needs no JAX come before JAX is loaded (one line, exit 2), and a slow first
compilation says what it is doing, once."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import jaxphong as jp

# The command in a new process, saying at the end on stderr whether JAX was imported (and
# how much CPU time the process used: a bound that a busy machine does not break).
_PROBE = ("import resource, sys\n"
          "from fitting.cli import main\n"
          "try:\n"
          "    code = main(sys.argv[1:])\n"
          "except SystemExit as e:\n"
          "    code = e.code\n"
          "usage = resource.getrusage(resource.RUSAGE_SELF)\n"
          "print(f'PROBE jax={\"jax\" in sys.modules} cpu={usage.ru_utime + usage.ru_stime:.3f}', file=sys.stderr)\n"
          "sys.exit(code)\n")


def _probe(*args, cwd, env=None, terminal=False):
    """(the process, its stderr lines before the probe's, whether JAX was loaded, CPU
    seconds); `terminal`: stderr is a terminal (a pseudo-terminal), as a user's is."""
    command = [sys.executable, "-c", _PROBE, *args]
    env = {**os.environ, **(env or {})}
    if not terminal:
        r = subprocess.run(command, check=False, capture_output=True, text=True, timeout=300, cwd=cwd, env=env)
    else:
        import pty
        import select

        master, slave = pty.openpty()
        try:
            r = subprocess.run(command, check=False, stdout=subprocess.PIPE, stderr=slave, text=True, timeout=300,
                               cwd=cwd, env=env)
        finally:
            os.close(slave)
        chunks = []
        while select.select([master], [], [], 0.5)[0]:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # (the other end closed: all is read)
                break
            if not chunk:
                break
            chunks.append(chunk)
        os.close(master)
        r.stderr = b"".join(chunks).decode().replace("\r\n", "\n")
    *lines, probe = r.stderr.strip().splitlines()
    jax_loaded = probe.split()[1] == "jax=True"
    return r, lines, jax_loaded, float(probe.split("cpu=")[1])


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["fit", "--help"], ["render", "--help"]])
def test_help_and_version_answer_without_jax(tmp_path, args):
    r, lines, jax_loaded, cpu = _probe(*args, cwd=tmp_path)
    assert r.returncode == 0 and r.stdout and not lines, r.stderr
    assert not jax_loaded
    assert cpu < 1.0, cpu  # the whole process: well under a second of CPU time


def _bad_inputs(tmp_path):
    scene = jp.example_path("spot.json")
    target = tmp_path / "target.png"
    _write_png(target)
    (tmp_path / "not-json.json").write_text("{\"mesh\": ")
    (tmp_path / "a-file").write_text("x")
    (tmp_path / "folder").mkdir()
    fit = lambda *more: ["fit", "--scene", scene, "--target", str(target), "--free", "kd",
                         "--out", "result.json", *more]
    return [
        (["render", "missing.json", "--out", "x.png"], "missing.json: scene file not found"),
        (["render", "not-json.json", "--out", "x.png"], "not-json.json: not valid JSON"),
        (["render", "folder", "--out", "x.png"], "is a directory, not a scene file"),
        (["render", "--out", "x.jpg"], "must end in .png"),
        (["render", "--out", "x.png", "--size", "12by4"], "--size: expected WIDTHxHEIGHT"),
        (["render", "--out", "x.png", "--size", "99999x4"], "must be at most 16384"),
        (["render", "--out", "x.png", "--shading", "toon"], "--shading: expected one of"),
        (["render", "--out", "nodir/x.png"], "does not exist"),
        (["export", "missing.json", "--obj", "x.obj"], "missing.json: scene file not found"),
        (["export", scene, "--obj", "x.stl"], "must end in .obj"),
        (["fit", "--scene", "missing.json", "--target", str(target), "--free", "kd", "--out", "r.json"],
         "missing.json: scene file not found"),
        (["fit", "--scene", scene, "--target", "missing.png", "--free", "kd", "--out", "r.json"],
         "missing.png: file not found"),
        (["fit", "--scene", scene, "--target", "folder", "--free", "kd", "--out", "r.json"],
         "folder: is a directory"),
        (fit("--scene", scene), "2 scenes but 1 targets"),
        (fit("--starts", "0"), "--starts: must be at least 1"),
        (fit("--mask", "missing-mask.png"), "missing-mask.png: file not found"),
        (fit("--mtl", "result.json"), "--mtl: result.json is also --out"),
        (fit("--picture", "fit.jpg"), "--picture: fit.jpg: must end in .png"),
        (["fit", "--scene", scene, "--target", str(target), "--free", "kd", "--out", "nodir/r.json"],
         "does not exist"),
        (["fit", "--scene", scene, "--target", str(target), "--free", "kd", "--out", scene],
         "is an input of this command"),
        (["demo", "--out", "a-file"], "--out: a-file exists and is not a directory"),
        (fit("--solver", "newton"), "--solver: expected one of ['lm', 'gauss-newton'"),
        (fit("--encoding", "rec709"), "--encoding: expected auto, linear, srgb or a gamma"),
        (fit("--encoding", "9"), "--encoding: a gamma from 0.2 to 5 is expected"),
        (fit("--noise", "-1"), "--noise: must be a positive finite number, got -1.0"),
        (fit("--noise", "nan"), "--noise: must be a positive finite number, got nan"),
        (fit("--max-steps", "0"), "--max-steps: must be at least 1, got 0"),
        (fit("--free", "kd,,ks"), "--free: 'kd,,ks': an empty parameter name"),
        (fit("--free", ","), "--free: no free parameters given"),
        (fit("--free", "diffuse"), "--free: diffuse: unknown parameter (expected kd, ks"),
        (fit("--free", "lights[0].colour"), "--free: lights[0].colour: unknown light field"),
        (fit("--free", "materials.steel.glow"), "--free: materials.steel.glow: unknown material field 'glow'"),
        (fit("--free", "kd,exposure"), "--free: exposure: a gain per target after the first"),
        (fit("--free", "material.back.glow"), "--free: material.back.glow: unknown parameter (material fields"),
        (["fit-many", "m.jsonl", "--out", "r.jsonl", "--solver", "newton"], "--solver: expected one of"),
        (["fit-many", "m.jsonl", "--out", "r.jsonl", "--free", "kd,shine"], "--free: shine: unknown parameter"),
        (["fit-many", "m.jsonl", "--out", "r.jsonl", "--encoding", "x"], "--encoding: expected auto"),
        (["fit-many", "m.jsonl", "--out", "r.jsonl", "--chunk", "0"], "--chunk: must be at least 1"),
    ] + [(fit("--target", str(tmp_path / name), "--scene", scene), f"{name}: {message}")
         for name, message in _bad_images(tmp_path)] + _bad_scenes(tmp_path, target) + _bad_contents(tmp_path, target)


def _bad_contents(tmp_path, target) -> list:
    """(arguments, what the refusal says) of what the scene's files and the targets hold,
    read before JAX is loaded too: by-name materials, texture maps, the mesh's numbers,
    a target's pixels and --free against the scene."""
    import json

    import numpy as np

    def scene(name, data):
        (tmp_path / name).write_text(json.dumps(data))
        return str(tmp_path / name)

    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "far.obj").write_text("v 0 0 0\nv 1e30 0 0\nv 0 1 0\nf 1 2 3\n")
    uv = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl red\n"
    for name, face in (("uv", "f 1/1 2/2 3/3"), ("uv-out", "f 1/1 2/2 3/9")):
        (tmp_path / f"{name}.obj").write_text(f"mtllib {name}.mtl\n{uv}{face}\n")
        (tmp_path / f"{name}.mtl").write_text("newmtl red\nKd 1 0 0\n")
    for name, body in (("no-map", "nowhere.png"), ("wide-map", "wide.png"), ("bad-map", "bad.png")):
        (tmp_path / f"{name}.obj").write_text(f"mtllib {name}.mtl\n{uv}f 1/1 2/2 3/3\n")
        (tmp_path / f"{name}.mtl").write_text(f"newmtl red\nKd 1 0 0\nmap_Kd {body}\n")
    _write_png(tmp_path / "wide.png", width=16385, height=1)
    (tmp_path / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\nnot a picture")
    nan, bright = np.full((2, 3, 3), 0.5), np.full((2, 3, 3), 0.5)
    nan[1, 2, 0], bright[0, 1, 2] = np.nan, 1.5
    np.save(tmp_path / "nan.npy", nan)
    np.save(tmp_path / "bright.npy", bright)
    np.save(tmp_path / "grey.npy", np.full((256, 256, 3), 0.5))  # spot's size
    nan_mask = np.ones((256, 256))
    nan_mask[3, 4] = np.nan
    np.save(tmp_path / "nan-mask.npy", nan_mask)
    np.save(tmp_path / "empty-mask.npy", np.zeros((256, 256), bool))
    np.save(tmp_path / "small-mask.npy", np.ones((32, 64), bool))
    cornell, spot = jp.example_path("cornell-box.json"), jp.example_path("spot.json")
    render = lambda path: ["render", path, "--out", "x.png"]
    fit = lambda scene, *more: ["fit", "--scene", scene, "--target", str(target), "--out", "r.json", *more]
    mtl = lambda name: str(tmp_path / f"{name}.mtl")
    masked = lambda mask: ["fit", "--scene", spot, "--target", str(tmp_path / "grey.npy"), "--out", "r.json",
                           "--free", "kd", "--mask", str(tmp_path / mask)]
    return [
        # (a) by-name materials that the mesh's .mtl lacks, and bad values in them
        (render(scene("absent.json", {"mesh": {"path": "uv.obj"}, "materials": {"blue": {"shininess": 1}}})),
         "absent.json: materials.blue: no such material in the mesh (its materials: red)"),
        (fit(scene("over.json", {"mesh": {"path": "uv.obj"}, "materials": {"red": {"shininess": 300}}}), "--free", "kd"),
         "over.json: materials.red.shininess: 300 is out of range [0, 128]"),
        # (b) texture maps: missing, larger than OpenGL's largest, not an image; vt out of range
        (render(scene("no-map.json", {"mesh": {"path": "no-map.obj"}})),
         f"{mtl('no-map')}:3: map {tmp_path / 'nowhere.png'}: texture file not found"),
        (["export", scene("wide-map.json", {"mesh": {"path": "wide-map.obj"}}), "--obj", "x.obj"],
         f"{mtl('wide-map')}:3: map {tmp_path / 'wide.png'}: 16385x1 texels, larger than 16384 a side"),
        (fit(scene("bad-map.json", {"mesh": {"path": "bad-map.obj"}}), "--free", "kd"),
         f"{mtl('bad-map')}:3: map {tmp_path / 'bad.png'}: cannot read the texture image"),
        (render(scene("uv-out.json", {"mesh": {"path": "uv-out.obj"}})),
         f"uv-out.json: mesh.path: {tmp_path / 'uv-out.obj'}:9: texture coordinate index out of range: 9"),
        # (c) the mesh's numbers: a vertex out of range, as read and as placed
        (render(scene("far.json", {"mesh": {"path": "far.obj"}})),
         "far.json: mesh.path: far.obj: vertex 2 has coordinate 1e+30, out of range [-1e+18, 1e+18]"),
        (render(scene("placed.json", {"meshes": [{"path": "tri.obj", "transform": {"scale": 1e18,
                                                                                   "translate": [1e18, 0, 0]}}]})),
         "placed.json: meshes[0].transform: places tri.obj's vertex 2 at coordinate 2e+18, out of range"),
        # (d) a target's pixels
        (fit(spot, "--target", str(tmp_path / "nan.npy"), "--scene", spot, "--free", "kd"),
         "nan.npy: 1 values that are not finite"),
        (fit(spot, "--target", str(tmp_path / "bright.npy"), "--scene", spot, "--free", "kd"),
         "bright.npy: values from 0.5 to 1.5; a target's values lie in [0, 1]"),
        (fit(spot, "--free", "kd"), "target.png: target is 3x2 but its scene renders 256x256 (targets are not resized)"),
        # ... and a mask's
        (masked("nan-mask.npy"), "nan-mask.npy: the mask contains values that are not finite"),
        (masked("empty-mask.npy"), "empty-mask.npy: the mask covers no pixel"),
        (masked("small-mask.npy"), "small-mask.npy: mask is 64x32, scene renders 256x256"),
        # (e) --free against the scene: a light it lacks, a material it lacks
        (fit(spot, "--free", "lights[3].diffuse"), "--free: lights[3].diffuse: the scene has 1 light(s)"),
        (fit(cornell, "--free", "materials.steel.diffuse"),
         "--free: materials.steel.diffuse: no material 'steel' in the scene (its materials: floor, ceiling"),
    ]


def _bad_scenes(tmp_path, target) -> list:
    """(arguments, what the refusal says) of scene files whose values are wrong: render,
    export and fit read them before JAX is loaded."""
    import json

    mesh = os.path.join(os.path.dirname(jp.example_path("spot.json")), "meshes", "spot.obj")
    cases = [({"image": {"width": 0}}, "image.width: expected a positive integer, got 0"),
             ({"image": {"width": 99999}}, "image.width: 99999 is out of range [1, 16384]"),
             ({"colour": [1, 0, 0]}, "colour: unknown key (expected one of"),
             ({"camera": {"eye": [0, 0, 0]}}, "camera.target: equals camera.eye"),
             ({"camera": {"fovy_deg": "wide"}}, "camera.fovy_deg: expected a number, got \"wide\""),
             ({"camera": {"near": 1e-30}}, "camera.near: 1e-30 is out of range [1e-18, 1e+18]"),
             ({"lights": [{"spot_cutoff": 120}]}, "lights[0].spot_cutoff: 120 is not in [0, 90] and not 180"),
             ({"lights": [{"position": [0, 0, 0, 0]}]}, "lights[0].position: a directional light (w = 0) needs"),
             ({"lights": []}, "lights: expected a non-empty list of lights, got []"),
             ({"shading": "toon"}, "shading: expected one of ['flat', 'gouraud', 'phong'], got \"toon\""),
             ({"background": [2, 0, 0, 1]}, "background[0]: 2 is out of range [0, 1]"),
             ({"light_model": {"two_side": 1}}, "light_model.two_side: expected true or false, got 1"),
             ({"meshes": [{"path": mesh}]}, "meshes: give either mesh (one OBJ file) or meshes"),
             ({"mesh": None}, "mesh: missing (a scene needs a mesh"),
             ({"mesh": {"file": mesh}}, "mesh.file: unknown key (expected one of ['path', 'vertex_colors'])"),
             ({"material": {"shininess": 200}}, "material.shininess: 200 is out of range [0, 128]"),
             ({"material": {"front": {"diffuse": [1, 0]}}}, "material.front.diffuse: expected a list of 3 or 4"),
             ({"material": {}, "materials": {}}, "materials: give either material (one for all faces)"),
             ({"mesh": None, "meshes": [{"path": mesh, "transform": {"scale": 0}}]},
              "meshes[0].transform.scale: 0 has a zero factor"),
             ({"mesh": None, "meshes": [{"path": mesh}, {"path": mesh, "name": " x"}]},
              "meshes[1].name: expected a name (printable, no leading or trailing space)"),
             ({"mesh": None, "meshes": [{"path": mesh, "material": {"ambient": "red"}}]},
              "meshes[0].material.ambient: expected a list of 3 or 4 numbers"),
             ({"mesh": None, "meshes": [{"path": mesh}], "material": {}}, "material: with meshes, each object"),
             ]
    out = []
    for i, (change, message) in enumerate(cases):
        data = {"mesh": {"path": mesh}, **change}
        data = {k: v for k, v in data.items() if v is not None}
        path = tmp_path / f"bad-scene-{i}.json"
        path.write_text(json.dumps(data))
        command = [["render", str(path), "--out", "x.png"], ["export", str(path), "--obj", "x.obj"],
                   ["fit", "--scene", str(path), "--target", str(target), "--free", "kd", "--out", "r.json"]][i % 3]
        out.append((command, f"bad-scene-{i}.json: {message}"))
    (tmp_path / "dup.json").write_text('{"shading": "flat", "shading": "phong", "mesh": {"path": "m.obj"}}')
    out.append((["render", str(tmp_path / "dup.json"), "--out", "x.png"], "dup.json: shading: appears more than once"))
    # The OBJ files it names are parsed before JAX loads too (their file:line).
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    (tmp_path / "obj-scene.json").write_text(json.dumps({"meshes": [{"path": mesh}, {"path": "bad.obj"}]}))
    (tmp_path / "no-obj.json").write_text(json.dumps({"mesh": {"path": "nowhere.obj"}}))
    # ... and the .mtl libraries of an OBJ whose groups give its materials.
    (tmp_path / "grouped.obj").write_text("mtllib bad.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n")
    (tmp_path / "bad.mtl").write_text("newmtl red\nKd 1 0\n")
    (tmp_path / "mtl-scene.json").write_text(json.dumps({"mesh": {"path": "grouped.obj"}}))
    out.append((["export", str(tmp_path / "mtl-scene.json"), "--obj", "x.obj"],
                "mtl-scene.json: mesh.path: " + str(tmp_path / "bad.mtl") + ":2: Kd"))
    out += [(["render", str(tmp_path / "obj-scene.json"), "--out", "x.png"],
             "obj-scene.json: meshes[1].path: " + str(tmp_path / "bad.obj") + ":4: "),
            (["fit", "--scene", str(tmp_path / "no-obj.json"), "--target", str(target), "--free", "kd", "--out",
              "r.json"], "no-obj.json: mesh.path: " + str(tmp_path / "nowhere.obj") + ": mesh file not found")]
    return out


def _write_png(path, depth: int = 8, colour: int = 2, width: int = 3, height: int = 2, body=None) -> None:
    """A PNG written by hand (so that its header can be wrong): `body` the raw IDAT bytes."""
    import struct
    import zlib

    chunk = lambda kind, data: (struct.pack(">I", len(data)) + kind + data
                                + struct.pack(">I", zlib.crc32(kind + data)))
    planes = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}[colour]
    if body is None:
        body = zlib.compress(b"".join(b"\0" + bytes((width * planes * depth + 7) // 8) for _ in range(height)))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0))
                     + chunk(b"IDAT", body) + chunk(b"IEND", b""))


def _bad_images(tmp_path) -> list:
    """(file name, what the refusal says) of target files that no reader decodes."""
    import zlib

    good = tmp_path / "target.png"
    whole = good.read_bytes()
    (tmp_path / "half.png").write_bytes(whole[:-14])  # (into the image data)
    (tmp_path / "flipped.png").write_bytes(whole[:20] + bytes([whole[20] ^ 1]) + whole[21:])
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "text.png").write_text("not an image")
    _write_png(tmp_path / "depth3.png", depth=3)
    _write_png(tmp_path / "short.png", body=zlib.compress(b"\0\0"))
    _write_png(tmp_path / "zero.png", width=0)
    (tmp_path / "cut.jpg").write_bytes(b"\xff\xd8\xff\xe0\x00\x10JFIF\x00")
    (tmp_path / "bad.npy").write_bytes(b"\x93NUMPY\x01\x00\x10\x00{'descr': oops}  ")
    damaged = "cannot read image, damaged"
    return [("half.png", f"{damaged} png file? (the file ends inside its 'IDAT' chunk)"),
            ("flipped.png", f"{damaged} png file? (the 'IHDR' chunk's checksum is wrong)"),
            ("empty.png", "an empty file; images are read from PNG"),
            ("text.png", "not a PNG (8 or 16 bit), JPEG or NumPy .npy file"),
            ("depth3.png", f"{damaged} png file? (bit depth 3 with colour type 2 is not a PNG's)"),
            ("short.png", f"{damaged} png file? (its image data holds 2 bytes of the 20 its header implies)"),
            ("zero.png", f"{damaged} png file? (an image of 0x2 pixels)"),
            ("cut.jpg", f"{damaged} jpeg file? (the file ends before its frame header)"),
            ("bad.npy", f"{damaged} npy file? (a header that is not NumPy's)")]


def test_the_names_any_scene_may_have_pass_the_spelling_check():
    # Spelling only: whether the scene has them is checked once it is read.
    from fitting._names import check_names

    names = ("kd,ks,ka,ke,shininess,attenuation,exposure,light_model.ambient,material.diffuse,"
             "material.back.specular,lights[3].position,lights[0].spot_exponent,materials.Material.001.diffuse,"
             "materials.steel.back.shininess,kd_map,materials.wood.diffuse_map,vertex_colors")
    assert check_names(names) == names.split(",")
    assert check_names(" auto ") == ["auto"]


def test_a_good_target_file_passes_the_structure_check(tmp_path):
    import numpy as np
    import png
    from PIL import Image

    from fitting._image_kind import check_image_file

    rgb = (np.arange(37 * 53 * 3) % 251).astype(np.uint8).reshape(37, 53, 3)
    Image.fromarray(rgb).save(tmp_path / "a.png")
    Image.fromarray(rgb).convert("P").save(tmp_path / "palette.png")
    Image.fromarray(rgb).save(tmp_path / "a.jpg")
    Image.fromarray(rgb).save(tmp_path / "progressive.jpg", progressive=True)
    np.save(tmp_path / "a.npy", rgb / 255.0)
    for interlace in (False, True):
        with open(tmp_path / f"grey{interlace}.png", "wb") as fh:
            png.Writer(53, 37, greyscale=True, bitdepth=4, interlace=interlace).write(fh, (rgb[..., 0] % 16).tolist())
        with open(tmp_path / f"rgba16{interlace}.png", "wb") as fh:
            png.Writer(53, 37, greyscale=False, alpha=True, bitdepth=16, interlace=interlace).write(
                fh, (np.repeat(rgb, 2, axis=2)[..., :4].reshape(37, -1).astype(int) * 257).tolist())
    for path in tmp_path.iterdir():
        kind = check_image_file(str(path))
        assert kind == {".png": "png", ".jpg": "jpeg", ".npy": "npy"}[path.suffix], path


# Many command lines in one new process, one after another, each as if alone: its exit
# status, everything written to stderr (file descriptor 2, not only `sys.stderr`) and
# whether JAX was imported once it returned, as JSON lines in the file argv[2]. (A process
# of its own for each costs ~0.4 s of start-up; JAX imported by one of them shows from
# that one on, so the first refusal that imports it is the one reported.)
_BATCH_PROBE = r"""
import json, os, sys, tempfile, warnings
from fitting.cli import main
with open(sys.argv[1]) as f:
    commands = json.load(f)
for args in commands:
    # Warnings already shown once are shown again, as in a process of its own.
    for module in list(sys.modules.values()):
        registry = getattr(module, "__warningregistry__", None)
        if isinstance(registry, dict):
            registry.clear()
    warnings.onceregistry.clear()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as err:
        os.dup2(err.fileno(), 2)
        try:
            try:
                code = main(args)
            except SystemExit as e:
                code = e.code
            sys.stderr.flush()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        err.seek(0)
        text = err.read().decode()
    with open(sys.argv[2], "a") as f:
        f.write(json.dumps({"code": code, "stderr": text, "jax": "jax" in sys.modules}) + "\n")
"""


def test_bad_input_is_refused_before_jax_is_loaded(tmp_path):
    import json

    cases = _bad_inputs(tmp_path)
    (tmp_path / "commands.json").write_text(json.dumps([args for args, _ in cases]))
    answers = tmp_path / "answers.jsonl"
    r = subprocess.run([sys.executable, "-c", _BATCH_PROBE, str(tmp_path / "commands.json"), str(answers)],
                       check=False, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    got = [json.loads(line) for line in answers.read_text().splitlines()]
    assert len(got) == len(cases), r.stderr
    for (args, message), answer in zip(cases, got):
        lines = answer["stderr"].strip().splitlines()
        assert answer["code"] == 2, (args, answer)
        assert len(lines) == 1 and message in lines[0] and "error:" in lines[0], (args, lines)
        assert not answer["jax"], args
    assert not (tmp_path / "result.json").exists()


def test_a_map_on_a_mesh_without_texture_coordinates_is_no_refusal(tmp_path):
    # Checked before JAX loads: not refused, and no warning yet (`load_scene` says it, once).
    import json
    import warnings

    from jaxphong.cli import check_scene_file

    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.json").write_text(json.dumps({"mesh": {"path": "tri.obj"}, "material": {"diffuse_map": "x.png"}}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        outline, values = check_scene_file(str(tmp_path / "s.json"))
    assert outline.material_names is None and len(values["lights"]) == 1
    with pytest.warns(jp.SceneWarning, match=r"s.json: material.diffuse_map: map .*x.png: the mesh has no texture "
                                             r"coordinates \(vt at every face corner\); the map is not used"):
        scene = jp.load_scene(tmp_path / "s.json")
    assert scene.material.diffuse_map is None


def test_a_usage_error_is_refused_before_jax_is_loaded(tmp_path):
    r, lines, jax_loaded, _ = _probe("render", "--out", "x.png", "--no-such-option", cwd=tmp_path)
    assert r.returncode == 2 and "unrecognized arguments: --no-such-option" in lines[-1]
    assert not jax_loaded


def test_a_first_compile_says_so_once_and_a_warm_run_says_nothing(tmp_path):
    # At a terminal, on an empty cache folder: one line, then nothing on a warm run.
    env = {"JAXPHONG_CACHE_DIR": str(tmp_path / "cache")}
    render = lambda out, **kw: _probe("render", "--out", out, "--size", "40x24", "--shading", "phong",
                                      cwd=tmp_path, env=env, **kw)
    first, lines, _, _ = render("a.png", terminal=True)
    assert first.returncode == 0, first.stderr
    assert lines == ["jaxphong: compiling the renderer for 40x24 phong (first run; later runs reuse it and "
                     "start in seconds)"], lines
    second, lines, _, _ = render("b.png", terminal=True)
    assert second.returncode == 0 and lines == [], lines
    # Piped, stderr holds only what went wrong.
    (tmp_path / "cache").rename(tmp_path / "old")
    third, lines, _, _ = render("c.png")
    assert third.returncode == 0 and lines == [], lines


def test_the_library_is_quiet_unless_asked(capsys):
    from jaxphong._compile import notice

    assert notice._state["stream"] is None  # nothing in this process asked for it
    scene = jp.simplify(jp.load_scene(jp.example_path("spot.json")).replace(width=24, height=16))
    jp.render(scene)
    assert "compiling" not in capsys.readouterr().err


def test_the_notice_comes_once_and_only_for_a_slow_new_program(monkeypatch):
    import io

    from jaxphong._compile import notice

    stream = io.StringIO()
    monkeypatch.setattr(notice, "_state", {"stream": stream, "said": False})
    monkeypatch.setattr(notice, "_seen", set())
    monkeypatch.setattr(notice, "DELAY_S", 0.05)
    import time

    with notice.compiling("something quick", 1) as start:
        start()
    with notice.compiling("a kept program (no start: it was on disk)", 2):
        time.sleep(0.2)
    assert stream.getvalue() == ""
    with notice.compiling("something slow", 3) as start:
        start()
        time.sleep(0.3)
    with notice.compiling("something else slow", 4) as start:
        start()
        time.sleep(0.3)
    assert stream.getvalue().count("\n") == 1 and "jaxphong: compiling something slow (" in stream.getvalue()


_WARM_FIT = """
import sys
import numpy as np
import equinox as eqx
import jaxphong as jp
jp.enable_cache()
import fitting
scene = jp.load_scene(jp.example_path("spot.json")).replace(width=32, height=32)
target = np.asarray(jp.render(scene), np.float64)
guess = scene.replace(material=eqx.tree_at(lambda m: m.diffuse, scene.material, np.array([0.3, 0.6, 0.5, 1.0],
                                                                                         np.float32)))
kd = fitting.fit(guess, target, "kd")
grey = np.full((scene.mesh.vertices.shape[0], 4), 0.5, np.float32)
colours = fitting.fit(eqx.tree_at(lambda s: s.mesh.vertex_colors, scene, grey, is_leaf=lambda x: x is None),
                      target, "vertex_colors")
print(kd.status, colours.status, "optimistix" in sys.modules, "lineax" in sys.modules)
"""


def test_a_warm_fit_imports_neither_optimistix_nor_lineax(tmp_path):
    """A fit whose programs are all kept never builds its solver on the host: a warm
    process skips optimistix's and lineax's imports (0.2 s), a first one traces with them."""
    env = {**os.environ, "JAXPHONG_CACHE_DIR": str(tmp_path / "cache")}
    run = lambda: subprocess.run([sys.executable, "-c", _WARM_FIT], check=True, capture_output=True, text=True,
                                 timeout=300, cwd=tmp_path, env=env).stdout.split()
    assert run() == ["converged", "converged", "True", "True"]
    assert run() == ["converged", "converged", "False", "False"]
