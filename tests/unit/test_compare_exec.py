"""The scheduler: runs jobs as subprocesses, skips complete ones, reports failures without stopping the rest."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from lab.execution import GridProgress, JobResult, LocalBackend, RayBackend, execute_job, run_jobs
from lab.grid import CompareError, Job
from lab.tasks import Task


def _job(tmp: Path, name: str, code: str, requires: tuple[str, ...] = (), cost: float = 1.0) -> Job:
    directory = tmp / name
    return Job(
        job_id=name,
        kind="train",
        task=Task("tests.helpers.fake_jobs:python", {"code": code}),
        directory=directory,
        outputs=(directory / "out.txt",),
        requires=requires,
        cost=cost,
        cost_group="g",
    )


def _writes(tmp: Path, name: str) -> str:
    # Each fake job appends to a shared file so the test can count how often it really ran.
    return (
        "import os, pathlib; "
        f"d = pathlib.Path({str(tmp / name)!r}); d.mkdir(parents=True, exist_ok=True); "
        "(d / 'out.txt').write_text(os.environ['OMP_NUM_THREADS']); "
        f"open({str(tmp / 'ran.log')!r}, 'a').write({name!r} + '\\n')"
    )


def test_execute_job_marks_success_and_sets_one_thread(tmp_path: Path) -> None:
    job = _job(tmp_path, "a", _writes(tmp_path, "a"))
    result = execute_job(job)
    assert result.status == "done"
    assert (tmp_path / "a" / "out.txt").read_text() == "1"
    marker = json.loads(job.marker_path.read_text())
    assert marker["task"] == job.task.to_json()
    assert job.is_complete()


def test_execute_job_failure_carries_the_log_tail(tmp_path: Path) -> None:
    job = _job(tmp_path, "bad", "import sys; print('step 10: loss is nan'); sys.exit(3)")
    result = execute_job(job)
    assert result.status == "failed"
    assert result.returncode == 3
    assert "exited with code 3" in result.message
    assert "loss is nan" in result.log_tail
    assert not job.is_complete()


def test_zero_exit_without_outputs_is_a_failure(tmp_path: Path) -> None:
    job = _job(tmp_path, "quiet", "pass")
    result = execute_job(job)
    assert result.status == "failed"
    assert "did not write" in result.message


def test_timeout_kills_the_job(tmp_path: Path) -> None:
    job = _job(tmp_path, "slow", "import time; time.sleep(30)")
    result = execute_job(job, timeout_s=0.5)
    assert result.status == "failed"
    assert "timeout" in result.message


def test_grid_goes_on_past_a_failure_and_skips_its_dependants(tmp_path: Path) -> None:
    jobs = [
        _job(tmp_path, "ok1", _writes(tmp_path, "ok1")),
        _job(tmp_path, "crash", "raise SystemExit('boom in crash')"),
        _job(tmp_path, "ok2", _writes(tmp_path, "ok2")),
        _job(tmp_path, "after_crash", _writes(tmp_path, "after_crash"), requires=("crash",)),
        _job(tmp_path, "after_ok", _writes(tmp_path, "after_ok"), requires=("ok1",)),
    ]
    stream = io.StringIO()
    progress = run_jobs(jobs, LocalBackend(workers=2), status_path=tmp_path / "status.json", stream=stream)
    assert progress.state == {
        "ok1": "done",
        "crash": "failed",
        "ok2": "done",
        "after_crash": "skipped",
        "after_ok": "done",
    }
    log = stream.getvalue()
    assert "FAILED crash" in log
    assert "boom in crash" in log  # the tail of the failed job's log is printed
    assert "requirement ['crash'] failed" in log
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["counts"]["failed"] == 1
    assert status["results"]["crash"]["returncode"] == 1


def test_rerun_skips_complete_jobs(tmp_path: Path) -> None:
    jobs = [_job(tmp_path, n, _writes(tmp_path, n)) for n in ("a", "b", "c")]
    run_jobs(jobs, LocalBackend(workers=2), stream=io.StringIO())
    (tmp_path / "b" / "COMPLETE.json").unlink()  # as if b had been interrupted
    stream = io.StringIO()
    progress = run_jobs(jobs, LocalBackend(workers=2), stream=stream)
    assert sorted((tmp_path / "ran.log").read_text().split()) == ["a", "b", "b", "c"]
    assert progress.counts()["cached"] == 2
    assert "3/3 done (2 already complete)" in stream.getvalue()


def test_unknown_requirement_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(CompareError, match=r"requires 'ghost', which is not in this grid"):
        run_jobs([_job(tmp_path, "a", "pass", requires=("ghost",))], LocalBackend(workers=1), stream=io.StringIO())


def test_eta_uses_the_rate_of_finished_jobs() -> None:
    clock = iter([0.0] + [100.0] * 20)
    jobs = [
        Job("a", "train", ("x",), Path("a"), (), cost=1000.0, cost_group="s"),
        Job("b", "train", ("x",), Path("b"), (), cost=2000.0, cost_group="s"),
        Job("c", "train", ("x",), Path("c"), (), cost=3000.0, cost_group="s"),
    ]
    progress = GridProgress(jobs, workers=2, stream=io.StringIO(), clock=lambda: next(clock))
    assert progress.eta_s() is None  # nothing finished yet: no rate to learn from
    progress.record(JobResult("a", "done", 0, 10.0))  # 10 s per 1000 steps
    assert progress.eta_s() == pytest.approx((20.0 + 30.0) / 2)


def test_a_running_training_job_owes_the_steps_its_metrics_have_not_reached(tmp_path: Path) -> None:
    """Stop 32's campaign printed ETA 0:00:00 for 35 min: its runs, slowed by development beside them, had run longer
    than their finished peers but were at 1.4M of 2M env steps."""
    clock = iter([0.0] + [500.0] * 20)
    jobs = [
        Job("a", "train", ("x",), tmp_path / "a", (), cost=1000.0, cost_group="s"),
        Job("b", "train", ("x",), tmp_path / "b", (), cost=1000.0, cost_group="s"),
    ]
    progress = GridProgress(jobs, workers=1, stream=io.StringIO(), clock=lambda: next(clock))
    progress.record(JobResult("a", "done", 0, 10.0))  # 10 s per 1000 steps
    progress.mark_running(jobs[1])  # started at t=500 s, read at t=500 s
    assert progress.eta_s() == pytest.approx(10.0)  # no metrics yet: its cost less what it has run (nothing)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "metrics.csv").write_text("env_step,wall_s\n100,400.0\n400,900.0\n")
    assert progress.eta_s() == pytest.approx(6.0)  # 600 steps left at the finished rate


@pytest.mark.slow  # starts a local Ray instance
def test_ray_local_runs_the_same_jobs(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    jobs = [
        _job(tmp_path, "r1", _writes(tmp_path, "r1")),
        _job(tmp_path, "r2", "raise SystemExit('ray job failed')"),
        _job(tmp_path, "r3", _writes(tmp_path, "r3"), requires=("r1",)),
    ]
    stream = io.StringIO()
    progress = run_jobs(jobs, RayBackend("local", num_cpus=2), stream=stream)
    assert progress.state == {"r1": "done", "r2": "failed", "r3": "done"}
    assert "ray job failed" in stream.getvalue()


def test_start_deadline_leaves_later_jobs_not_run(tmp_path: Path) -> None:
    slow = "import time; time.sleep(1.0); " + _writes(tmp_path, "a")
    jobs = [_job(tmp_path, "a", slow), *(_job(tmp_path, n, _writes(tmp_path, n)) for n in ("b", "c"))]
    stream = io.StringIO()
    # one worker: a starts at once; when it ends (after 1 s) the 0.5 s deadline has passed, so b and c never start
    progress = run_jobs(jobs, LocalBackend(workers=1), stream=stream, start_deadline_s=0.5)
    assert progress.state == {"a": "done", "b": "skipped", "c": "skipped"}
    assert "skipped b: not started: start deadline 0 s" in stream.getvalue()


def test_finish_by_starts_only_the_runs_expected_to_end_in_time(tmp_path: Path) -> None:
    jobs = [
        _job(tmp_path, "long", _writes(tmp_path, "long")),
        _job(tmp_path, "after_long", _writes(tmp_path, "after_long"), requires=("long",)),
        _job(tmp_path, "unmeasured", _writes(tmp_path, "unmeasured")),
        _job(tmp_path, "short", _writes(tmp_path, "short")),
        _job(tmp_path, "after_short", _writes(tmp_path, "after_short"), requires=("short",)),
    ]
    estimates = {"long": 3600.0, "short": 1.0}
    stream = io.StringIO()
    progress = run_jobs(jobs, LocalBackend(workers=1), stream=stream, finish_by_s=600.0, estimates_s=estimates)
    # the long run would not end in time and the unmeasured one cannot be timed; the short one after them still runs
    assert progress.state == {
        "long": "skipped",
        "after_long": "skipped",
        "unmeasured": "skipped",
        "short": "done",
        "after_short": "done",
    }
    assert sorted((tmp_path / "ran.log").read_text().split()) == ["after_short", "short"]
    text = stream.getvalue()
    assert "skipped long: not started: estimated 60 min, 10 min left" in text
    assert "skipped unmeasured: not started: no measured speed to estimate it from" in text
    with pytest.raises(CompareError, match="needs estimates_s"):
        run_jobs(jobs, LocalBackend(workers=1), stream=io.StringIO(), finish_by_s=600.0)


def test_after_the_start_deadline_a_job_on_started_runs_still_runs(tmp_path: Path) -> None:
    slow = "import time; time.sleep(1.0); " + _writes(tmp_path, "a")
    jobs = [
        _job(tmp_path, "a", slow),
        _job(tmp_path, "b", _writes(tmp_path, "b")),
        _job(tmp_path, "after_a", _writes(tmp_path, "after_a"), requires=("a",)),
        _job(tmp_path, "after_b", _writes(tmp_path, "after_b"), requires=("b",)),
    ]
    # a is running when the deadline passes: its job runs after it; b never started, so neither does its job
    progress = run_jobs(jobs, LocalBackend(workers=1), stream=io.StringIO(), start_deadline_s=0.5)
    assert progress.state == {"a": "done", "b": "skipped", "after_a": "done", "after_b": "skipped"}
    assert sorted((tmp_path / "ran.log").read_text().split()) == ["a", "after_a"]
