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
from pathlib import Path
from typing import Any

CONFIG_NAME = "config.json"
#: The checkpoint file of a run directory (``save_checkpoint`` writes it).
CHECKPOINT_NAME = "checkpoint.pt"


class RunError(RuntimeError):
    """A run that cannot start or resume as asked; ``str(err)`` is one line, printed instead of a traceback."""


def lock_path(run_dir: Path) -> Path:
    """``<parent>/.<name>.lock``: the lock file of run directory ``run_dir``, beside it (so that moving the
    directory aside leaves the lock on its path)."""
    run_dir = Path(run_dir)
    return run_dir.with_name(f".{run_dir.name}.lock")


class RunLock:
    """An exclusive lock on a run directory's path, held by the one process that runs it.

    ``fcntl.flock`` on :func:`lock_path` (the file holds the holder's pid); the operating system releases it when
    the holder ends, however it ends, so a crashed run leaves no stale lock. Where ``fcntl`` is missing (Windows)
    nothing is locked. Use as a context manager; re-entering in the holding process is refused like any other.

    Args:
        run_dir: the run directory (it need not exist yet; its parent is created).
        wait: seconds to keep trying before giving up (another process's :func:`lock_holder` probe holds the
            lock for an instant).

    Raises:
        RunError: (on entry) another process holds the path, naming its pid; or the parent cannot be written.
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
        deadline = time.monotonic() + self.wait
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError:
                if time.monotonic() >= deadline:
                    fh.seek(0)
                    holder = fh.read().strip() or "unknown"
                    fh.close()
                    raise RunError(f"{self.run_dir} is in use by another process (pid {holder}); wait for it to end, "
                                   "or stop it (Ctrl-C or kill: it checkpoints first)") from None
                time.sleep(0.02)
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        self._file = fh
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            self._file.close()  # closing the file releases the flock
            self._file = None


def lock_holder(run_dir: str | Path) -> str | None:
    """The pid (as written) of the live process holding ``run_dir``'s :class:`RunLock`, or None when none does
    (the probe takes the lock for an instant; a holder's :class:`RunLock` waits that out)."""
    if not lock_path(Path(run_dir)).is_file():  # never locked (a holder writes the file first)
        return None
    try:
        with RunLock(run_dir, wait=0.0):
            return None
    except RunError:
        text = lock_path(Path(run_dir)).read_text().strip()
        return text or "unknown"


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


__all__ = ["CONFIG_NAME", "RunError", "check_same_run", "check_writable", "claim_new", "resolve_resume",
           "run_directory", "write_config"]
