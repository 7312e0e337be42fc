"""Several processes (machines) on one study through `jax.distributed`.

Every process runs the same command with the same --out on a shared filesystem;
process p computes the chunks c with c % P == p on its local devices, writes each
finished chunk atomically, waits at a barrier, and process 0 merges the chunks
into the final outputs. No data moves between processes except through the files.

Launch (see docs/montecarlo.md):

    FORMATION_JAX_COORDINATOR=host0:12345 FORMATION_JAX_NUM_PROCESSES=2 FORMATION_JAX_PROCESS_ID=0 formation-jax montecarlo ...
    FORMATION_JAX_COORDINATOR=host0:12345 FORMATION_JAX_NUM_PROCESSES=2 FORMATION_JAX_PROCESS_ID=1 formation-jax montecarlo ...

or under SLURM (`srun` sets SLURM_NTASKS, SLURM_PROCID, the node list) with
FORMATION_JAX_DISTRIBUTED=slurm, which lets jax.distributed.initialize() read
the cluster from SLURM's variables.

A lost process. Once the processes have met in the study folder (`attach`, a
collective of JAX's public multi-host API), each one writes a heartbeat file into
`DIR/.processes/<run>/` every few seconds, and a watchdog thread in each process
checks the others' heartbeats. A process that gives no sign of life for
FORMATION_JAX_PROCESS_TIMEOUT seconds (default 120) -- killed, crashed, its machine
gone -- ends every other process with one sentence on stderr and exit code 1; the
finished chunks stay on disk, so rerunning the same command finishes the study.
JAX's own coordination service is given twice that time, so that this sentence,
not its abort, is what a user sees. Barriers are files in the same folder.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

EXIT_PROCESS_LOST = 1
DEFAULT_TIMEOUT_S = 120.0


class ProcessLost(RuntimeError):
    """Another process of a multi-process study ended or went silent."""


def process_timeout() -> float:
    """FORMATION_JAX_PROCESS_TIMEOUT [s]: how long a silent process is waited for."""
    from ..config import ConfigError

    text = os.environ.get("FORMATION_JAX_PROCESS_TIMEOUT", "")
    if not text:
        return DEFAULT_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 2.0 or value == float("inf"):
        raise ConfigError(f"FORMATION_JAX_PROCESS_TIMEOUT={text!r} must be a number of seconds >= 2")
    return value


@dataclass
class _Session:
    """The processes' shared folder of one run: heartbeats, barriers, who has left."""

    folder: Path
    index: int
    count: int
    timeout_s: float
    started: float = field(default_factory=time.time)
    stopped: threading.Event = field(default_factory=threading.Event)

    def _file(self, name: str) -> Path:
        return self.folder / name

    def beat(self) -> None:
        self._file(f"p{self.index}.alive").touch()

    def silent_for(self, j: int, now: float) -> float:
        """Seconds since process j's last heartbeat (since this session began if it never beat)."""
        try:
            last = self._file(f"p{j}.alive").stat().st_mtime
        except FileNotFoundError:
            last = self.started
        return now - max(last, self.started - self.timeout_s)

    def lost(self) -> int | None:
        """A process that has not left and has been silent too long, if any."""
        now = time.time()
        for j in range(self.count):
            if j != self.index and not self._file(f"p{j}.left").exists() and self.silent_for(j, now) > self.timeout_s:
                return j
        return None

    def watch(self) -> None:
        period = max(0.5, self.timeout_s / 10)
        while not self.stopped.wait(period):
            self.beat()
            j = self.lost()
            if j is not None:
                print(
                    f"formation-jax: error: process {j + 1} of {self.count} has given no sign of life for "
                    f"{self.timeout_s:g} s (killed, crashed or its machine lost); stopping process {self.index + 1} "
                    f"too. The finished chunks are kept in {self.folder.parent.parent}: run the same command again "
                    "(every process) to finish the study.",
                    file=sys.stderr, flush=True,
                )
                os._exit(EXIT_PROCESS_LOST)

    def leave(self) -> None:
        """At exit: say so; the other processes wait for process 0, which writes the outputs
        (JAX's shutdown would otherwise wait for it, with a timeout of its own)."""
        try:
            self._file(f"p{self.index}.left").touch()
        except OSError:
            pass
        while self.index != 0 and not self._file("p0.left").exists():
            time.sleep(0.2)  # a lost process 0 ends this one through the watchdog
        self.stopped.set()

    def barrier(self, name: str) -> None:
        self._file(f"{name}.p{self.index}").touch()
        while True:
            missing = [j for j in range(self.count) if not self._file(f"{name}.p{j}").exists()]
            if not missing:
                return
            gone = [j + 1 for j in missing if self._file(f"p{j}.left").exists()]
            if gone:
                raise ProcessLost(
                    f"process {gone[0]} of {self.count} ended before finishing its chunks (see its error); "
                    f"the finished chunks are kept in {self.folder.parent.parent}: run the same command again "
                    "(every process) to finish the study"
                )
            time.sleep(0.1)  # a silent process ends this one through the watchdog


@dataclass(frozen=True)
class Processes:
    index: int = 0
    count: int = 1
    _session: list = field(default_factory=list, compare=False, repr=False)

    def attach(self, study_dir) -> None:
        """Meet the other processes in `study_dir` (every process calls this once, after
        process 0 has created the folder): start heartbeats and the watchdog."""
        if self.count <= 1 or self._session:
            return
        import numpy as np
        from jax.experimental import multihost_utils

        token = np.int64(np.random.SeedSequence().entropy % (2**62)) if self.index == 0 else np.int64(0)
        run = int(multihost_utils.broadcast_one_to_all(token))  # a collective: every process is here
        root = Path(study_dir) / ".processes"
        s = _Session(root / f"run-{run:x}", self.index, self.count, process_timeout())
        s.folder.mkdir(parents=True, exist_ok=True)
        s.beat()
        if self.index == 0:  # folders of earlier runs
            for old in root.iterdir():
                if old.name != s.folder.name:
                    shutil.rmtree(old, ignore_errors=True)
        threading.Thread(target=s.watch, name="formation-jax-watchdog", daemon=True).start()
        atexit.register(s.leave)  # runs before jax.distributed's own shutdown (registered earlier)
        self._session.append(s)

    def barrier(self, name: str) -> None:
        """Wait until every process has reached `name`; a lost process ends this one."""
        if self.count > 1:
            if not self._session:
                raise RuntimeError("Processes.barrier before attach(study_dir)")
            self._session[0].barrier(name)


_STATE: Processes | None = None


def init_from_env() -> Processes:
    """Initialize jax.distributed from the environment (once per process); one process if unset."""
    global _STATE
    if _STATE is not None:
        return _STATE
    import jax

    beats = int(2 * process_timeout()) + 10  # JAX's own detection comes after the watchdog's sentence
    if os.environ.get("FORMATION_JAX_DISTRIBUTED", "").lower() == "slurm":
        jax.distributed.initialize(heartbeat_timeout_seconds=beats)
        _STATE = Processes(jax.process_index(), jax.process_count())
        return _STATE
    n = int(os.environ.get("FORMATION_JAX_NUM_PROCESSES", "1"))
    if n <= 1:
        _STATE = Processes()
        return _STATE
    addr = os.environ.get("FORMATION_JAX_COORDINATOR")
    pid = os.environ.get("FORMATION_JAX_PROCESS_ID")
    if not addr or pid is None:
        from ..config import ConfigError

        raise ConfigError(
            "FORMATION_JAX_NUM_PROCESSES > 1 needs FORMATION_JAX_COORDINATOR=host:port and FORMATION_JAX_PROCESS_ID"
        )
    jax.distributed.initialize(coordinator_address=addr, num_processes=n, process_id=int(pid),
                               initialization_timeout=int(os.environ.get("FORMATION_JAX_TIMEOUT", "300")),
                               heartbeat_timeout_seconds=beats)
    _STATE = Processes(jax.process_index(), jax.process_count())
    return _STATE
