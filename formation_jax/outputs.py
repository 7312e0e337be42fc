"""Where every command writes: the output rule, in one place.

A command writes a folder only if it is new (or empty), or a folder this same command
wrote before, recognizable by its marker file `.formation-jax` (JSON: the command and
the package version). Anything else is refused with one sentence naming what is there
and the option `--overwrite`; a file is never replaced by a folder (not even with
`--overwrite`). A file output (`stiffness --json`, `animate --out`) replaces an existing
file only if this command wrote it (its signature "formation-jax COMMAND" is in the
file) or with `--overwrite`; a folder is never replaced by a file.

Folders are written whole: into a temporary folder beside the target, renamed at the
end (see `write_folder`); files likewise (temporary file beside, `os.replace`). Both
get the modes a plain `mkdir`/`open` would give under the user's umask (mkdtemp and
mkstemp alone make 0700 and 0600).

Studies (montecarlo, sweep) fill their folder chunk by chunk: `open_folder` applies
the same rule and writes the marker first.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from .config import ConfigError

MARKER = ".formation-jax"


def version() -> str:
    from . import __version__

    return __version__


def signature(command: str) -> str:
    """The text a file written by `command` carries (see `is_own_file`)."""
    return f"formation-jax {command} {version()}"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def honour_umask(path, folder: bool) -> None:
    """Give `path` the mode mkdir (0777) or open (0666) would under the umask."""
    os.chmod(path, (0o777 if folder else 0o666) & ~_umask())


def marker_command(path) -> str | None:
    """The command that wrote folder `path` (from its marker), or None."""
    m = Path(path) / MARKER
    if not m.is_file():
        return None
    try:
        return str(json.loads(m.read_text()).get("command"))
    except (ValueError, AttributeError):
        return None


def write_marker(folder, command: str) -> None:
    (Path(folder) / MARKER).write_text(json.dumps({"command": command, "version": version()}) + "\n")


def _listing(path: Path) -> str:
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir())
    shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
    return f"{len(names)} {'entry' if len(names) == 1 else 'entries'} ({shown})"


def check_folder(path, command: str, overwrite: bool = False, option: str = "--out") -> bool:
    """Raise ConfigError unless `command` may write the folder `path`; returns True
    when something is there that will be replaced."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{option} {p} is a file; give a folder path (a file is never replaced by a folder)")
    if not p.exists() or not any(p.iterdir()):
        return False
    if overwrite:
        return True
    owner = marker_command(p)
    if owner == command:
        return True
    if owner is not None:
        what = f"is a folder written by formation-jax {owner}"
    else:
        what = f"holds {_listing(p)} not written by formation-jax {command}"
    raise ConfigError(f"{option} {p} {what}; give a new folder or pass --overwrite to replace it")


def _parent(p: Path) -> Path:
    parent = p.parent if str(p.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    return parent


def _discard(path: Path, parent: Path) -> None:
    """Move `path` out of the way (one rename) and delete it."""
    old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=parent))
    os.rename(path, old / "x")
    shutil.rmtree(old, ignore_errors=True)


def write_folder(outdir, fill, command: str, overwrite: bool = False) -> Path:
    """Make the folder `outdir` for `command` atomically: the rule is checked first
    (`check_folder`), then `fill(tmp)` writes everything into a temporary folder beside
    it, which gets the marker and is renamed to `outdir` at the end (replacing the old
    one). If `fill` raises, nothing is left on disk."""
    outdir = Path(outdir)
    check_folder(outdir, command, overwrite)
    parent = _parent(outdir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.tmp-", dir=parent))
    try:
        honour_umask(tmp, folder=True)
        fill(tmp)
        write_marker(tmp, command)
        if outdir.exists():
            check_folder(outdir, command, overwrite)  # still ours after fill (which may have taken minutes)
            old = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.old-", dir=parent))
            os.rename(outdir, old / "x")
            os.rename(tmp, outdir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, outdir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return outdir


def open_folder(path, command: str, overwrite: bool = False) -> Path:
    """A folder that `command` fills piece by piece (a study's chunks): check the rule,
    discard what is there if `overwrite` (else this command's own folder is kept, to be
    resumed), create it with its marker. Returns the path."""
    p = Path(path)
    if check_folder(p, command, overwrite) and overwrite:
        _discard(p, _parent(p))
    if not p.exists():
        _parent(p)
        p.mkdir()
    if marker_command(p) != command:
        write_marker(p, command)
    return p


def is_own_file(path, command: str) -> bool:
    """Whether the file `path` carries the signature of `command` (any version)."""
    return f"formation-jax {command} ".encode() in Path(path).read_bytes()


def check_file(path, command: str, overwrite: bool = False, option: str = "--out") -> None:
    """Raise ConfigError unless `command` may write the file `path`."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option} {p} is a folder; give a file name (a folder is never replaced by a file)")
    if not p.parent.is_dir():
        raise ConfigError(f"{option} {p}: folder {p.parent} does not exist; create it first")
    if p.exists() and not overwrite and not is_own_file(p, command):
        raise ConfigError(
            f"{option} {p} is a file not written by formation-jax {command}; give a new file name or pass --overwrite to replace it"
        )


def write_file(path, write, command: str | None = None, overwrite: bool = False, option: str = "--out") -> Path:
    """Write the file `path` atomically: `write(tmp)` writes a temporary file beside it,
    which gets the umask's mode and replaces `path`. With `command`, the rule of
    `check_file` is applied first (the caller puts `signature(command)` into the file)."""
    path = Path(path)
    if command is not None:
        check_file(path, command, overwrite, option)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix, dir=_parent(path))
    os.close(fd)
    try:
        write(Path(tmp))
        honour_umask(tmp, folder=False)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _write_bytes(data: bytes):
    def write(tmp: Path):
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())

    return write


def atomic_write_bytes(path, data: bytes) -> None:
    """Write `data` to `path` whole (temporary file beside, fsync, rename)."""
    write_file(path, _write_bytes(data))


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode())
