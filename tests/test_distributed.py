"""Multi-process studies: a lost process ends the others with one sentence, within the
configured timeout (FORMATION_JAX_PROCESS_TIMEOUT), and leaves the finished chunks."""

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from formation_jax.config import ConfigError, dump_toml, load_config
from formation_jax.experiments.distributed import Processes, _Session, process_timeout

ROOT = Path(__file__).resolve().parent.parent


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def small_study(path):
    cfg, _ = load_config(ROOT / "configs" / "design1_case1.toml")
    cfg["simulation"].update(t_final=10.0, dt_save=2.0, rtol=1e-6, atol=1e-6)
    cfg["formation"].pop("steps")
    cfg["speed"].pop("steps")
    cfg["montecarlo"] = {"seed": 3, "width": 2, "chunk": 1, "worst": 0,
                         "vary": [{"path": "gains.potential.a", "dist": "uniform", "low": 1000.0, "high": 6000.0}]}
    path.write_text(dump_toml(cfg))
    return path


@pytest.mark.slow
def test_a_killed_process_ends_the_other_with_one_sentence(tmp_path):
    import os

    cfg = small_study(tmp_path / "study.toml")
    out = tmp_path / "out"
    port, timeout = free_port(), 5
    procs = []
    for pid in (0, 1):
        env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", FORMATION_JAX_COORDINATOR=f"127.0.0.1:{port}",
                   FORMATION_JAX_NUM_PROCESSES="2", FORMATION_JAX_PROCESS_ID=str(pid),
                   FORMATION_JAX_PROCESS_TIMEOUT=str(timeout))
        if pid == 1:
            env["FORMATION_JAX_KILL_AFTER_CHUNKS"] = "1"  # SIGKILL after its first chunk
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "formation_jax.cli", "montecarlo", str(cfg), "--n", "10", "--out", str(out),
             "--no-report", "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    _, err1 = procs[1].communicate(timeout=600)
    killed_at = time.monotonic()
    assert procs[1].returncode == -9, err1[-2000:]
    _, err0 = procs[0].communicate(timeout=600)
    waited = time.monotonic() - killed_at
    assert procs[0].returncode == 1, err0[-3000:]
    assert "process 2 of 2 has given no sign of life for 5 s" in err0
    assert "run the same command again" in err0
    # the watchdog's sentence came before JAX's own detection (given 2 * timeout + 10 s), with no abort trace
    assert "Check failure stack trace" not in err0 and waited < 2 * timeout + 10 + 30
    chunks = sorted(p.name for p in (out / "chunks").glob("chunk-*.npz"))
    assert "chunk-000001.npz" in chunks and "chunk-000000.npz" in chunks  # each process's finished work is kept
    assert not (out / "scenarios.csv").exists()


def test_a_silent_process_is_lost_after_the_timeout_and_a_left_one_is_not(tmp_path):
    s = _Session(tmp_path, index=0, count=3, timeout_s=10.0)
    s.beat()
    (tmp_path / "p1.alive").touch()
    assert s.lost() is None
    now = time.time()
    os_times = (now - 11.0, now - 11.0)
    import os

    os.utime(tmp_path / "p1.alive", os_times)
    (tmp_path / "p2.alive").touch()
    assert s.lost() == 1
    (tmp_path / "p1.left").touch()  # ended normally: no longer awaited
    assert s.lost() is None


def test_a_barrier_that_a_process_left_raises(tmp_path):
    from formation_jax.experiments.distributed import ProcessLost

    s = _Session(tmp_path, index=0, count=2, timeout_s=10.0)
    (tmp_path / "p1.left").touch()
    with pytest.raises(ProcessLost, match="process 2 of 2 ended before finishing its chunks"):
        s.barrier("chunks")


def test_one_process_needs_no_session_and_the_timeout_is_checked(monkeypatch):
    Processes().barrier("x")  # nothing to wait for
    monkeypatch.setenv("FORMATION_JAX_PROCESS_TIMEOUT", "-1")
    with pytest.raises(ConfigError, match="FORMATION_JAX_PROCESS_TIMEOUT='-1' must be a number of seconds >= 2"):
        process_timeout()
    monkeypatch.setenv("FORMATION_JAX_PROCESS_TIMEOUT", "30")
    assert process_timeout() == 30.0
