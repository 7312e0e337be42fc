"""A study's folder: its identity, its chunks (each written atomically), the merge.

    DIR/study.json              identity: hash of the merged config + seed + n + width (+ grid),
                                and the chunk size of the first run (kept on reruns)
    DIR/chunks/chunk-000012.npz one finished chunk: the table rows of its scenarios

A rerun of the same command finds the finished chunks and computes only the
missing ones; a folder made by another study (other config, seed, n, width) is
refused with one sentence, as is a folder another command wrote or one without the
marker (formation_jax.outputs). Chunk files appear by rename (temp file + os.replace),
so a kill -9 leaves either the whole chunk or nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..outputs import atomic_write_bytes, atomic_write_text, open_folder  # noqa: F401 (re-exported)

_CHUNK = re.compile(r"^chunk-(\d{6,})\.npz$")


def identity_hash(identity: dict) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()


class StudyDir:
    def __init__(self, path, identity: dict, chunk: int, kind: str = "study", command: str = "montecarlo",
                 overwrite: bool = False):
        self.path = Path(path)
        self.command = command
        self.overwrite = overwrite
        self.identity = identity
        self.identity_hash = identity_hash(identity)
        self.kind = kind
        self.chunk = int(chunk)
        self._written = 0  # chunks this process wrote (FORMATION_JAX_KILL_AFTER_CHUNKS counts them)

    @property
    def chunks_dir(self) -> Path:
        return self.path / "chunks"

    def open(self, processes) -> "StudyDir":
        """Create the folder (process 0) or check that it belongs to this study; adopt the
        chunk size of the run that created it. The folder follows the output rule
        (outputs.open_folder): new, empty, or this command's (its marker); --overwrite
        discards what is there and starts afresh."""
        meta = self.path / "study.json"
        if processes.index == 0:
            open_folder(self.path, self.command, self.overwrite)
            self._check_existing(meta)
            if not meta.exists():
                self.chunks_dir.mkdir(parents=True, exist_ok=True)
                doc = {"kind": self.kind, "identity_hash": self.identity_hash, "chunk": self.chunk, "identity": self.identity}
                atomic_write_text(meta, json.dumps(doc, indent=1, default=str) + "\n")
        processes.attach(self.path)  # meets the other processes: heartbeats, watchdog, barriers
        if processes.index != 0:
            self._check_existing(meta)
        doc = json.loads(meta.read_text())
        self.chunk = int(doc["chunk"])
        return self

    def _check_existing(self, meta: Path) -> None:
        if meta.exists():
            doc = json.loads(meta.read_text())
            if doc.get("identity_hash") != self.identity_hash:
                raise ConfigError(
                    f"{self.path} holds a {doc.get('kind', 'study')} made from another config, seed, n or width; "
                    "use a new --out folder or pass --overwrite to replace it"
                )

    def chunk_path(self, c: int) -> Path:
        return self.chunks_dir / f"chunk-{c:06d}.npz"

    def done_chunks(self) -> set[int]:
        if not self.chunks_dir.is_dir():
            return set()
        return {int(m.group(1)) for f in os.listdir(self.chunks_dir) if (m := _CHUNK.match(f))}

    def write_chunk(self, c: int, table: dict) -> None:
        import io

        buf = io.BytesIO()
        np.savez(buf, **table)
        atomic_write_bytes(self.chunk_path(c), buf.getvalue())
        self._written += 1
        kill_after = os.environ.get("FORMATION_JAX_KILL_AFTER_CHUNKS")  # fault injection for the resume test
        if kill_after and self._written >= int(kill_after):
            import signal

            os.kill(os.getpid(), signal.SIGKILL)

    def load_table(self, n: int) -> dict:
        from .runner import concat_tables

        C = self.chunk
        n_chunks = (n + C - 1) // C
        missing = [c for c in range(n_chunks) if not self.chunk_path(c).exists()]
        if missing:
            raise RuntimeError(f"{self.path}: chunks {missing[:5]} are missing after every process finished")
        tabs = []
        for c in range(n_chunks):
            with np.load(self.chunk_path(c), allow_pickle=False) as z:
                tabs.append({k: z[k] for k in z.files})
        out = concat_tables(tabs)
        if not np.array_equal(out["index"], np.arange(n)):
            raise RuntimeError(f"{self.path}: the chunks do not hold scenarios 0..{n - 1} exactly once")
        return out
