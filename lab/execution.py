"""Running the jobs of a grid: one subprocess per job, on a local pool of workers or as Ray tasks.

Each job runs as its own worker process (``python -m lab.worker TASK.json``: the job's task, as data, see
``lab.tasks``) with its own log file, so a crash (or a segfault in a native library) fails that job only. The
scheduler in the driver process starts jobs whose requirements are complete, keeps as many running as there are workers,
reports whole-grid progress (done, running, failed, ETA) and prints the
tail of a failed job's log without stopping the others. The same ``execute_job`` function runs in a local worker
thread and inside a Ray task, so both backends behave the same; on a Ray cluster the output folder must be on a file
system that every node sees.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

from lab.artefacts import store
from lab.campaign import RUNNING_FILE, mark_running, progress, steps_per_second
from lab.code_snapshot import CodeSnapshot, git_state
from lab.grid import CompareError, Job

__all__ = [
    "GridProgress",
    "JobResult",
    "LocalBackend",
    "RayBackend",
    "execute_job",
    "run_jobs",
    "store_artefacts",
    "worker_command",
    "worker_env",
]

LOG_TAIL_LINES = 25
TASK_FILE = "task.json"
"""The job's task as data, written into its directory for its worker process (and for a person reading the run)."""
PROJECT_ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class JobResult:
    """How one job ended. ``status`` is ``done``, ``failed`` or ``skipped`` (a requirement failed)."""

    job_id: str
    status: str
    returncode: int | None
    duration_s: float
    message: str = ""
    log_tail: str = ""


def worker_env(threads: int = 1, code: CodeSnapshot | None = None) -> dict[str, str]:
    """The environment of a job's process: one math thread each, so N workers on N cores do not oversubscribe.

    With a code snapshot, its folder comes first on ``PYTHONPATH`` so the job imports the frozen packages.
    """
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        env[var] = str(threads)
    env["PYTHONUNBUFFERED"] = "1"
    # A Ray worker's working directory is not the project's: make `python -m stsr_train` importable from anywhere.
    roots = [str(code.path)] if code is not None else []
    roots += [str(PROJECT_ROOT), env.get("PYTHONPATH", "")]
    env["PYTHONPATH"] = os.pathsep.join(p for p in roots if p)
    # The progress bar of a run goes to its log file; carriage-return redraws would make that file unreadable.
    env["TQDM_DISABLE"] = "1"
    return env


def worker_command(task_file: Path) -> list[str]:
    """The worker process of one job: this interpreter, ``-m lab.worker`` (from the code snapshot, when there is
    one: it runs in the snapshot's folder) and the task file."""
    return [sys.executable, "-m", "lab.worker", str(task_file)]


def read_log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        text = path.read_text(errors="replace")
    except FileNotFoundError:
        return "(no log was written)"
    return "\n".join(text.splitlines()[-lines:])


def _code_record(code: CodeSnapshot | None) -> dict[str, str]:
    """Which code a job runs: the snapshot's digest and the git commit it was frozen from (or the live tree's)."""
    if code is None:
        return {"code": "working tree", **git_state(PROJECT_ROOT)}
    try:
        info = json.loads((code.path / "SNAPSHOT.json").read_text())
    except (FileNotFoundError, ValueError):
        info = {}
    return {"code": code.digest, **{k: str(info[k]) for k in ("git_commit", "git_dirty") if k in info}}


def _start_campaign_job(job: Job, log: TextIO) -> bool:
    """Before a campaign job runs: ``True`` when its scratch directory already holds a finished run to store.

    A scratch directory without a completion marker belongs to a run cut off mid-way; the campaign trains it again
    from scratch (another machine could not have resumed it either), so the directory is emptied first.
    """
    if job.marker_path.is_file() and all(p.exists() for p in job.outputs):
        return True
    if job.resume_interrupted:
        return False
    if job.directory.exists():
        leftovers = sorted(p.name for p in job.directory.iterdir() if p.name != job.log_path.name)
        for name in leftovers:
            path = job.directory / name
            shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
        if leftovers:
            log.write(f"restarting from scratch: removed what an interrupted attempt left ({', '.join(leftovers)})\n")
    return False


def store_artefacts(job: Job, marker: dict[str, Any]) -> Path:
    """Store a finished job's artefacts in its artefact folder (``lab.artefacts.store``); return the folder.

    A training run's marker also records its env steps and env steps/s (from its final_eval.json), which the ETA and
    ``--finish-by-min`` read.
    """
    if job.artefact_dir is None:
        raise CompareError(f"job {job.job_id!r} is not part of a campaign; it has no artefact folder")
    record = dict(marker)
    if job.kind == "train":
        final = json.loads((job.directory / "final_eval.json").read_text())
        steps = final.get("env_steps")
        duration = record.get("duration_s")
        if isinstance(steps, int) and isinstance(duration, int | float) and duration > 0:
            record["env_steps"] = steps
            record["env_steps_per_s"] = round(steps / duration, 1)
    return store(job.directory, job.artefact_dir, job.kept_files(), record)


def _stored(job: Job, marker: dict[str, Any], duration_s: float) -> JobResult:
    """The job as done once its artefacts are stored; failed, with the reason, when they cannot be."""
    try:
        store_artefacts(job, marker)
    except CompareError as exc:
        return JobResult(job.job_id, "failed", 0, duration_s, f"finished, but its artefacts were not stored: {exc}")
    return JobResult(job.job_id, "done", 0, duration_s)


def execute_job(
    job: Job, threads: int = 1, timeout_s: float | None = None, code: CodeSnapshot | None = None
) -> JobResult:
    """Run one job's command, log to its directory, and write its completion marker if it succeeded.

    With a code snapshot the command runs inside its folder (``python -m`` puts the working directory first on
    ``sys.path``), so the frozen packages, not the working tree's, are imported. A campaign job (``artefact_dir``
    set) starts from an empty directory and, once it succeeded, stores its artefacts; a finished run whose artefacts
    were not stored yet is stored without running again. Never raises for a failing command: the failure is the
    returned ``JobResult``.
    """
    job.directory.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    returncode: int | None
    with job.log_path.open("a") as log:
        frozen = f" [code {code.digest}]" if code is not None else ""
        log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {job.job_id}{frozen}\n")
        if job.artefact_dir is not None and _start_campaign_job(job, log):
            log.write(f"finished before; storing its artefacts in {job.artefact_dir}\n")
            marker = json.loads(job.marker_path.read_text())
            return _stored(job, marker, float(marker.get("duration_s", 0.0)))
        task_file = job.directory / TASK_FILE
        task_file.write_text(json.dumps(job.task.to_json(), indent=1) + "\n")
        log.write(f"$ {job.task.describe()}\n")
        log.flush()
        mark_running(job)
        try:
            proc = subprocess.run(
                worker_command(task_file),
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=worker_env(threads, code),
                cwd=code.path if code is not None else None,
                timeout=timeout_s,
                check=False,
            )
            returncode = proc.returncode
            message = "" if returncode == 0 else f"exited with code {returncode}"
        except subprocess.TimeoutExpired:
            returncode = None
            message = f"killed after its timeout of {timeout_s:.0f} s"
        except OSError as exc:
            returncode = None
            message = f"could not start: {exc}"
        finally:
            (job.directory / RUNNING_FILE).unlink(missing_ok=True)
    duration = time.monotonic() - start
    if returncode == 0:
        missing = [str(p) for p in job.outputs if not p.exists()]
        if missing:
            message = f"exited 0 but did not write {missing!r}"
        else:
            marker = {
                "job_id": job.job_id,
                "task": job.task.to_json(),
                "duration_s": round(duration, 3),
                "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "threads": threads,
                **_code_record(code),
            }
            job.marker_path.write_text(json.dumps(marker, indent=2) + "\n")
            if job.artefact_dir is not None:
                return _stored(job, marker, duration)
            return JobResult(job.job_id, "done", 0, duration)
    return JobResult(job.job_id, "failed", returncode, duration, message, read_log_tail(job.log_path))


class Backend(Protocol):
    """Where jobs execute. ``submit`` starts one; ``wait`` returns the results of those that finished."""

    workers: int

    def submit(self, job: Job) -> None: ...

    def wait(self, timeout_s: float) -> list[JobResult]: ...

    def shutdown(self) -> None: ...


class LocalBackend:
    """A pool of worker threads, each waiting on one job's subprocess."""

    def __init__(
        self, workers: int | None = None, timeout_s: float | None = None, code: CodeSnapshot | None = None
    ) -> None:
        self._code = code
        self.workers = workers if workers is not None else (os.cpu_count() or 1)
        if self.workers < 1:
            raise CompareError(f"workers={self.workers!r}; give at least 1")
        self._timeout_s = timeout_s
        self._pool = cf.ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="compare")
        self._futures: set[cf.Future[JobResult]] = set()

    def submit(self, job: Job) -> None:
        self._futures.add(self._pool.submit(execute_job, job, 1, self._timeout_s, self._code))

    def wait(self, timeout_s: float) -> list[JobResult]:
        if not self._futures:
            return []
        finished, self._futures = cf.wait(self._futures, timeout=timeout_s, return_when=cf.FIRST_COMPLETED)
        return [f.result() for f in finished]

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True)


class RayBackend:
    """The same jobs as Ray tasks (one CPU each) on a local Ray instance (``"local"``) or a cluster address."""

    def __init__(
        self,
        address: str,
        num_cpus: int | None = None,
        timeout_s: float | None = None,
        code: CodeSnapshot | None = None,
    ) -> None:
        self._code = code
        try:
            import ray  # noqa: PLC0415 - ray is an optional extra, needed only with --ray
        except ImportError:
            raise CompareError(
                f"--ray {address!r} needs the 'ray' package; install the project's ray extra (pip install -e '.[ray]')"
            ) from None
        self._ray = ray
        if address == "local":
            cpus = num_cpus if num_cpus is not None else (os.cpu_count() or 1)
            ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))  # type: ignore[no-untyped-call]
        # max_retries=0: a failed run is a result to report, not something to run twice behind the user's back.
        self._remote: Any = ray.remote(num_cpus=1, max_retries=0)(execute_job)
        self._timeout_s = timeout_s
        self._pending: list[Any] = []

    def submit(self, job: Job) -> None:
        self._pending.append(self._remote.remote(job, 1, self._timeout_s, self._code))

    def wait(self, timeout_s: float) -> list[JobResult]:
        if not self._pending:
            return []
        ready, self._pending = self._ray.wait(self._pending, num_returns=1, timeout=timeout_s)
        if ready:
            more, self._pending = self._ray.wait(self._pending, num_returns=len(self._pending), timeout=0)
            ready += more
        return list(self._ray.get(ready))

    def shutdown(self) -> None:
        self._ray.shutdown()


def _variant(job: Job) -> str:
    return job.run.variant.name if job.run is not None else ""


def _fmt_duration(seconds: float) -> str:
    seconds = max(0, round(seconds))
    return f"{seconds // 3600:d}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


@dataclass
class GridProgress:
    """Whole-grid state: counts, an ETA learnt from finished jobs, and a status file others can read."""

    jobs: Sequence[Job]
    workers: int
    status_path: Path | None = None
    stream: TextIO = sys.stderr
    clock: Callable[[], float] = time.monotonic
    state: dict[str, str] = field(default_factory=dict)
    results: dict[str, JobResult] = field(default_factory=dict)
    started_at: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._t0 = self.clock()
        self._by_id = {j.job_id: j for j in self.jobs}
        self._cached_s: dict[str, float] = {}
        for job in self.jobs:
            self.state.setdefault(job.job_id, "pending")

    def job(self, job_id: str) -> Job:
        return self._by_id[job_id]

    def mark_cached(self, job: Job) -> None:
        """A job complete before this call; its recorded duration (if any) teaches the ETA like a finished one."""
        self.state[job.job_id] = "cached"
        try:
            duration = json.loads(job.result_marker.read_text()).get("duration_s")
        except (FileNotFoundError, ValueError, AttributeError):
            return
        if isinstance(duration, int | float):
            self._cached_s[job.job_id] = float(duration)

    def mark_running(self, job: Job) -> None:
        self.state[job.job_id] = "running"
        self.started_at[job.job_id] = self.clock()

    def record(self, result: JobResult) -> None:
        self.state[result.job_id] = result.status
        self.results[result.job_id] = result
        if result.status == "failed":
            job = self._by_id[result.job_id]
            self.stream.write(
                f"[compare] FAILED {result.job_id}: {result.message}\n  log: {job.log_path}\n"
                + "".join(f"  | {line}\n" for line in result.log_tail.splitlines())
            )
        elif result.status == "skipped":
            self.stream.write(f"[compare] skipped {result.job_id}: {result.message}\n")
        self.stream.flush()

    def counts(self) -> dict[str, int]:
        out = {k: 0 for k in ("done", "cached", "running", "failed", "skipped", "pending")}
        for s in self.state.values():
            out[s] += 1
        return out

    def eta_s(self) -> float | None:
        """Remaining seconds: each outstanding job's cost at the rate the campaign's ETA rule gives its group and
        variant (``lab.campaign.steps_per_second``, from the jobs finished so far), spread over the workers. A
        running training job owes the env steps its metrics.csv has not reached yet (a loaded machine slows it: its
        elapsed time says nothing of how far it got); another running job its cost less what it has run."""
        timed = [(r.job_id, r.duration_s) for r in self.results.values() if r.status == "done"]
        timed += list(self._cached_s.items())
        finished = [
            (self._by_id[job_id].cost_group, _variant(self._by_id[job_id]), self._by_id[job_id].cost, seconds)
            for job_id, seconds in timed
            if self._by_id[job_id].cost > 0
        ]
        remaining = 0.0
        now = self.clock()
        for job in self.jobs:
            s = self.state[job.job_id]
            if s not in ("pending", "running") or job.cost <= 0:
                continue
            rate = steps_per_second(finished, job.cost_group, _variant(job))
            if rate is None:
                return None
            left = job.cost / rate
            if s == "running":
                done_steps = progress(job.directory)[0] if job.kind == "train" else 0
                if done_steps > 0:
                    left = max(0.0, job.cost - done_steps) / rate
                else:
                    left = max(0.0, left - (now - self.started_at[job.job_id]))
            remaining += left
        return remaining / max(1, self.workers)

    def line(self) -> str:
        c = self.counts()
        total = len(self.jobs)
        eta = self.eta_s()
        return (
            f"[compare] {c['done'] + c['cached']}/{total} done ({c['cached']} already complete), "
            f"{c['running']} running, {c['failed']} failed, {c['skipped']} skipped, {c['pending']} pending; "
            f"elapsed {_fmt_duration(self.clock() - self._t0)}, ETA {'?' if eta is None else _fmt_duration(eta)}"
        )

    def report(self) -> None:
        self.stream.write(self.line() + "\n")
        self.stream.flush()
        if self.status_path is not None:
            status = {
                "counts": self.counts(),
                "eta_s": self.eta_s(),
                "elapsed_s": self.clock() - self._t0,
                "jobs": {j: {"state": s} for j, s in self.state.items()},
                "results": {j: asdict(r) for j, r in self.results.items()},
            }
            tmp = self.status_path.with_suffix(".tmp")
            tmp.write_text(json.dumps(status, indent=1) + "\n")
            tmp.replace(self.status_path)


def run_jobs(
    jobs: Sequence[Job],
    backend: Backend,
    *,
    status_path: Path | None = None,
    report_every_s: float = 30.0,
    stream: TextIO = sys.stderr,
    start_deadline_s: float | None = None,
    finish_by_s: float | None = None,
    estimates_s: Mapping[str, float] | None = None,
    on_done: Callable[[Job], None] | None = None,
) -> GridProgress:
    """Run every job not yet complete, requirements first; failures are recorded and the rest go on.

    With ``start_deadline_s``, no job starts later than that many seconds after the call: the ones still waiting
    are recorded as ``skipped`` (not started), the running ones finish, and so do the jobs that need only runs
    already started (they start once those are done). A sweep that must end by a given time uses this as its
    stated, pre-committed cut. With ``finish_by_s``, a job that waits on no other (a training run) starts only when
    its estimate (``estimates_s[job_id]``, seconds, the jobs that follow it on this machine included) ends within
    that many seconds of the call; one without an estimate, or that would end later, is ``skipped`` and the next in
    order is tried (a shorter one may fit). Jobs on runs already started run as with the start deadline.
    ``on_done(job)`` is called in this thread for each job that succeeds (a campaign commits its artefacts there,
    one job at a time).
    """
    if finish_by_s is not None and estimates_s is None:
        raise CompareError("finish_by_s needs estimates_s: the expected seconds of each job")
    ids = [j.job_id for j in jobs]
    if len(set(ids)) != len(ids):
        raise CompareError("two jobs share an id; a grid names each (scenario, variant, seed) once")
    known = set(ids)
    for job in jobs:
        for req in job.requires:
            if req not in known:
                raise CompareError(f"job {job.job_id!r} requires {req!r}, which is not in this grid")
    progress = GridProgress(jobs, backend.workers, status_path=status_path, stream=stream)
    waiting: list[Job] = []
    for job in jobs:
        if job.is_complete():
            progress.mark_cached(job)
        else:
            waiting.append(job)
    # Jobs that wait on others (transfer, representation) go first once ready: they are short, and a start deadline
    # should not cut the analysis of runs that already finished.
    waiting.sort(key=lambda j: not j.requires)
    ok = {"done", "cached"}
    begun = ok | {"running"}
    running = 0
    last_report = -float("inf")
    started = time.monotonic()
    try:
        while waiting or running:
            if start_deadline_s is not None and waiting and time.monotonic() - started > start_deadline_s:
                # A job on runs that have all started still runs (transfer, representation): it is minutes long,
                # and it needs their checkpoints, which exist on this machine only.
                late = [j for j in waiting if not (j.requires and all(progress.state[r] in begun for r in j.requires))]
                for job in late:
                    progress.record(
                        JobResult(
                            job.job_id, "skipped", None, 0.0, f"not started: start deadline {start_deadline_s:.0f} s"
                        )
                    )
                waiting = [j for j in waiting if j not in late]
            for job in list(waiting):
                req_states = [progress.state[r] for r in job.requires]
                if any(s in ("failed", "skipped") for s in req_states):
                    waiting.remove(job)
                    bad = [r for r in job.requires if progress.state[r] in ("failed", "skipped")]
                    progress.record(JobResult(job.job_id, "skipped", None, 0.0, f"requirement {bad!r} failed"))
                elif all(s in ok for s in req_states) and (absent := [p for p in job.needs_here if not p.exists()]):
                    waiting.remove(job)
                    reason = (
                        f"needs {[str(p) for p in absent]!r} on this machine: its training run finished elsewhere "
                        "(git keeps its artefacts, not its checkpoint); run this job where that run trained"
                    )
                    progress.record(JobResult(job.job_id, "skipped", None, 0.0, reason))
                elif all(s in ok for s in req_states) and running < backend.workers:
                    waiting.remove(job)
                    if finish_by_s is not None and not job.requires:
                        estimate = (estimates_s or {}).get(job.job_id)
                        left_s = finish_by_s - (time.monotonic() - started)
                        if estimate is None or estimate > left_s:
                            why = (
                                "no measured speed to estimate it from"
                                if estimate is None
                                else f"estimated {estimate / 60:.0f} min, {max(0.0, left_s) / 60:.0f} min left"
                            )
                            progress.record(JobResult(job.job_id, "skipped", None, 0.0, f"not started: {why}"))
                            continue
                    progress.mark_running(job)
                    backend.submit(job)
                    running += 1
            if time.monotonic() - last_report >= report_every_s:
                progress.report()
                last_report = time.monotonic()
            if running == 0:
                if waiting:
                    # Requirements outside ``waiting`` can only be complete or failed, so this cannot happen
                    # unless a job requires itself through a cycle.
                    raise CompareError(f"jobs {[j.job_id for j in waiting]!r} wait on each other; remove the cycle")
                break
            for result in backend.wait(timeout_s=min(report_every_s, 5.0)):
                running -= 1
                progress.record(result)
                if result.status == "done" and on_done is not None:
                    on_done(progress.job(result.job_id))
                last_report = -float("inf")  # report once the freed worker has its next job
    finally:
        backend.shutdown()
    progress.report()
    return progress
