"""Running a plan: run states from each run directory, one process per run, ``jobs=`` at a time, resumable."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from daim_torchrl.compare.plan import Plan, RunSpec
from daim_torchrl.logging import METRICS_CSV, read_metrics
from daim_torchrl.rundir import CHECKPOINT_NAME, RunBusy, RunLock

_START = re.compile(r"\d\d:\d\d:\d\d (new run in |resumed )")
_FINISH = re.compile(
    r"\d\d:\d\d:\d\d (?:finished \((?P<reason>\w+)\)|max_frames=[\d,]+ reached inside an iteration: stopped)"
    r" at iteration \d+, generation \d+, (?P<frames>[\d,]+) frames"
)


def run_state(run_dir: Path, budget: int, stop_phi: float | None = None) -> tuple[str, int | None]:
    """``("finished" | "resume" | "new" | "stale", frames)`` of a run directory for budget ``budget``.

    finished: log.txt's last status line is the end of a run at >= ``budget`` frames, or (when the run is given
    ``stop_phi``) a run that reached ``stop_phi``, with a checkpoint;
    resume: a checkpoint to continue; new: nothing there; stale: files but no checkpoint (a run that failed
    before its first checkpoint). ``frames``: the frames of the last end-of-run line (None: none).
    """
    if not run_dir.is_dir() or not any(run_dir.iterdir()):
        return "new", None
    if not (run_dir / CHECKPOINT_NAME).is_file():
        return "stale", None
    ended: int | None = None
    solved = False
    log = run_dir / "log.txt"
    for line in log.read_text(errors="replace").splitlines() if log.is_file() else []:
        if _START.search(line):
            ended, solved = None, False
        elif match := _FINISH.search(line):
            ended = int(match["frames"].replace(",", ""))
            solved = match["reason"] in ("stop_phi", "stop_eval_phi")
    done = ended is not None and (ended >= budget or (solved and stop_phi is not None))
    return ("finished" if done else "resume"), ended


def stop_at(spec: RunSpec) -> float | None:
    """The phi at which the run may end before its budget (``stop_solved``: ``stop_eval_phi``, else
    ``stop_phi``), or None."""
    return spec.config.get("stop_eval_phi") or spec.config.get("stop_phi")


def _move_aside(run_dir: Path) -> Path:
    n = 1
    while (target := run_dir.with_name(f"{run_dir.name}.failed{n}")).exists():
        n += 1
    shutil.move(str(run_dir), str(target))
    return target


@dataclass
class Outcome:
    """How one run process ended: ``status`` is finished, crashed, interrupted, busy (another process holds
    its :class:`~daim_torchrl.rundir.RunLock`) or not run."""

    spec: RunSpec
    status: str
    returncode: int | None = None
    seconds: float = 0.0
    detail: str = ""


#: A run process's exit code when another process holds its run directory (:class:`~daim_torchrl.rundir.RunBusy`).
BUSY_EXIT = 75
#: A run's process: ``python -c _ENTRY '<json: algorithm, config, imports>'``.
_ENTRY = "import sys; from daim_torchrl.compare import run_one; sys.exit(run_one(sys.argv[1]))"


class _Runner:
    """Starts run processes (each in its own session, so a Ctrl-C reaches them once, forwarded from here).

    ``launch(cmd, env, log_path, runner) -> returncode`` runs one command to its end: here by default
    (:meth:`local`), or as a Ray task (``daim_torchrl.compare.ray_backend``)."""

    def __init__(self, imports: Sequence[str], launch=None) -> None:
        self.imports = list(imports)
        self.lock = threading.Lock()
        self.live: set = set()
        self.stopping = False
        self.launch = launch or _Runner.local
        #: Called on every live handle by :meth:`interrupt` (a Popen: SIGINT).
        self.stop_one = lambda proc: proc.poll() is None and proc.send_signal(signal.SIGINT)

    def local(self, cmd: list[str], env: dict, log_path: Path) -> int | None:
        """Run ``cmd`` here, output appended to ``log_path``; None when the runner was stopped first."""
        with log_path.open("a") as fh:
            with self.lock:
                if self.stopping:
                    return None
                proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)
                self.live.add(proc)
            try:
                return proc.wait()
            finally:
                with self.lock:
                    self.live.discard(proc)

    def run(self, spec: RunSpec, budget: int) -> Outcome:
        if self.stopping:
            return Outcome(spec, "not run")
        try:  # the check and the move aside under the run's lock: a run another process holds is left alone
            with RunLock(spec.run_dir, wait=0.0):
                if run_state(spec.run_dir, budget)[0] == "stale":
                    moved = _move_aside(spec.run_dir)
                    note = f"moved {spec.run_dir} (no checkpoint) aside to {moved.name}"
                else:
                    note = ""
        except RunBusy as err:
            return Outcome(spec, "busy", detail=f"another process (pid {err.pid}) is running it")
        payload = json.dumps({"algorithm": spec.algorithm, "config": spec.config, "imports": self.imports})
        cmd = [sys.executable, "-c", _ENTRY, payload]
        threads = str(spec.config.get("threads", 1))
        env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
        spec.log_path.parent.mkdir(parents=True, exist_ok=True)
        start = time.monotonic()
        with spec.log_path.open("a") as fh:
            fh.write(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} {spec.title}: {sys.executable} -c {_ENTRY!r} "
                     f"'<{spec.algorithm} config>'{'; ' + note if note else ''}\n")
        rc = self.launch(self, cmd, env, spec.log_path)
        if rc is None:
            return Outcome(spec, "not run")
        seconds = time.monotonic() - start
        state, frames = run_state(spec.run_dir, budget, stop_at(spec))
        if rc == 0 and state == "finished":
            return Outcome(spec, "finished", rc, seconds)
        if rc == BUSY_EXIT:  # the run's own lock was taken meanwhile by another process
            return Outcome(spec, "busy", rc, seconds, "another process took it first: " + " ".join(_tail(spec.log_path, 1)))
        if rc in (128 + signal.SIGINT, 128 + signal.SIGTERM):
            return Outcome(spec, "interrupted", rc, seconds, "stopped at its checkpoint: repeat the command to continue")
        if rc:
            last = next((line.strip() for line in reversed(_tail(spec.log_path, 50)) if line.strip()), "")
            why = f"exit {rc}: {last}" if last else f"exit {rc}"
        else:
            why = f"exit 0 but log.txt ends at {frames} frames, not >= {budget:,}"
        return Outcome(spec, "crashed", rc, seconds, why)

    def interrupt(self) -> None:
        """SIGINT to every live run: the first asks it to checkpoint at its next generation boundary and stop,
        a second one quits it at once."""
        with self.lock:
            self.stopping = True
            for proc in self.live:
                self.stop_one(proc)


def _tail(path: Path, n: int, since: str = "=== ") -> list[str]:
    """The last ``n`` lines of ``path`` after its last line starting with ``since`` (this attempt's)."""
    if not path.is_file():
        return []
    lines = path.read_text(errors="replace").splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(since)]
    lines = lines[starts[-1] + 1:] if starts else lines
    return lines[-n:]


def execute(plan: Plan, todo: list[RunSpec], *, progress: bool = True) -> tuple[list[Outcome], bool]:
    """Run ``todo``, ``jobs`` processes at a time (here, or one Ray task each with ``backend=ray``); one line per
    ended run. Returns (outcomes, interrupted)."""
    runner = _Runner(plan.settings.imports)
    if plan.settings.backend == "ray":
        from daim_torchrl.compare.ray_backend import use_ray

        use_ray(runner)
    budget = plan.settings.frames
    outcomes: list[Outcome] = []
    interrupted = False
    bar = tqdm(total=len(todo), unit="run", desc=plan.settings.name, disable=not progress or not todo, dynamic_ncols=True)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main_thread else None

    def on_term(_signum, _frame):
        raise KeyboardInterrupt

    if main_thread:
        signal.signal(signal.SIGTERM, on_term)
    pool = ThreadPoolExecutor(max_workers=plan.settings.jobs)
    try:
        futures = [pool.submit(runner.run, spec, budget) for spec in todo]
        pending = set(futures)
        while pending:
            try:
                for future in as_completed(pending):
                    pending.discard(future)
                    outcome = future.result()
                    outcomes.append(outcome)
                    bar.update(1)
                    _report(outcome, plan, len(outcomes), len(todo))
            except KeyboardInterrupt:
                if interrupted:  # a second one: the runs quit at once (their last checkpoints stay)
                    runner.interrupt()
                    raise
                interrupted = True
                tqdm.write("interrupted: asking the running runs to checkpoint and stop (repeat the command to "
                           "continue)", file=sys.stderr)
                runner.interrupt()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        bar.close()
        if main_thread:
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)
    return outcomes, interrupted


def _report(outcome: Outcome, plan: Plan, k: int, n: int) -> None:
    spec = outcome.spec
    head = f"[{k}/{n}] {spec.title}"
    if outcome.status == "finished":
        rows = run_rows(spec.run_dir)
        best = max((r["best_phi"] for r in rows), default=float("nan"))
        frames = rows[-1]["frames"] if rows else 0
        tqdm.write(f"{head}: finished, {frames:,} frames, best phi {best:.3f} ({outcome.seconds:.0f} s)")
    elif outcome.status == "crashed":
        lines = [f"{head}: FAILED ({outcome.detail}); last lines of {spec.log_path}:"]
        lines += [f"    {line}" for line in _tail(spec.log_path, 12)]
        log = _tail(spec.run_dir / "log.txt", 2)
        if log:
            lines.append(f"  {spec.run_dir / 'log.txt'}:")
            lines += [f"    {line}" for line in log]
        tqdm.write("\n".join(lines), file=sys.stderr)
    elif outcome.status == "interrupted":
        tqdm.write(f"{head}: interrupted ({outcome.detail})", file=sys.stderr)
    elif outcome.status == "busy":
        tqdm.write(f"{head}: skipped, {outcome.detail}", file=sys.stderr)


def run_rows(run_dir: Path) -> list[dict[str, Any]]:
    """One dict per mainland generation of a run: frames, best_phi, best_phi_so_far, mean_phi (or None).

    The ``generation`` rows of ``metrics.csv`` holding ``mainland/best_phi``; an algorithm whose iteration is
    one generation (CCEA) logs ``iteration`` rows only, and those are taken. ``best_phi_so_far`` is the running
    maximum of ``best_phi`` (what ``mainland/best_phi_so_far`` logs, where a row has it).
    """
    rows = read_metrics(run_dir / METRICS_CSV)
    picked = [r for r in rows if r["kind"] == "generation" and "mainland/best_phi" in r]
    picked = picked or [r for r in rows if r["kind"] == "iteration" and "mainland/best_phi" in r]
    out, best = [], -math.inf
    for r in picked:
        best = max(best, r["mainland/best_phi"])
        out.append({"frames": int(r["frames"]), "best_phi": r["mainland/best_phi"], "best_phi_so_far": best,
                    "mean_phi": r.get("mainland/mean_phi")})
    return out
