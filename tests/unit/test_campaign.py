"""Campaigns: completion read from stored artefacts, interrupted runs retrained from scratch, status and ETA."""

from __future__ import annotations

import io
import json
import os
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from lab.aggregate import collect
from lab.artefacts import commit, summarise_metrics
from lab.campaign import (
    RUNNING_FILE,
    campaign_status,
    check_hyperparameters,
    eta_seconds,
    flat_hyperparameters,
    format_status,
    job_estimates,
    plan_within,
)
from lab.execution import GridProgress, LocalBackend, run_jobs
from lab.grid import CompareError, Job, expand_jobs, grid_from_json
from lab.tasks import Task
from stsr_train.config import TrainConfig

# A stand-in for the trainer: writes what a finished run directory holds, and notes whether it found leftovers.
FAKE_JOB = "tests.helpers.fake_jobs:python"
FAKE_TRAINER = """
import json, pathlib, sys
d = pathlib.Path(sys.argv[1]); d.mkdir(parents=True, exist_ok=True)
with open(sys.argv[2], 'a') as log:
    log.write(d.name + (' found-leftovers' if (d / 'checkpoints').exists() else ' clean') + '\\n')
(d / 'config.json').write_text('{}')
(d / 'eval.csv').write_text('env_step,episodes,test_win_rate,test_return\\n1000,8,0.5,3.0\\n')
(d / 'final_eval.json').write_text(json.dumps({'env_steps': 1000, 'updates': 7}))
rows = ['env_step,wall_s,td_loss,unlisted_column'] + [f'{k * 10},{k},0.5,x' for k in range(1, 201)]
(d / 'metrics.csv').write_text('\\n'.join(rows) + '\\n')
"""


def _grid_obj(scenario_args: list[str] | None = None) -> dict[str, object]:
    return {
        "name": "unit",
        "seeds": [0, 1],
        "scenarios": {
            "3s5z": {"composition": "heterogeneous", "budget_steps": 1000, "train_args": scenario_args or []},
            "3s5z_vs_3s6z": {"composition": "heterogeneous", "budget_steps": 1000, "train_args": scenario_args or []},
        },
        "sections": [
            {"name": "main", "scenarios": ["3s5z"], "variants": ["qmix"]},
            {"name": "hard", "scenarios": ["3s5z_vs_3s6z"], "variants": ["qmix"]},
        ],
        "campaign": {
            "blocks": [
                {"name": "a", "title": "first", "sections": ["main"]},
                {"name": "b", "title": "second", "sections": ["hard"]},
            ],
            "hyperparameters": flat_hyperparameters(TrainConfig()),
        },
    }


def _campaign_jobs(tmp: Path, obj: dict[str, object] | None = None) -> tuple[object, list[Job]]:
    folder = tmp / "campaign"
    folder.mkdir(exist_ok=True)
    grid = grid_from_json(obj or _grid_obj(), source=folder / "campaign.json")
    jobs = expand_jobs(grid, tmp / "scratch")
    ran = str(tmp / "ran.log")
    fake = [replace(j, task=Task(FAKE_JOB, {"code": FAKE_TRAINER, "argv": [str(j.directory), ran]})) for j in jobs]
    return grid, fake


def test_a_campaign_job_keeps_its_artefacts_beside_the_campaign_file(tmp_path: Path) -> None:
    grid, jobs = _campaign_jobs(tmp_path)
    run_jobs(jobs[:1], LocalBackend(workers=1), stream=io.StringIO())
    folder = tmp_path / "campaign" / "runs" / "3s5z" / "qmix" / "seed0"
    assert jobs[0].artefact_dir == folder
    assert sorted(p.name for p in folder.iterdir()) == [
        "COMPLETE.json",
        "config.json",
        "eval.csv",
        "final_eval.json",
        "metrics_summary.csv",
    ]
    marker = json.loads((folder / "COMPLETE.json").read_text())
    assert marker["env_steps"] == 1000
    assert marker["env_steps_per_s"] == pytest.approx(1000 / marker["duration_s"], rel=0.01)
    assert set(marker) >= {"git_commit", "git_dirty", "duration_s", "code"}
    # completion and results come from the artefacts alone: the scratch folder may vanish (a fresh clone)
    for path in sorted(jobs[0].directory.rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    assert jobs[0].is_complete()
    results = collect(grid, tmp_path / "scratch", jobs)  # type: ignore[arg-type]
    assert results.curves["3s5z/qmix/seed0"].at_budget("win_rate", 1000) == 0.5
    assert results.updates["3s5z/qmix/seed0"] == 7


def test_an_interrupted_run_is_not_complete_and_is_retrained_from_scratch(tmp_path: Path) -> None:
    _, jobs = _campaign_jobs(tmp_path)
    job = jobs[0]
    # what a run cut off at a checkpoint leaves: checkpoints and logs, no final_eval.json, no artefacts
    (job.directory / "checkpoints" / "step_500").mkdir(parents=True)
    (job.directory / "metrics.csv").write_text("env_step\n500\n")
    # and a half-copied artefact folder, whose COMPLETE.json was never written
    job.artefact_dir.mkdir(parents=True)  # type: ignore[union-attr]
    (job.artefact_dir / "eval.csv").write_text("env_step\n")  # type: ignore[operator]
    assert not job.is_complete()
    stream = io.StringIO()
    progress = run_jobs([job], LocalBackend(workers=1), stream=stream)
    assert progress.state[job.job_id] == "done"
    assert (tmp_path / "ran.log").read_text().split() == ["seed0", "clean"]  # the trainer saw no checkpoint
    assert "restarting from scratch" in job.log_path.read_text()
    assert job.is_complete()


def test_a_finished_run_whose_artefacts_were_not_stored_is_stored_without_training(tmp_path: Path) -> None:
    _, jobs = _campaign_jobs(tmp_path)
    run_jobs(jobs[:1], LocalBackend(workers=1), stream=io.StringIO())
    (jobs[0].artefact_dir / "COMPLETE.json").unlink()  # type: ignore[operator]  # as if cut between the two
    run_jobs(jobs[:1], LocalBackend(workers=1), stream=io.StringIO())
    assert (tmp_path / "ran.log").read_text().split() == ["seed0", "clean"]  # trained once
    assert (jobs[0].artefact_dir / "COMPLETE.json").is_file()  # type: ignore[operator]  # stored again
    assert "storing its artefacts" in jobs[0].log_path.read_text()


def test_metrics_summary_keeps_the_trainers_columns_and_a_few_rows(tmp_path: Path) -> None:
    rows = ["env_step,td_loss,other"] + [f"{k},{k / 10},z" for k in range(1000)]
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    summarise_metrics(tmp_path / "metrics.csv", tmp_path / "summary.csv", rows=5)
    assert (tmp_path / "summary.csv").read_text().split() == [
        "env_step,td_loss",
        "0,0.0",
        "250,25.0",
        "500,50.0",
        "749,74.9",
        "999,99.9",
    ]


def test_eta_uses_the_measured_rate_of_the_same_scenario_and_variant() -> None:
    finished = [("3s5z", "stsr", 1000.0, 10.0), ("3s5z", "qmix", 1000.0, 5.0)]  # 100 and 200 steps/s
    assert eta_seconds(finished, [("3s5z", "stsr", 2000.0)], workers=1) == pytest.approx(20.0)
    assert eta_seconds(finished, [("3s5z", "qmix", 2000.0)], workers=1) == pytest.approx(10.0)
    # no vdn run finished: the scenario's rate over its runs (2000 steps in 15 s); no MMM2 run: over all runs
    assert eta_seconds(finished, [("3s5z", "vdn", 2000.0)], workers=1) == pytest.approx(15.0)
    assert eta_seconds(finished, [("MMM2", "stsr", 4000.0)], workers=2) == pytest.approx(15.0)
    assert eta_seconds([], [("3s5z", "stsr", 1.0)], workers=2) is None
    assert eta_seconds([], [], workers=2) == 0.0
    with pytest.raises(CompareError, match=r"workers=0; give at least 1"):
        eta_seconds(finished, [], workers=0)


def test_eta_takes_a_map_no_run_has_finished_at_its_running_runs_rate() -> None:
    finished = [("3s5z", "stsr", 1000.0, 10.0)]  # 100 steps/s
    running = [("MMM2", "stsr", 300.0, 10.0), ("MMM2", "qmix", 500.0, 10.0)]  # 30 and 50 steps/s so far
    assert eta_seconds(finished, [("MMM2", "stsr", 3000.0)], workers=1, running=running) == pytest.approx(100.0)
    # no MMM2 vdn run anywhere: the running MMM2 runs together (800 steps in 20 s) before every finished run
    assert eta_seconds(finished, [("MMM2", "vdn", 4000.0)], workers=1, running=running) == pytest.approx(100.0)
    # a finished run of the same scenario and variant beats a running one
    assert eta_seconds(finished, [("3s5z", "stsr", 1000.0)], workers=1, running=[("3s5z", "stsr", 1.0, 10.0)]) == 10.0
    # nothing finished yet: the running runs give the ETA instead of none
    # (all running runs: 800 steps in 20 s, 40 steps/s; 800 steps on 2 workers)
    assert eta_seconds([], [("3s5z_vs_3s6z", "stsr", 800.0)], workers=2, running=running) == pytest.approx(10.0)


def test_status_counts_blocks_and_takes_a_running_run_at_its_progress(tmp_path: Path) -> None:
    grid, jobs = _campaign_jobs(tmp_path)
    run_jobs(jobs[:1], LocalBackend(workers=1), stream=io.StringIO())
    marker_path = jobs[0].artefact_dir / "COMPLETE.json"  # type: ignore[operator]
    marker = json.loads(marker_path.read_text())
    marker["duration_s"] = 10.0  # 100 env steps/s
    marker_path.write_text(json.dumps(marker))
    running, stale = jobs[1], jobs[2]
    running.directory.mkdir(parents=True)
    info = {"host": socket.gethostname(), "pid": os.getpid()}
    (running.directory / RUNNING_FILE).write_text(json.dumps(info))
    (running.directory / "metrics.csv").write_text("env_step,wall_s\n400,1\n600,2\n")
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True
    )  # a pid whose process has exited: a killed driver's stale RUNNING.json
    stale.directory.mkdir(parents=True)
    (stale.directory / RUNNING_FILE).write_text(json.dumps({"host": socket.gethostname(), "pid": int(dead.stdout)}))
    (stale.directory / "metrics.csv").write_text("env_step\n900\n")

    status = campaign_status(grid, jobs, workers=2)  # type: ignore[arg-type]
    a, b = status.blocks
    assert (a.done, a.running, a.left) == (("train:3s5z/qmix/seed0",), ("train:3s5z/qmix/seed1",), ())
    assert (b.done, b.running, b.left) == ((), (), ("train:3s5z_vs_3s6z/qmix/seed0", "train:3s5z_vs_3s6z/qmix/seed1"))
    # left: 400 steps of the running run, 1000 + 1000 of the others (the stale one starts again), at 100 steps/s
    assert status.eta_s == pytest.approx((400 + 1000 + 1000) / 100 / 2)
    text = format_status(status)
    assert "block a (first): 1/2 done, 1 running, 0 left" in text
    assert "block b (second): 0/2 done, 0 running, 2 left" in text
    assert "ETA: 12 s on 2 workers" in text
    assert "so far (runs in progress): 3s5z 300 env steps/s per run" in text  # 600 steps at wall_s 2


def test_a_run_is_timed_by_its_slowest_finished_peer_at_its_own_budget(tmp_path: Path) -> None:
    obj = _grid_obj()
    obj["sections"] = [  # type: ignore[index]
        *obj["sections"],  # type: ignore[index]
        {"name": "abl", "scenarios": ["3s5z"], "variants": ["stsr", "stsr-no-re"], "budget_steps": 500},
        {"name": "long", "scenarios": ["3s5z"], "variants": ["stsr-no-rd"]},
    ]
    obj["campaign"]["blocks"].append({"name": "c", "title": "third", "sections": ["abl", "long"]})  # type: ignore[index]
    _, jobs = _campaign_jobs(tmp_path, obj)
    by_id = {j.job_id: j for j in jobs}
    run_jobs([by_id["train:3s5z/qmix/seed0"]], LocalBackend(workers=1), stream=io.StringIO())
    folder = by_id["train:3s5z/qmix/seed0"].artefact_dir
    marker = json.loads((folder / "COMPLETE.json").read_text())  # type: ignore[operator]
    marker["duration_s"] = 10.0
    (folder / "COMPLETE.json").write_text(json.dumps(marker))  # type: ignore[operator]
    # no wall clock in its eval.csv: its time scales with the steps
    estimates = job_estimates(jobs)
    assert estimates["train:3s5z/qmix/seed1"] == pytest.approx(10.0)
    assert estimates["train:3s5z/stsr/seed0"] == pytest.approx(5.0)  # a 500-step run on the same map
    assert "train:3s5z_vs_3s6z/qmix/seed0" not in estimates  # no run of that map has finished
    assert "train:3s5z/qmix/seed0" not in estimates  # done
    # with the wall clock: the evaluation at the budget, plus the process overhead after the run's last one
    (folder / "eval.csv").write_text(  # type: ignore[operator]
        "env_step,episodes,wall_s,test_win_rate,test_return\n500,4,6.0,0.5,3.0\n1000,8,9.0,0.5,3.0\n"
    )
    estimates = job_estimates(jobs)
    assert estimates["train:3s5z/qmix/seed1"] == pytest.approx(10.0)
    assert estimates["train:3s5z/stsr-no-re/seed0"] == pytest.approx(6.0 + 1.0)
    # a finished run of the same method at the same budget (another ablation of the table) comes before one of the
    # same method at another budget (a slower 1000-step stsr-no-rd run: 8 s at step 500)
    for job_id, rows, seconds in (
        ("train:3s5z/stsr/seed0", "250,2,1.0,0.5,3.0\n500,4,2.5,0.5,3.0\n", 3.0),
        ("train:3s5z/stsr-no-rd/seed0", "500,4,8.0,0.5,3.0\n1000,8,12.0,0.5,3.0\n", 13.0),
    ):
        run_jobs([by_id[job_id]], LocalBackend(workers=1), stream=io.StringIO())
        folder = by_id[job_id].artefact_dir
        marker = json.loads((folder / "COMPLETE.json").read_text())  # type: ignore[operator]
        marker["duration_s"] = seconds
        (folder / "COMPLETE.json").write_text(json.dumps(marker))  # type: ignore[operator]
        (folder / "eval.csv").write_text("env_step,episodes,wall_s,test_win_rate,test_return\n" + rows)  # type: ignore[operator]
    estimates = job_estimates(jobs)
    assert estimates["train:3s5z/stsr-no-re/seed0"] == pytest.approx(2.5 + 0.5)  # not stsr-no-rd's 8 + 1 s
    assert estimates["train:3s5z/stsr-no-rd/seed1"] == pytest.approx(13.0)  # its own line
    assert estimates["train:3s5z/qmix/seed1"] == pytest.approx(10.0)


def test_the_plan_gives_each_run_to_the_worker_free_first_and_leaves_out_what_would_end_late(tmp_path: Path) -> None:
    _, jobs = _campaign_jobs(tmp_path)
    ids = [j.job_id for j in jobs]
    estimates = {ids[0]: 10.0, ids[1]: 30.0, ids[2]: 25.0}  # ids[3] has no measured speed
    plan = plan_within(jobs, estimates, workers=2, finish_by_s=30.0)
    # ids[2] would start at 10 s on the first worker and end at 35 s: left out
    assert plan == [(ids[0], 0.0, 10.0), (ids[1], 0.0, 30.0)]
    assert plan_within(jobs, {**estimates, ids[2]: 20.0}, workers=2, finish_by_s=30.0)[-1] == (ids[2], 10.0, 30.0)
    with pytest.raises(CompareError, match="workers=0"):
        plan_within(jobs, estimates, workers=0, finish_by_s=30.0)


def test_the_declared_hyperparameters_are_what_every_run_trains_with(tmp_path: Path) -> None:
    def check(obj: dict[str, object]) -> None:
        grid = grid_from_json(obj, source=tmp_path / "campaign.json")
        check_hyperparameters(grid, expand_jobs(grid, tmp_path))

    check(_grid_obj(["--preset", "none"]))
    # without --preset none, 3s5z_vs_3s6z's preset would change the exploration schedule of those runs
    with pytest.raises(
        CompareError,
        match=r"3s5z_vs_3s6z/qmix/seed0 would train with "
        r"exploration.epsilon_anneal_steps=100000, the declaration fixes 50000",
    ):
        check(_grid_obj())
    changed = _grid_obj(["--preset", "none"])
    changed["campaign"]["hyperparameters"]["learner.lr"] = 5e-4  # type: ignore[index]
    with pytest.raises(CompareError, match=r"learner.lr=0.001, the declaration fixes 0.0005"):
        check(changed)


def test_blocks_must_list_the_sections_in_the_grid_order(tmp_path: Path) -> None:
    obj = _grid_obj()
    obj["campaign"]["blocks"].reverse()  # type: ignore[index]
    with pytest.raises(CompareError, match=r"blocks list sections in the order \['hard', 'main'\]"):
        grid_from_json(obj, source=tmp_path / "campaign.json")


def test_a_section_budget_scores_longer_runs_at_that_budget(tmp_path: Path) -> None:
    obj = _grid_obj()
    obj["sections"].append(  # type: ignore[attr-defined]
        {"name": "short", "scenarios": ["3s5z"], "variants": ["qmix", "vdn"], "budget_steps": 500}
    )
    obj["campaign"]["blocks"].append({"name": "c", "sections": ["short"]})  # type: ignore[index]
    grid = grid_from_json(obj, source=tmp_path / "campaign.json")
    budgets = {j.job_id: j.run.scenario.budget_steps for j in expand_jobs(grid, tmp_path) if j.run is not None}
    assert budgets["train:3s5z/qmix/seed0"] == 1000  # trained once, by the first section that names it
    assert budgets["train:3s5z/vdn/seed0"] == 500


def test_the_progress_eta_learns_from_runs_that_were_complete_before(tmp_path: Path) -> None:
    _, jobs = _campaign_jobs(tmp_path)
    done, pending = jobs[0], jobs[1]
    done.artefact_dir.mkdir(parents=True)  # type: ignore[union-attr]
    (done.artefact_dir / "COMPLETE.json").write_text(json.dumps({"duration_s": 10.0}))  # type: ignore[operator]
    progress = GridProgress([done, pending], workers=1, stream=io.StringIO())
    progress.mark_cached(done)
    assert progress.eta_s() == pytest.approx(10.0)  # same scenario, same budget: 10 s more


def test_a_section_at_a_shorter_budget_reads_the_longer_run_at_that_budget(tmp_path: Path) -> None:
    obj = _grid_obj()
    obj["sections"].append(  # type: ignore[attr-defined]
        {"name": "short", "scenarios": ["3s5z"], "variants": ["qmix", "vdn"], "budget_steps": 500}
    )
    obj["campaign"]["blocks"].append({"name": "c", "sections": ["short"]})  # type: ignore[index]
    grid = grid_from_json(obj, source=tmp_path / "campaign" / "campaign.json")
    jobs = expand_jobs(grid, tmp_path / "scratch")
    for job in jobs:
        if job.job_id in ("train:3s5z/qmix/seed0", "train:3s5z/qmix/seed1"):
            folder = job.result_dir
            folder.mkdir(parents=True)
            (folder / "eval.csv").write_text("env_step,test_win_rate,test_return\n500,0.25,1\n1000,0.75,2\n")
            (folder / "COMPLETE.json").write_text("{}")
    results = collect(grid, tmp_path / "scratch", jobs)
    qmix = grid.sections[0].variants[0]
    assert results.summary("3s5z", qmix).median == 0.75
    assert results.summary("3s5z", qmix, budget_steps=grid.sections[2].budget_steps).median == 0.25


@pytest.mark.parametrize("campaign", ["paper_2m", "stability_lr"])
def test_the_committed_declarations_match_the_trainer_defaults(tmp_path: Path, campaign: str) -> None:
    """A trainer default changed without an entry in the campaign's change log fails here, not hours into a run."""
    from lab.grid import load_grid

    root = Path(__file__).resolve().parents[2]
    grid = load_grid(root / "experiments" / "campaigns" / campaign / "campaign.json")
    jobs = expand_jobs(grid, tmp_path / "out")
    check_hyperparameters(grid, jobs)


def test_the_stability_campaign_changes_the_learning_rate_alone() -> None:
    """stability_lr is paper_2m with one change: its verdict reads paper_2m's MMM2 runs as the reference arm."""
    from lab.grid import load_grid

    root = Path(__file__).resolve().parents[2] / "experiments" / "campaigns"
    reference, arm = (load_grid(root / name / "campaign.json") for name in ("paper_2m", "stability_lr"))
    assert reference.campaign is not None
    assert arm.campaign is not None
    declared, changed = reference.campaign.hyperparameters, arm.campaign.hyperparameters
    assert set(declared) == set(changed)
    assert {k for k in declared if declared[k] != changed[k]} == {"learner.lr"}
    assert (declared["learner.lr"], changed["learner.lr"]) == (1e-3, 5e-4)
    assert arm.seeds == reference.seeds
    assert arm.scenarios["MMM2"].budget_steps == reference.scenarios["MMM2"].budget_steps


def test_a_campaign_page_reads_the_artefacts_and_shows_its_progress(tmp_path: Path) -> None:
    """The page of a campaign is made from the committed artefacts alone (a fresh clone) and shows what is left."""
    from lab.results_page import write_results_page

    grid, jobs = _campaign_jobs(tmp_path)
    run_jobs(jobs[:1], LocalBackend(workers=1), stream=io.StringIO())
    for path in sorted((tmp_path / "scratch").rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    results = collect(grid, tmp_path / "scratch", jobs)  # type: ignore[arg-type]
    text = write_results_page([(results, jobs)], tmp_path / "docs" / "R.md", ["cmd"]).read_text()
    assert "Results read from the campaign's committed artefacts in" in text
    assert "  block a (first): 1/2 done, 0 running, 1 left" in text
    assert "| 3s5z (win %) | 50 [50, 50] n=1 |" in text
    assert "provisional" not in text  # one line (qmix) only: no verdict to qualify


def test_only_some_runs_with_the_jobs_that_need_them(tmp_path: Path) -> None:
    from lab.grid import load_grid
    from lab.grid_select import select_runs

    root = Path(__file__).resolve().parents[2]
    grid = load_grid(root / "experiments" / "campaigns" / "paper_2m" / "campaign.json")
    jobs = expand_jobs(grid, tmp_path / "out")
    complete = {j.job_id for j in jobs if j.is_complete()}
    picked = {j.job_id for j in select_runs(jobs, ["3s5z_vs_3s6z/stsr/seed1", "3s5z/*/seed2"])} - complete
    wanted = {
        "train:3s5z/qmix/seed2",
        "train:3s5z/stsr/seed2",
        "train:3s5z/vdn/seed2",  # block c's VDN run matches the pattern too
        "train:3s5z_vs_3s6z/stsr/seed1",
        "transfer:3s5z_vs_3s6z/stsr/seed1->3s5z_vs_3s6z",
        "transfer:3s5z_vs_3s6z/stsr/seed1->3s6z_vs_3s7z",
        "transfer:3s5z_vs_3s6z/stsr/seed1->4s5z_vs_4s6z",
    }
    assert picked == wanted - complete  # the committed campaign moves on; what it has finished is not picked again
    assert "train:3s5z/vdn/seed2" in picked
    assert "train:MMM2/stsr/seed1" not in picked
    # every complete job stays in, so that what the picked ones require resolves
    assert {j.job_id for j in jobs if j.is_complete()} <= {j.job_id for j in select_runs(jobs, ["3s5z/*/seed2"])}
    with pytest.raises(CompareError, match=r"--only \['3s5z/stsr/seed9'\] matches no training run of the grid"):
        select_runs(jobs, ["3s5z/stsr/seed9", "3s5z/*"])
    with pytest.raises(CompareError, match=r"--only was given no pattern"):
        select_runs(jobs, [])


def test_a_file_staged_in_an_artefact_folder_is_never_deleted(tmp_path: Path) -> None:
    """Issue 30: storing a run replaced its artefact folder whole, deleting a note someone had put (or staged) in it."""
    _, jobs = _campaign_jobs(tmp_path)
    job = jobs[0]
    assert job.artefact_dir is not None
    job.artefact_dir.mkdir(parents=True)
    (job.artefact_dir / "notes.md").write_text("why seed 0 was rerun\n")
    stream = io.StringIO()
    progress = run_jobs([job], LocalBackend(workers=1), stream=stream)
    assert progress.state[job.job_id] == "failed"
    assert (job.artefact_dir / "notes.md").read_text() == "why seed 0 was rerun\n"
    assert not job.is_complete()
    assert "holds ['notes.md'], which the lab did not write" in stream.getvalue()
    assert "Move them out of the folder" in stream.getvalue()


def test_a_commit_message_is_one_line() -> None:
    """Issue 30: a name with a line break could add trailer lines (Signed-off-by: ...) to a campaign's commit."""
    with pytest.raises(CompareError, match=r"commit message 'campaign x\\n\\nSigned-off-by: m' is not one printable"):
        commit(Path("."), "campaign x\n\nSigned-off-by: m")
