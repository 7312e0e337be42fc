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
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Processes:
    index: int = 0
    count: int = 1

    def barrier(self, name: str, timeout_s: float = 24 * 3600.0) -> None:
        if self.count > 1:
            from jax._src import distributed

            distributed.global_state.client.wait_at_barrier(name, int(timeout_s * 1000))


_STATE: Processes | None = None


def init_from_env() -> Processes:
    """Initialize jax.distributed from the environment (once per process); one process if unset."""
    global _STATE
    if _STATE is not None:
        return _STATE
    import jax

    if os.environ.get("FORMATION_JAX_DISTRIBUTED", "").lower() == "slurm":
        jax.distributed.initialize()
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
                               initialization_timeout=int(os.environ.get("FORMATION_JAX_TIMEOUT", "300")))
    _STATE = Processes(jax.process_index(), jax.process_count())
    return _STATE


def wait_for(predicate, timeout_s: float, poll_s: float = 0.2) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()
