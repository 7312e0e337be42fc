"""What a command tells the user while it works, on stderr and only on a terminal.

Phase lines with a running elapsed time, updated in place (`Feedback`, the commands of
formation_jax.cli), e.g.

    solving D1-1 (a new solve structure is compiled first) ... 23 s
    writing the outputs: 4 figures (speeds.png) ... 6 s

A phase draws from a small thread, so a solve or a compilation needs no callback: nothing
is recompiled for the feedback. A study, sweep or worst-case search (formation_jax.experiments)
says what it compiles, then shows bars over the scenarios and the output steps (`Solving`,
`Writing`, tqdm on the same stream):

    compiling the Design 2 solve (about 65 s the first time, less from the JAX cache) ...
    compiled and solved the first 16 scenarios in 28.1 s
    montecarlo: 100%|██████████| 512/512 [00:24<00:00, 20.9 scenario/s]
    writing the outputs: 100%|██████████| 7/7 [00:41<00:00, 5.9 s/step]

The solving bar starts after the first block, which holds the compilation, so its rate and
ETA are those of the solves alone. Silent with --quiet (progress=False) or when stderr is not
a terminal; progress="always": shown anyway (tests). No JAX is imported here.
"""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager


def on_terminal() -> bool:
    """Feedback is drawn on stderr: shown when stderr is a terminal."""
    return sys.stderr.isatty()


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


# The first block of a study (compilation + its solve) with empty JAX caches, measured on
# the shared 2-core machine (benchmarks/RESULTS.md, "What a study's metrics cost"):
# Design 1 and 2 studies of width 16, Design 3 of width 2.
COMPILE_S = {"design1": 55, "design2": 65, "design3": 140}
DESIGN_NAMES = {"design1": "Design 1", "design2": "Design 2", "design3": "Design 3"}


def enabled(progress) -> bool:
    if progress == "always":
        return True
    return bool(progress) and on_terminal()


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class Solving:
    """The compile phase line, then a bar over the scenarios (update(k) after each block)."""

    def __init__(self, progress, total: int, initial: int, desc: str, design: str):
        self.on = enabled(progress)
        self.total, self.initial, self.desc = int(total), int(initial), desc
        self.bar = None
        self.note = ""
        self.t0 = time.perf_counter()
        if self.on and self.initial < self.total:
            about = COMPILE_S.get(design)
            hint = f" (about {about} s the first time, less from the JAX cache)" if about else ""
            _say(f"compiling the {DESIGN_NAMES.get(design, design)} solve{hint} ...")

    def update(self, k: int) -> None:
        if not self.on:
            return
        if self.bar is None:
            _say(f"compiled and solved the first {k} scenarios in {time.perf_counter() - self.t0:.1f} s")
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, initial=self.initial + k, unit="scenario", desc=self.desc,
                            smoothing=0.1, file=sys.stderr)
            if self.note:
                self.bar.set_postfix_str(self.note)
        else:
            self.bar.update(k)

    def postfix(self, text: str) -> None:
        """A short note after the bar (the worst-case search's phase and best value so far)."""
        self.note = text
        if self.bar is not None:
            self.bar.set_postfix_str(text)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class Writing:
    """A bar over the steps of writing the outputs (table, worst-run folders, figures)."""

    def __init__(self, progress, steps: int, desc: str = "writing the outputs"):
        self.bar = None
        if enabled(progress):
            from tqdm.auto import tqdm

            self.bar = tqdm(total=int(steps), unit="step", desc=desc, file=sys.stderr)

    def step(self, what: str = "") -> None:
        if self.bar is not None:
            if what:
                self.bar.set_postfix_str(what)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
