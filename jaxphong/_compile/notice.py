"""The one line a slow first compilation says, so that a user waiting for it knows why.

A new process spends nearly all of its first seconds compiling (10-30 s for a first fit),
and without a word that reads as a hang. When one of the compile layer's programs is new
(no kept trace of it on disk, or no cache: its first call in this process) and tracing and
compiling it take more than `DELAY_S`, one line goes to the chosen stream, once per
process:

    jaxphong: compiling the renderer for 256x256 phong (first run; later runs reuse it and start in seconds)

Off unless asked for (`announce_compilation(sys.stderr)`): the `jaxphong` command turns it
on while a command runs with stderr at a terminal; a library stays quiet.
"""

from __future__ import annotations

import contextlib
import threading

from . import cache

DELAY_S = 1.0  # a compilation shorter than this says nothing

_state = {"stream": None, "said": False}
_seen: set = set()
_lock = threading.Lock()


def announce_compilation(stream=None) -> None:
    """Say on `stream` (e.g. `sys.stderr`; None: stay quiet, the default) when a program of
    jaxphong's, or one run through `kept_call`, is compiling for the first time in this
    process and that takes more than a second: one line, once per process."""
    _state["stream"] = stream


def wanted() -> bool:
    """Whether a notice may still be said (a stream is set, and nothing said yet)."""
    return _state["stream"] is not None and not _state["said"]


def _say(what: str) -> None:
    with _lock:
        stream = _state["stream"]
        if stream is None or _state["said"]:
            return
        _state["said"] = True
    later = ("first run; later runs reuse it and start in seconds" if cache._state["path"] else
             "the compilation cache is off, so every run compiles again")
    try:
        print(f"jaxphong: compiling {what} ({later})", file=stream, flush=True)
    except (OSError, ValueError):  # a closed or broken stream: the notice is not worth an error
        pass


def _nothing() -> None:
    pass


@contextlib.contextmanager
def compiling(what: str, signature):
    """Around the first call of a program in this process (`signature`: what keys it
    here). Yields `start`: called when the program turns out to be new (no kept trace),
    it starts the clock, and `_say(what)` runs if the block is still running `DELAY_S`
    later. Later calls of the same signature, and every call while no stream is set or
    once the line was said, cost a set look-up."""
    if not wanted() or signature in _seen:
        yield _nothing
        return
    _seen.add(signature)
    timers = []

    def start() -> None:
        if not timers:
            timers.append(threading.Timer(DELAY_S, _say, (what,)))
            timers[0].daemon = True
            timers[0].start()

    try:
        yield start
    finally:
        for timer in timers:
            timer.cancel()
