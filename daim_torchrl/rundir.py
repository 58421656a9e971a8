"""Run directories: one per run, named so that seeds and variants never collide, and never overwritten.

A run lives in ``<out_dir>/<name>/seed<seed>/``. A new run refuses a directory that already holds another
run's files; ``resume=`` continues a run in its own directory after checking that it is the same recipe, the
same problem and the same config. While a process runs it, :class:`RunLock` holds the directory's path, so a
second process (a second ``compare.py`` on the same batch, a ``resume=`` typed twice) is refused instead of
writing the same files.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

CONFIG_NAME = "config.json"
#: The checkpoint file of a run directory (``save_checkpoint`` writes it).
CHECKPOINT_NAME = "checkpoint.pt"


class RunError(RuntimeError):
    """A run that cannot start or resume as asked; ``str(err)`` is one line, printed instead of a traceback."""


class RunBusy(RunError):
    """The run directory's :class:`RunLock` is held by another live process (``pid``: as it wrote it)."""

    def __init__(self, run_dir: Path, pid: str) -> None:
        super().__init__(f"{run_dir} is in use by another process (pid {pid}); wait for it to end, or stop it "
                         "(Ctrl-C or kill: it checkpoints first)")
        self.pid = pid


def lock_path(run_dir: str | Path) -> Path:
    """``<parent>/.<name>.lock``: the lock file of run directory ``run_dir`` (made absolute, so that ``.`` and
    ``a/../a`` name one lock), beside it, so that moving the directory aside leaves the lock on its path."""
    run_dir = Path(run_dir).resolve()
    return run_dir.with_name(f".{run_dir.name}.lock")


def _flock(fh, operation: int) -> bool:
    """``fcntl.flock(fh, operation | LOCK_NB)``: True when taken, False when another process holds it. A
    filesystem without flock (some network filesystems) warns once and counts as taken: nothing is locked."""
    import fcntl

    try:
        fcntl.flock(fh, operation | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False
    except OSError as err:
        global _said_no_flock
        if not _said_no_flock:
            _said_no_flock = True
            warnings.warn(f"run directories are not locked: this filesystem refuses flock ({err.strerror or err})",
                          stacklevel=3)
        return True


_said_no_flock = False


class RunLock:
    """An exclusive lock on a run directory's path, held by the one process that runs it.

    ``fcntl.flock`` on :func:`lock_path` (the file holds the holder's pid); the operating system releases it when
    the holder ends, however it ends, so a crashed run leaves no stale lock. Where ``fcntl`` is missing (Windows)
    or the filesystem refuses flock, nothing is locked. Use as a context manager; re-entering in the holding
    process is refused like any other.

    Args:
        run_dir: the run directory (it need not exist yet; its parent is created).
        wait: seconds to keep trying before giving up (another process's :func:`lock_holder` probe holds a shared
            lock for an instant).

    Raises:
        RunBusy: (on entry) another process holds the path; the message names its pid.
        RunError: (on entry) the parent directory cannot be written.
    """

    def __init__(self, run_dir: str | Path, *, wait: float = 1.0) -> None:
        self.run_dir = Path(run_dir)
        self.wait = float(wait)
        self._file = None

    def __enter__(self) -> RunLock:
        try:
            import fcntl
        except ImportError:  # Windows: no flock
            return self
        path = lock_path(self.run_dir)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fh = path.open("a+")
        except OSError as err:
            raise RunError(f"out_dir: cannot write to {path.parent} ({err.strerror or err})") from err
        try:
            deadline = time.monotonic() + self.wait
            while not _flock(fh, fcntl.LOCK_EX):
                if time.monotonic() >= deadline:
                    fh.seek(0)
                    raise RunBusy(self.run_dir, fh.read().strip() or "unknown")
                time.sleep(0.02)
            fh.seek(0)
            fh.truncate()
            fh.write(f"{os.getpid()}\n")
            fh.flush()
        except BaseException:
            fh.close()
            raise
        self._file = fh
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            self._file.close()  # closing the file releases the flock
            self._file = None


def lock_holder(run_dir: str | Path) -> str | None:
    """The pid (as written) of the live process holding ``run_dir``'s :class:`RunLock`, or None when none does.

    The probe opens the lock file read-only and takes a shared lock for an instant (a holder's :class:`RunLock`
    waits that out); it writes nothing and creates nothing.
    """
    try:
        import fcntl
    except ImportError:
        return None
    try:
        fh = lock_path(run_dir).open("r")
    except OSError:  # never locked (a holder creates the file first), or unreadable
        return None
    with fh:
        if _flock(fh, fcntl.LOCK_SH):
            return None  # closing the file releases the shared lock
        return fh.read().strip() or "unknown"


def run_directory(out_dir: str | Path, name: str, seed: int) -> Path:
    """``<out_dir>/<name>/seed<seed>``: seeds of one experiment sit side by side under its name."""
    return Path(out_dir) / name / f"seed{seed}"


def check_writable(directory: Path) -> None:
    """Create ``directory`` and prove it takes a file, or raise :class:`RunError` naming it."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".write-test-"):
            pass
    except OSError as err:
        raise RunError(f"out_dir: cannot write to {directory} ({err.strerror or err})") from err


def claim_new(run_dir: Path) -> None:
    """A new run may only start in a missing or empty directory: another run's files are never touched."""
    if run_dir.is_dir():
        held = sorted(p.name for p in run_dir.iterdir())
        if held:
            shown = ", ".join(held[:4]) + (", ..." if len(held) > 4 else "")
            raise RunError(
                f"{run_dir} already holds a run ({shown}): continue it with resume={run_dir} (or resume=auto), "
                "or start a new one with another name= or seed= or out_dir="
            )
    elif run_dir.exists():
        raise RunError(f"{run_dir} exists and is not a directory")


def resolve_resume(resume: str, default_dir: Path) -> Path | None:
    """The run directory to continue: ``resume`` as a run directory or a checkpoint file; ``"auto"``: the
    run's own directory if it holds a checkpoint, else None (start afresh)."""
    if resume == "auto":
        return default_dir if (default_dir / CHECKPOINT_NAME).is_file() else None
    path = Path(resume)
    run_dir = path.parent if path.is_file() else path
    if not run_dir.is_dir():
        raise RunError(f"resume: no run directory at {path}")
    if not (run_dir / CHECKPOINT_NAME).is_file():
        raise RunError(f"resume: {run_dir} holds no {CHECKPOINT_NAME} (the run stopped before its first checkpoint)")
    return run_dir


def check_same_run(run_dir: Path, saved: dict[str, Any], defaults: dict[str, Any] | None = None) -> None:
    """Refuse to resume ``run_dir`` with another recipe, problem or config; name what differs.

    ``defaults``: the algorithm config's defaults (``to_dict(config_cls())``). A field the saved config lacks (added
    to the library after the run) does not count as a difference when its value now is its default: a new option
    defaults to the behaviour the library had without it."""
    config_file = run_dir / CONFIG_NAME
    if not config_file.is_file():
        raise RunError(f"resume: {run_dir} has no {CONFIG_NAME}; it is not a daim-torchrl run directory")
    before = json.loads(config_file.read_text())
    if before.get("algorithm") != saved["algorithm"]:
        raise RunError(
            f"resume: {run_dir} is a {before.get('algorithm')!r} run, not {saved['algorithm']!r} (another recipe)"
        )
    old_env, new_env = before.get("config", {}).get("env", {}), saved["config"].get("env", {})
    if old_env.get("name") != new_env.get("name"):
        raise RunError(f"resume: {run_dir} ran {old_env.get('name')!r}, not {new_env.get('name')!r} (another problem)")
    diff = _diff(before.get("config", {}), saved["config"], "", defaults or {})
    if diff:
        raise RunError(f"resume: the config differs from the saved run's at {'; '.join(diff)}")


def write_config(run_dir: Path, saved: dict[str, Any]) -> None:
    """Write ``config.json`` atomically."""
    tmp = run_dir / f".{CONFIG_NAME}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(saved, indent=2))
    os.replace(tmp, run_dir / CONFIG_NAME)


def _diff(a: dict, b: dict, prefix: str, defaults: dict) -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb, vd = a.get(key), b.get(key), defaults.get(key) if isinstance(defaults, dict) else None
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _diff(va, vb, f"{prefix}{key}.", vd if isinstance(vd, dict) else {})
        elif key not in a and isinstance(defaults, dict) and key in defaults and vb == vd:
            continue  # a field added after the run, at its default
        elif va != vb:
            out.append(f"{prefix}{key} (saved {va!r}, now {vb!r})")
    return out


__all__ = ["CONFIG_NAME", "RunBusy", "RunError", "RunLock", "check_same_run", "check_writable", "claim_new",
           "lock_holder", "lock_path", "resolve_resume", "run_directory", "write_config"]
