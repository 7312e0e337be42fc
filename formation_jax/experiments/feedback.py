"""What a study or sweep tells the user while it runs (on stderr, only on a terminal).

    compiling the Design 2 solve (about 65 s the first time, less from the JAX cache) ...
    compiled and solved the first 16 scenarios in 28.1 s
    montecarlo: 100%|██████████| 512/512 [00:24<00:00, 20.9 scenario/s]
    writing the outputs: 100%|██████████| 7/7 [00:41<00:00, 5.9 s/step]

The solving bar starts after the first block, which holds the compilation, so its
rate and ETA are those of the solves alone. progress=False, or stderr not a terminal:
silent. progress="always": shown anyway (tests).
"""

from __future__ import annotations

import sys
import time

# The first block of a study (compilation + its solve) with empty JAX caches, measured on
# the shared 2-core machine (benchmarks/RESULTS.md, "What a study's metrics cost"):
# Design 1 and 2 studies of width 16, Design 3 of width 2.
COMPILE_S = {"design1": 55, "design2": 65, "design3": 140}
DESIGN_NAMES = {"design1": "Design 1", "design2": "Design 2", "design3": "Design 3"}


def enabled(progress) -> bool:
    if progress == "always":
        return True
    return bool(progress) and sys.stderr.isatty()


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
