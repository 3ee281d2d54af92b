"""Calling the peer scripts (`benchmarks/peers/<peer>_peer.py`), each in its own venv.

A peer runs as `.peers/<peer>/bin/python benchmarks/peers/<peer>_peer.py ...` in its own
process with a timeout; its JSON is read back, copied under OUT/peers/, and returned.
A missing venv or script, a crash, a timeout or unreadable output becomes a result with
"skipped" set to the reason: a peer never stops the run, and never leaves a silent gap.
"""

from __future__ import annotations

import json
import os
import shutil
import time

from .common import REPO, run_command

SETUP_HINT = "not installed: run benchmarks/peers/setup.sh"


def paths(peer: str, script: str | None = None) -> tuple[str, str]:
    """The peer's interpreter and its script (`benchmarks/peers/<script>.py`, default `<peer>_peer`)."""
    return (os.path.join(REPO, ".peers", peer, "bin", "python"),
            os.path.join(REPO, "benchmarks", "peers", f"{script or peer + '_peer'}.py"))


def installed(peer: str, script: str | None = None) -> str | None:
    """None when the peer can run, else why not."""
    python, script = paths(peer, script)
    missing = [p for p, ok in ((os.path.relpath(python, REPO), os.access(python, os.X_OK)),
                               (os.path.relpath(script, REPO), os.path.exists(script))) if not ok]
    return f"{SETUP_HINT} (missing {', '.join(missing)})" if missing else None


def run_peer(peer: str, args: list[str], out_json: str, timeout_s: float, copy_dir: str | None,
             label: str, script: str | None = None) -> dict:
    """Run one peer command; returns its JSON (plus wall_s), or {"peer", "skipped": reason}."""
    why = installed(peer, script)
    if why:
        return {"peer": peer, "skipped": why}
    python, script = paths(peer, script)
    cmd = [python, script, *args, "--out", out_json]
    t = time.perf_counter()
    done = run_command(cmd, timeout_s, cwd=REPO)
    wall = time.perf_counter() - t
    if done is None:
        return {"peer": peer, "skipped": f"timed out after {timeout_s:.0f} s", "wall_s": wall}
    code, stdout, stderr = done
    if code != 0 or not os.path.exists(out_json):
        tail = (stderr or stdout or "").strip().splitlines()[-1:] or ["no output"]
        return {"peer": peer, "skipped": f"failed (exit {code}): {tail[0][:200]}", "wall_s": wall}
    try:
        with open(out_json) as fh:
            result = json.load(fh)
    except (OSError, ValueError) as e:
        return {"peer": peer, "skipped": f"unreadable output: {e}", "wall_s": wall}
    result.setdefault("peer", peer)
    result.setdefault("skipped", None)
    result["wall_s"] = wall
    if copy_dir:
        os.makedirs(copy_dir, exist_ok=True)
        shutil.copy(out_json, os.path.join(copy_dir, f"{label}.json"))
    return result
