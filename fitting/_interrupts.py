"""Ctrl-C (SIGINT) and SIGTERM for the `jaxphong` command: a clean end at any moment.

While `stop_signals()` is active, the first SIGINT or SIGTERM raises KeyboardInterrupt in
the main thread (as Ctrl-C does by default; for SIGTERM, which would otherwise end the
process at once, too), so that a fit in progress stops and writes its best values so far.
Signals after the first do not interrupt that writing. A second signal is also seen at
once by a watcher thread (`signal.set_wakeup_fd`), which ends the process with the first
signal's code (128 + its number: 130, 143) even while the main thread is inside XLA's
compiler, where Python's own handlers wait until the compiler returns.

The command ends an interrupted run with `os._exit` (`fitting.cli.console`): XLA's compiler
threads may still be running then, and the interpreter's teardown under them crashed it
(a segfault, exit 139, in 3 of 8 tries).
"""

from __future__ import annotations

import _thread
import contextlib
import gc
import os
import signal
import socket
import sys
import threading
import time

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Stop:
    """What came: `signum`, the first signal's number (None while none has), and `code`,
    the exit status that stands for it (128 + the number, as a shell reports it)."""

    def __init__(self):
        self.signum: int | None = None
        self.deferring = 0  # inside `deferred()`: a signal is recorded, raised after
        self.redelivered = 0  # the first signal raised again (`swallowed`), not a second one
        self._again = self._in_hook = False
        self.delivered = False  # the KeyboardInterrupt reached code that catches it (`keep`, `raise_if_lost`)
        self.kept: list = []  # see `keep`
        self._collecting = None  # whether garbage collection was on before the signal (put back after)

    @property
    def code(self) -> int | None:
        return None if self.signum is None else 128 + self.signum

    @property
    def what(self) -> str:
        """How a message says what stopped the run."""
        return "stopped (SIGTERM)" if self.signum == signal.SIGTERM else "interrupted"


_active: list[Stop] = []


def flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass


@contextlib.contextmanager
def stop_signals():
    """Handle SIGINT and SIGTERM as described in the module's docstring, yielding the
    `Stop` that records which came; the previous handlers are put back after. Nested uses
    share the outer one's. Outside the main thread (where Python cannot set handlers) it
    changes nothing."""
    if _active:
        yield _active[-1]
        return
    stop = Stop()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, frame):
        if stop._in_hook:  # (raised in the hook, it would be lost again: the hook has asked
            stop._again = True  # for it once more, and the watcher delivers it once the hook has
            return  # returned; asking from inside a handler nested handlers without end)
        if stop.signum is None or (stop._again and not stop.delivered):
            if stop.signum is None:
                # No collection (and no XLA callback of it) from here to the end: nothing
                # of a cut-short compilation is freed under XLA's threads (see `keep`).
                stop._collecting = gc.isenabled()
                gc.disable()
            stop.signum = stop.signum or signum
            stop._again = False
            if not stop.deferring:
                raise KeyboardInterrupt

    def swallowed(unraisable):
        """A KeyboardInterrupt raised where Python cannot raise it (a garbage-collector
        callback, a __del__: "Exception ignored in ...") would be lost, and the run would
        go on: raised again in the main thread, at its next step."""
        if stop.signum is not None and isinstance(unraisable.exc_value, KeyboardInterrupt):
            stop._again, stop._in_hook = True, True
            try:
                watcher.raise_again()  # (the watcher waits for the hook to end)
            finally:
                stop._in_hook = False
            return
        previous_hook(unraisable)

    previous = {s: signal.signal(s, handler) for s in SIGNALS}
    watcher = _Watcher(stop)
    previous_hook = sys.unraisablehook
    sys.unraisablehook = swallowed
    _active.append(stop)
    try:
        yield stop
    finally:
        _active.pop()
        watcher.close()
        sys.unraisablehook = previous_hook
        for s, h in previous.items():
            signal.signal(s, h)
        if stop._collecting:
            gc.enable()


def keep(exc: BaseException) -> None:
    """Keep what an interrupt unwound alive until the process ends: code that catches the
    KeyboardInterrupt and goes on (a fit returning its best values so far) calls this.
    Freed, the frames it went through free JAX's objects of a compilation the signal cut
    short, which XLA's threads may still use (a crash, exit -11, in 2 of 60 tries)."""
    if _active:
        _active[-1].kept.append(exc)
        _active[-1].delivered = True  # (no redelivery after this: see `stop_signals`)


def raise_if_lost() -> None:
    """Raise KeyboardInterrupt if a signal came and no code has caught its KeyboardInterrupt
    yet (outside `deferred()`): called at each solver step and between problems. The
    redelivery `stop_signals` does for an interrupt Python swallowed can land in another
    place that swallows it (a run of `__del__`s, as freeing a compilation's objects is):
    this is where it is found for certain."""
    if _active:
        stop = _active[-1]
        if stop.signum is not None and not stop.delivered and not stop.deferring:
            stop.delivered = True
            raise KeyboardInterrupt


def current() -> Stop:
    """The active `stop_signals()`'s record (a fresh one, of no signal, outside it)."""
    return _active[-1] if _active else Stop()


@contextlib.contextmanager
def deferred():
    """A block a first signal does not cut short (writing a result, a results line): the
    signal is recorded, and raised as KeyboardInterrupt when the block is done."""
    if not _active:
        yield
        return
    stop = _active[-1]
    before = stop.signum
    stop.deferring += 1
    try:
        yield
    finally:
        stop.deferring -= 1
    if before is None and stop.signum is not None and not stop.delivered:
        stop.delivered = True
        raise KeyboardInterrupt


class _Watcher:
    """A thread that reads the signals' wake-up bytes: on the second signal it ends the
    process at once (see the module's docstring)."""

    def __init__(self, stop: Stop):
        self.stop = stop
        self.read, self.write = socket.socketpair()
        self.read.setblocking(True)
        self.write.setblocking(False)
        try:
            self.previous_fd = signal.set_wakeup_fd(self.write.fileno(), warn_on_full_buffer=False)
        except ValueError:  # not the main thread after all
            self.previous_fd = None
        self.thread = threading.Thread(target=self._run, name="jaxphong-signals", daemon=True)
        self.thread.start()

    _AGAIN = 0  # a byte no signal writes: `raise_again`'s request

    def raise_again(self):
        """Have the first signal raised in the main thread once more, from this thread."""
        try:
            self.write.send(bytes([self._AGAIN]))
        except OSError:
            pass

    def _run(self):
        seen = 0
        while True:
            try:
                data = self.read.recv(64)
            except OSError:
                return
            if not data:  # closed
                return
            if self._AGAIN in data and self.stop.signum is not None and not self.stop.delivered:
                # Raised while the main thread is still in the hook, it would be lost
                # again: delivered once the hook has returned.
                deadline = time.monotonic() + 1.0
                while self.stop._in_hook and time.monotonic() < deadline:
                    time.sleep(0.001)
                self.stop.redelivered += 1  # (before the signal's own wake-up byte comes)
                _thread.interrupt_main(self.stop.signum)
            seen += sum(1 for b in data if b in SIGNALS)
            if seen - self.stop.redelivered >= 2:
                first = self.stop.signum or data[0]
                print(f"jaxphong: {signal.Signals(first).name} again: stopping now", file=sys.stderr)
                flush()
                os._exit(128 + first)

    def close(self):
        if self.previous_fd is not None:
            signal.set_wakeup_fd(self.previous_fd)
        self.write.close()
        try:
            self.read.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.thread.join(timeout=1)
        self.read.close()


def exit_at_once(label: str = "jaxphong") -> None:
    """From now on SIGINT and SIGTERM end the process at once with 128 + the signal's
    number, and one line on stderr ("LABEL: interrupted"): for the moments before and
    after a command's own handling, when there is nothing to write."""

    def handler(signum, frame):
        print(f"{label}: {'stopped (SIGTERM)' if signum == signal.SIGTERM else 'interrupted'}", file=sys.stderr)
        flush()
        os._exit(128 + signum)

    for s in SIGNALS:
        signal.signal(s, handler)


def end_without_teardown(code: int) -> None:
    """End a command that loaded JAX with `os._exit(code)`: the interpreter's teardown of
    JAX's and XLA's objects (the CPU client, its thread pools, every compiled program)
    takes 0.3-0.6 s, a tenth of a warm fit's process, and writes nothing. Everything the
    command writes is written and closed before `main` returns (atomically), and stdout
    and stderr are flushed; what JAX's own exit handlers do that matters is done here
    first: wait for programs with side effects, leave a multi-process run."""
    import jax

    try:
        jax.effects_barrier()
        jax.distributed.shutdown()
        logging = sys.modules.get("logging")
        if logging is not None:
            logging.shutdown()  # (its handlers flushed, as at a normal exit)
    finally:
        flush()
        os._exit(code)

