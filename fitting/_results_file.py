"""`jaxphong fit-many`'s results files: one JSON line a problem, appended with one write
and an fsync each, read back (a torn last line cut off), and merged across the part
files of several processes (`fitting._job`)."""

from __future__ import annotations

import glob
import json
import os
import sys

from jaxphong.cli import CliError

BAD_INPUT = "bad-input"  # the status of a line that could not be fitted


def part_path(out: str, process: int) -> str:
    """Process `process`'s own results file of a multi-process run."""
    return f"{out}.process-{process}"


def part_paths(out: str) -> list[str]:
    """The part files of `out` there are now, of any earlier run and process count."""
    return sorted(p for p in glob.glob(glob.escape(out) + ".process-*") if p[len(out) + 9:].isdigit())


def read_results(path: str, repair: bool) -> list[dict]:
    """The result lines of a results file (none if it does not exist).

    A last line without its newline that starts as a result line does is a write a kill
    cut short: with `repair` it is cut off the file (the file is this process's to append
    to), else only skipped.

    Raises:
        CliError: a line is not a result (not this command's file, or damaged), naming
            the line; nothing is changed then.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        return []
    except OSError as e:
        raise CliError(f"{path}: cannot read the results ({e.strerror or e})") from None
    complete = data.rfind(b"\n") + 1
    results = []
    for number, raw in enumerate(data[:complete].split(b"\n")[:-1], start=1):
        results.append(_result(raw, path, number))
    torn = data[complete:]
    if torn:
        if not torn.startswith(_LINE_START):  # not a line of ours cut short: someone else's file
            _result(torn, path, len(results) + 1)
        if repair:
            os.truncate(path, complete)
            print(f"jaxphong fit-many: {path}: dropped a last line cut short (a run was stopped while "
                  "writing it); its problem is fitted again", file=sys.stderr)
    return results


# How every result line starts (`result_line`, `bad_line`): a torn last line must too.
_LINE_START = b'{"id": '


def _result(raw: bytes, path: str, number: int) -> dict:
    """A result line, parsed; CliError if it is not one."""
    try:
        line = json.loads(raw)
        if not isinstance(line, dict) or not isinstance(line.get("id"), str):
            raise ValueError("not a result")
    except ValueError:
        raise CliError(f"{path}: line {number} is not a result line of jaxphong fit-many (another file, or "
                       "damaged?); give another --out, or remove that line") from None
    return line


class ResultsFile:
    """A results file opened for appending: each line one write, flushed to the disk."""

    def __init__(self, path: str):
        self.path = path
        new = not os.path.exists(path)
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        if new:  # the file's name is on the disk too, not only its lines
            _fsync_dir(path)

    def append(self, line: dict) -> None:
        data = (json.dumps(line, allow_nan=False) + "\n").encode("utf-8")
        view = memoryview(data)
        while view:  # one write in practice; a short write goes on, never a half line left
            view = view[os.write(self.fd, view):]
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # not every file system syncs a directory
    finally:
        os.close(fd)


def merge(out: str) -> list[dict]:
    """Fold every part file into `out` (one line an id, a later result replacing an earlier
    one, ordered by manifest line), atomically, and remove the parts. Returns the lines."""
    from jaxphong.files import atomic_write_text

    parts = part_paths(out)
    lines = read_results(out, repair=False) + [r for p in parts for r in read_results(p, repair=False)]
    latest = {}
    for r in lines:
        latest.pop(r["id"], None)  # re-insert: the later one, in its place
        latest[r["id"]] = r
    if parts or len(latest) != len(lines):
        merged = sorted(latest.values(), key=lambda r: r.get("line", 0)) if parts else list(latest.values())
        atomic_write_text(out, "".join(json.dumps(r, allow_nan=False) + "\n" for r in merged))
        for p in parts:
            os.unlink(p)
    return list(latest.values())


def done_results(out: str, own: str) -> dict:
    """id -> the result line already written for it, in `out` or any part file; `own`, the
    file this process appends to, has a torn last line cut off. Bad-input results are not
    kept as done: the line is tried again (its files may have been fixed since)."""
    done = {}
    for path in dict.fromkeys([out, *part_paths(out), own]):
        for r in read_results(path, repair=path == own):
            if r.get("status") == BAD_INPUT:
                done.pop(r["id"], None)
            else:
                done[r["id"]] = r
    return done
