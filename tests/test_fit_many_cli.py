"""`jaxphong fit-many`: a manifest of fits, as a user runs it, and as a kill or a second
host meets it.

The commands run in this process (`fitting.cli.main`) where they can: a subprocess pays
JAX's import and compilation again. Only the kill and the two processes as two hosts run
as subprocesses.
"""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from test_cli import run as run_in_process
from test_fit_cli import write_scene

import jaxphong as jp
from jaxphong._io import write_image

FREE = "kd,ks,shininess"
# Six materials to recover: (diffuse, specular, shininess).
MATERIALS = [([0.7, 0.35, 0.2], 0.5, 30), ([0.2, 0.6, 0.3], 0.3, 20), ([0.5, 0.5, 0.8], 0.6, 45),
             ([0.8, 0.7, 0.1], 0.2, 15), ([0.3, 0.3, 0.3], 0.4, 60), ([0.6, 0.2, 0.6], 0.5, 25)]


def run(*argv):
    """(exit code, stdout, stderr) of the command, run in this process (`test_cli.run`)."""
    done = run_in_process(*argv)
    return done.returncode, done.stdout, done.stderr


def command(*argv):
    return [sys.executable, "-m", "fitting.cli", *argv]


def write_manifest(path, lines):
    path.write_text("".join((line if isinstance(line, str) else json.dumps(line)) + "\n" for line in lines))
    return str(path)


def results(path):
    return [json.loads(line) for line in open(path)]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A folder of six problems (targets rendered from the shipped spot mesh with six
    materials, one guess for all) and the manifest of them, paths relative to it."""
    d = tmp_path_factory.mktemp("fit-many")
    write_scene(d / "guess.json", diffuse=[0.3, 0.6, 0.5, 1], specular=[0.2, 0.2, 0.2, 1], shininess=12)
    for i, (kd, ks, n) in enumerate(MATERIALS):
        truth = write_scene(d / f"truth{i}.json", diffuse=[*kd, 1], specular=[ks, ks, ks, 1], shininess=n)
        image = jp.render(jp.simplify(jp.load_scene(truth)))
        write_image(d / f"target{i}.{'png' if i == 5 else 'npy'}", image)
    lines = [{"id": f"m{i}", "scene": "guess.json", "target": f"target{i}.{'png' if i == 5 else 'npy'}"}
             for i in range(6)]
    lines[2]["mask"] = "mask.npy"
    mask = np.ones((64, 64), bool)
    mask[:, :8] = False
    np.save(d / "mask.npy", mask)
    manifest = write_manifest(d / "good.jsonl", lines)
    return d, lines, manifest


@pytest.fixture(scope="module")
def reference(data):
    """The six problems' results of one uninterrupted run, by id."""
    d, lines, manifest = data
    out = d / "reference.jsonl"
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 0, (stdout, stderr)
    assert "6 problems: 6 ok, 0 flagged, 0 not converged, 0 bad input" in stdout, stdout
    return {r["id"]: r for r in results(out)}


def assert_same(got, reference):
    """Every id once, each with the reference's outcome and values (to rounding: batches
    differ between runs)."""
    ids = [r["id"] for r in got]
    assert sorted(ids) == sorted(reference) and len(set(ids)) == len(ids), ids
    for r in got:
        ref = reference[r["id"]]
        assert (r["status"], r["ok"], r["outcome"], r["line"]) == (ref["status"], ref["ok"], ref["outcome"], ref["line"])
        for name, value in ref["params"].items():
            np.testing.assert_allclose(r["params"][name], value, rtol=1e-5, atol=1e-7, err_msg=r["id"])


def test_results_recover_each_material(data, reference):
    d, lines, manifest = data
    for i, (kd, ks, n) in enumerate(MATERIALS):
        r = reference[f"m{i}"]
        assert r["ok"] and r["status"] == "converged" and r["outcome"] == "ok" and r["exit_code"] == 0
        assert r["line"] == i + 1 and r["free"] == ["material.diffuse", "material.specular", "material.shininess"]
        np.testing.assert_allclose(r["params"]["material.diffuse"], kd, atol=5e-3)
        np.testing.assert_allclose(r["params"]["material.shininess"], [n], rtol=0.03)
        # what RESULT.json holds, with the files by full path
        assert r["inputs"]["targets"] == [str(d / lines[i]["target"])] and r["inputs"]["scenes"] == [str(d / "guess.json")]
        assert r["inputs"]["command"][:2] == ["jaxphong", "fit-many"] and r["versions"]["jax"] and r["scenes"]
    assert reference["m2"]["inputs"]["masks"] == [str(d / "mask.npy")]


def test_bad_lines_are_reported_and_the_rest_finish(data, tmp_path):
    d, lines, manifest = data
    shutil.copytree(d, tmp_path / "job", ignore=shutil.ignore_patterns("*.jsonl*"))
    rows = [lines[0], '{"id": "broken", "scene": ', {"id": "gone", "scene": "guess.json", "target": "nope.npy"},
            {**lines[1], "max_steps": 1}, {"scene": "guess.json", "target": "target3.npy", "free": "kd,glow"},
            lines[4], {"id": "pair", "scene": "guess.json", "targets": ["target3.npy", "target3.npy"]}]
    manifest = write_manifest(tmp_path / "job" / "manifest.jsonl", rows)
    out = tmp_path / "results.jsonl"
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 5, (stdout, stderr)
    assert "7 problems: 3 ok, 0 flagged, 1 not converged, 3 bad input" in stdout, stdout
    messages = stderr.strip().splitlines()
    assert len(messages) == 3, stderr
    assert "line 2 (id '2'): bad input: not JSON" in messages[0]
    assert "line 3 (id 'gone'): bad input:" in messages[1] and "nope.npy: file not found" in messages[1]
    assert "line 5 (id '5'): bad input: free: glow: unknown parameter" in messages[2]
    first = {r["id"]: r for r in results(out)}
    assert sorted(first) == ["2", "5", "gone", "m0", "m1", "m4", "pair"]
    assert first["pair"]["inputs"]["targets"] == [str(tmp_path / "job" / "target3.npy")] * 2
    assert first["2"]["status"] == "bad-input" and first["2"]["outcome"] == "bad input" and not first["2"]["ok"]
    assert first["m1"]["status"] == "max_steps" and first["m1"]["exit_code"] == 3
    # Again: the fitted problems are kept as they are, the bad lines tried again (still bad).
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 5 and len(stderr.strip().splitlines()) == 3, (stdout, stderr)
    again = {r["id"]: r for r in results(out)}
    assert len(results(out)) == 7 and again["m0"] == first["m0"] and again["m1"] == first["m1"]
    # Fixed, the bad line is fitted; the rest stay.
    (tmp_path / "job" / "nope.npy").write_bytes((tmp_path / "job" / "target2.npy").read_bytes())
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 5 and "resuming: 4 of 7" in stdout and "/7] gone: ok (converged" in stdout, (stdout, stderr)
    assert {r["id"]: r["outcome"] for r in results(out)}["gone"] == "ok" and len(results(out)) == 7


def test_torn_last_line_is_fitted_again(data, reference, tmp_path):
    d, lines, manifest = data
    out = tmp_path / "results.jsonl"
    text = (d / "reference.jsonl").read_bytes()
    out.write_bytes(text[:len(text) - 200])  # a kill in the middle of the last write
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 0 and "cut short" in stderr and "resuming: 5 of 6" in stdout, (stdout, stderr)
    assert_same(results(out), reference)
    # A line before the last that is not a result: not this command's file; refused.
    out.write_text('{"id": "m0"}\nnot json\n{"id": "m1"}\n')
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE)
    assert code == 2 and "line 2 is not a result line" in stderr, stderr
    out.write_text("v 0 0 0\nv 1 0 0")  # someone else's file, without a last newline: left as it is
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE)
    assert code == 2 and "line 1 is not a result line" in stderr and out.read_text() == "v 0 0 0\nv 1 0 0", stderr


def test_out_must_not_be_an_input(data, tmp_path):
    d, lines, manifest = data
    for out in (manifest, str(d / "target0.npy"), str(d / "guess.json"), str(d / "mask.npy")):
        before = open(out, "rb").read()
        code, stdout, stderr = run("fit-many", manifest, "--out", out, "--free", FREE)
        assert code == 2 and "is an input of this command" in stderr, (out, stderr)
        assert open(out, "rb").read() == before
    for argv, message in [(["--chunk", "0"], "--chunk: must be at least 1"),
                          (["--solver", "newton"], "--solver: expected one of")]:
        code, stdout, stderr = run("fit-many", manifest, "--out", str(tmp_path / "r.jsonl"), "--free", FREE, *argv)
        assert code == 2 and message in stderr and len(stderr.strip().splitlines()) == 1, stderr
    code, stdout, stderr = run("fit-many", str(tmp_path / "none.jsonl"), "--out", str(tmp_path / "r.jsonl"))
    assert code == 2 and "none.jsonl: cannot read the manifest" in stderr, stderr
    assert not os.listdir(tmp_path)


def test_killed_run_resumes(data, reference, tmp_path):
    """SIGKILL once the first chunk of two is written; the re-run fits the rest only."""
    d, lines, manifest = data
    out = tmp_path / "results.jsonl"
    proc = subprocess.Popen(command("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        while not (out.exists() and out.read_bytes().count(b"\n") >= 2):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    kept = out.read_bytes().count(b"\n")
    assert 2 <= kept < 6, kept  # killed in the middle, not after the end
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 0 and f"resuming: {kept} of 6" in stdout, (stdout, stderr)
    assert stdout.count(": ok (converged") == 6 - kept
    assert_same(results(out), reference)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_as_two_hosts_equal_one(data, reference, tmp_path):
    """JAX's multi-process runtime, two CPU processes on this machine as two hosts: each
    fits its share into a file of its own, process 0 merges them after a barrier.

    Four of the six problems (one with a mask), one chunk of two a process: each process
    compiles its programs afresh whatever the cache holds (a multi-process run's cache keys
    are not a single process's, process 1's not process 0's, and only process 0 writes),
    so the time here is two imports and one compilation, not more problems."""
    d, lines, manifest = data
    manifest = write_manifest(tmp_path / "four.jsonl", [{**line, **{k: str(d / line[k]) for k in ("scene", "target", "mask")
                                                                    if k in line}} for line in lines[:4]])
    out = tmp_path / "results.jsonl"
    address = f"127.0.0.1:{free_port()}"
    procs = [subprocess.Popen(command("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2",
                                      "--coordinator", address, "--num-processes", "2", "--process-id", str(i)),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    outputs = [p.communicate(timeout=300) for p in procs]
    for p, (stdout, stderr) in zip(procs, outputs):
        assert p.returncode == 0, (stdout, stderr)
    assert "(process 1 of 2): 2 problems: 2 ok" in outputs[1][0], outputs[1]
    assert "merged the results of 2 processes" in outputs[0][0] and "4 problems: 4 ok" in outputs[0][0], outputs[0]
    got = results(out)
    assert [r["line"] for r in got] == [1, 2, 3, 4] and sorted(os.listdir(tmp_path)) == ["four.jsonl", "results.jsonl"]
    assert_same(got, {f"m{i}": reference[f"m{i}"] for i in range(4)})


def test_batches_go_to_fit_many_and_ctrl_c_keeps_what_is_written(data, reference, tmp_path, monkeypatch):
    """Problems of equal options reach `fitting._many.fit_many` in chunks, each chunk's
    results written before the next; Ctrl-C in the second chunk: exit 130, the first kept."""
    import types

    import fitting
    d, lines, manifest = data
    calls = []

    def fit_many(scenes, targets, free, masks=None, **options):
        calls.append((len(scenes), masks is not None, options))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return [fitting.fit(s, t, free, masks=None if masks is None else masks[i], **options)
                for i, (s, t) in enumerate(zip(scenes, targets))]

    monkeypatch.setitem(sys.modules, "fitting._many", types.SimpleNamespace(fit_many=fit_many))
    out = tmp_path / "results.jsonl"
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 130 and "interrupted" in stderr and "4 not done" in stdout, (stdout, stderr)
    assert calls[0] == (2, False, {"solver": "lm", "max_steps": None, "noise": None}) and len(calls) == 2
    assert [r["id"] for r in results(out)] == ["m0", "m1"]
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 0 and calls[2][:2] == (2, True), (stdout, stderr)
    assert_same(results(out), reference)


def test_sigterm_keeps_what_is_written(data, reference, tmp_path, monkeypatch):
    """SIGTERM in the second chunk is handled as Ctrl-C: exit 143, the first chunk kept, the
    handler there was before put back; the re-run fits the rest."""
    import types

    import fitting
    d, lines, manifest = data
    calls = []

    def fit_many(scenes, targets, free, masks=None, **options):
        calls.append(len(scenes))
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # handled at once, in this (the main) thread
            raise AssertionError("SIGTERM did not stop the run")
        return [fitting.fit(s, t, free, masks=None if masks is None else masks[i], **options)
                for i, (s, t) in enumerate(zip(scenes, targets))]

    monkeypatch.setitem(sys.modules, "fitting._many", types.SimpleNamespace(fit_many=fit_many))
    before = signal.getsignal(signal.SIGTERM)
    out = tmp_path / "results.jsonl"
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 143 and "stopped (SIGTERM)" in stderr and "4 not done" in stdout, (stdout, stderr)
    assert signal.getsignal(signal.SIGTERM) is before and [r["id"] for r in results(out)] == ["m0", "m1"]
    code, stdout, stderr = run("fit-many", manifest, "--out", str(out), "--free", FREE, "--chunk", "2")
    assert code == 0 and "resuming: 2 of 6" in stdout, (stdout, stderr)
    assert_same(results(out), reference)
