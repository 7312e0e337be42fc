"""Feedback while a command works: phase lines with a running elapsed time, updated in
place on a terminal (stderr), e.g.

    solving D1-1 (a new solve structure is compiled first) ... 23 s
    writing the outputs: 4 figures (speeds.png) ... 6 s

Silent with --quiet or when stdout or stderr is not a terminal. A phase draws from a
small thread, so a solve or a compilation needs no callback: nothing is recompiled
for the feedback. Counters (bars) over known totals use tqdm on the same stream.
"""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager


def on_terminal() -> bool:
    return sys.stderr.isatty() and sys.stdout.isatty()


class _Phase:
    def __init__(self, text: str, stream):
        self.text, self.stream = text, stream
        self.start = time.perf_counter()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._tick, daemon=True)
        self._thread.start()

    def update(self, text: str) -> None:
        with self._lock:
            self.text = text
        self._draw()

    def _draw(self, end: str = "") -> None:
        with self._lock:
            line = f"{self.text} ... {time.perf_counter() - self.start:.0f} s"
            self.stream.write("\r\033[K" + line + end)
            self.stream.flush()

    def _tick(self) -> None:
        while not self._stop.wait(0.5):
            self._draw()

    def close(self, done: bool) -> None:
        self._stop.set()
        self._thread.join()
        with self._lock:
            self.text += "" if done else " (stopped)"
        self._draw(end="\n")


class _Silent:
    def update(self, text: str) -> None:
        pass


class Feedback:
    """Phase lines on a terminal; nothing otherwise (see the module docstring)."""

    def __init__(self, enabled: bool, stream=None):
        self.enabled = bool(enabled)
        self.stream = stream if stream is not None else sys.stderr

    @classmethod
    def for_args(cls, args) -> "Feedback":
        return cls(not args.quiet and on_terminal())

    @contextmanager
    def phase(self, text: str):
        """Show `text` with its elapsed time until the block ends; yields an object
        whose `update(text)` changes the line."""
        if not self.enabled:
            yield _Silent()
            return
        p = _Phase(text, self.stream)
        ok = False
        try:
            yield p
            ok = True
        finally:
            p.close(ok)

    def bar(self, total: int, desc: str, unit: str = "it"):
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit=unit, file=self.stream, disable=not self.enabled, leave=True)
