"""The training loop in process on the toy TeamEnv: run directory, reproducibility, resume, divergence, policies."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from stsr_ros.contract import StepOutput
from stsr_train.config import TrainConfig, load_config
from stsr_train.errors import CheckpointError, PolicyInterfaceError, TrainingDivergedError
from stsr_train.robots.type_policy import load_policy_metadata, load_type_policies
from stsr_train.running.checkpoint import CheckpointWriter, prepare_checkpoint
from stsr_train.running.run_logs import read_csv
from stsr_train.running.trainer import train
from tests.helpers.toy_env import ToyTeamEnv

pytestmark = pytest.mark.slow  # real training runs and resumes: make test-fast skips this file


def _config(run_dir: Path, method: str = "stsr", budget: int = 1200, seed: int = 0) -> TrainConfig:
    config = TrainConfig(
        scenario="toy",
        method=method,
        budget_steps=budget,
        seed=seed,
        run_dir=str(run_dir),  # type: ignore[arg-type]
        num_worlds=8,
        eval_interval_steps=400,
        eval_episodes=8,
        checkpoint_interval_steps=600,
        log_interval_steps=200,
        progress=False,
    )
    config.learner.batch_size = 8
    config.forward_model.pretrain_episodes = 16
    config.forward_model.pretrain_updates = 5
    return config


def _toy(num_worlds: int) -> ToyTeamEnv:
    return ToyTeamEnv(num_worlds, episode_limit=8)


def test_run_directory_layout(tmp_path: Path) -> None:
    result = train(_config(tmp_path / "run"), env_factory=_toy)
    run = tmp_path / "run"
    for name in ("config.json", "spec.json", "metrics.csv", "eval.csv", "final_eval.json", "learning_curve.png"):
        assert (run / name).is_file(), name
    assert any((run / "tb").iterdir())
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    assert latest["step"] == result.env_steps
    weights = load_file(str(run / "checkpoints" / latest["dir"] / "weights.safetensors"))
    assert any(k.startswith("agent.adapters.scout.") for k in weights)
    assert any(k.startswith("forward_model.") for k in weights)
    assert load_config(run / "config.json").method == "stsr"
    rows = read_csv(run / "eval.csv")
    assert rows[0]["env_step"] != ""
    assert int(rows[-1]["test_episodes"]) == 8
    final = json.loads((run / "final_eval.json").read_text())
    assert final["final_eval"]["episodes"] == 8
    assert final["pretrain_loss_last"] < final["pretrain_loss_first"]


def test_same_seed_same_run(tmp_path: Path) -> None:
    train(_config(tmp_path / "a", budget=800), env_factory=_toy)
    train(_config(tmp_path / "b", budget=800), env_factory=_toy)
    train(_config(tmp_path / "c", budget=800, seed=1), env_factory=_toy)

    def weights(name: str) -> dict[str, torch.Tensor]:
        latest = json.loads((tmp_path / name / "checkpoints" / "latest.json").read_text())["dir"]
        return load_file(str(tmp_path / name / "checkpoints" / latest / "weights.safetensors"))

    a, b, c = weights("a"), weights("b"), weights("c")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a if k in c and a[k].shape == c[k].shape)


def test_resume_continues_from_the_last_checkpoint(tmp_path: Path) -> None:
    first = train(_config(tmp_path / "run", budget=800), env_factory=_toy)
    second = train(_config(tmp_path / "run", budget=1600), env_factory=_toy)
    assert second.resumed_from == first.env_steps
    assert second.env_steps >= 1600
    steps = [float(r["env_step"]) for r in read_csv(tmp_path / "run" / "eval.csv")]
    assert steps == sorted(steps)  # no duplicated rows after the resume point
    best = json.loads((tmp_path / "run" / "checkpoints" / "best.json").read_text())
    assert best["env_step"] == int(_best_row(tmp_path / "run")["env_step"])  # the best before the resume counts too
    with pytest.raises(CheckpointError, match=r"trained with method='stsr', now method='qmix'"):
        train(_config(tmp_path / "run", method="qmix", budget=2400), env_factory=_toy)


class _InterruptedToy(ToyTeamEnv):
    """Raises KeyboardInterrupt (as Ctrl-C would) once the runs' envs have stepped a number of times in total."""

    steps = 0
    limit = 0

    def step(self, actions: dict[str, np.ndarray]) -> StepOutput:  # type: ignore[override]
        _InterruptedToy.steps += 1
        if _InterruptedToy.steps == _InterruptedToy.limit:
            raise KeyboardInterrupt
        return super().step(actions)


def _final_weights(run: Path) -> dict[str, torch.Tensor]:
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())["dir"]
    return load_file(str(run / "checkpoints" / latest / "weights.safetensors"))


def test_an_interrupted_run_resumes_exactly_as_it_would_have_continued(tmp_path: Path) -> None:
    _InterruptedToy.steps, _InterruptedToy.limit = 0, -1
    uninterrupted = train(
        _config(tmp_path / "whole", budget=1600), env_factory=lambda n: _InterruptedToy(n, episode_limit=8)
    )
    # interrupt at 70 % of the env calls: past the checkpoint at 600 env steps, before the one at 1200
    _InterruptedToy.steps, _InterruptedToy.limit = 0, int(0.7 * _InterruptedToy.steps)
    with pytest.raises(KeyboardInterrupt):
        train(_config(tmp_path / "cut", budget=1600), env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    snapshots = list((tmp_path / "cut" / "checkpoints").glob("step_*/replay.safetensors"))
    assert len(snapshots) == 1  # only the latest checkpoint keeps the replay buffer
    resumed = train(_config(tmp_path / "cut", budget=1600), env_factory=_toy)
    assert resumed.resumed_from is not None
    assert 0 < resumed.resumed_from < 1600
    assert resumed.env_steps == uninterrupted.env_steps
    whole, cut = _final_weights(tmp_path / "whole"), _final_weights(tmp_path / "cut")
    assert whole.keys() == cut.keys()
    assert all(torch.equal(whole[k], cut[k]) for k in whole), [k for k in whole if not torch.equal(whole[k], cut[k])]
    assert resumed.final_eval.as_dict() == uninterrupted.final_eval.as_dict()
    assert not list((tmp_path / "cut" / "checkpoints").glob("step_*/replay.safetensors"))  # finished: dropped
    # the reward scale (state.json) and the observation/state normalisers (weights) resumed exactly as well
    assert _final_state(tmp_path / "cut")["reward_scale"] == _final_state(tmp_path / "whole")["reward_scale"]
    assert _final_state(tmp_path / "whole")["reward_scale"]["count"] > 0
    for key in ("agent.obs_normalizers.scout.mean64", "target_agent.obs_normalizers.scout.m2", "state_normalizer.m2"):
        assert float(whole[key].abs().sum()) > 0, key  # statistics were gathered (and compared above)
    # and so did the best checkpoint: the same evaluation, the same weights, one directory
    best_whole, best_cut = (
        json.loads((tmp_path / r / "checkpoints" / "best.json").read_text()) for r in ("whole", "cut")
    )
    assert best_whole == best_cut
    assert [p.name for p in (tmp_path / "cut" / "checkpoints").glob("best_*")] == [best_cut["dir"]]


def test_a_resume_goes_back_to_the_best_its_checkpoint_recorded(tmp_path: Path) -> None:
    """A best written after the checkpoint a run resumes from belongs to the part that is trained again: a resume
    without the replay snapshot trains it differently, so best.json must not name a policy of the lost part (end to
    end; the repair itself is tested on its own below)."""
    from stsr_train.running.checkpoint import BestEvaluation, best_checkpoint, write_best

    _InterruptedToy.steps, _InterruptedToy.limit = 0, -1
    config = _config(tmp_path / "run", budget=1600)
    train(_config(tmp_path / "probe", budget=1600), env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    _InterruptedToy.steps, _InterruptedToy.limit = 0, int(0.7 * _InterruptedToy.steps)
    with pytest.raises(KeyboardInterrupt):
        train(config, env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    checkpoints = tmp_path / "run" / "checkpoints"
    recorded = best_checkpoint(checkpoints)
    assert recorded is not None
    # what a best written after the latest checkpoint looks like (a perfect score at a later step)
    write_best(
        checkpoints, {"agent": torch.nn.Linear(2, 1)}, BestEvaluation(1500, 1.0, 99.0, 8), keep=recorded[1].env_step
    )
    for snapshot in checkpoints.glob("step_*/replay.safetensors"):
        snapshot.unlink()  # the resume refills its buffer: not the same continuation
    train(config, env_factory=_toy)
    best = json.loads((checkpoints / "best.json").read_text())
    assert best["env_step"] == int(_best_row(tmp_path / "run")["env_step"])  # a logged evaluation of this run
    assert best["mean_return"] != 99.0
    assert [p.name for p in checkpoints.glob("best_*")] == [best["dir"]]


def _final_state(run: Path) -> dict[str, Any]:
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())["dir"]
    state: dict[str, Any] = json.loads((run / "checkpoints" / latest / "state.json").read_text())["state"]
    return state


def test_a_replay_snapshot_of_another_capacity_is_refused(tmp_path: Path) -> None:
    _InterruptedToy.steps, _InterruptedToy.limit = 0, 150
    with pytest.raises(KeyboardInterrupt):
        train(_config(tmp_path / "run", budget=1600), env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    snapshot = next((tmp_path / "run" / "checkpoints").glob("step_*/replay.safetensors"))
    tensors = load_file(str(snapshot))
    tensors["size"][2] += 1  # capacity
    save_file(tensors, str(snapshot))
    with pytest.raises(CheckpointError, match=r"replay snapshot has capacity 1001, this buffer 1000"):
        train(_config(tmp_path / "run", budget=1600), env_factory=_toy)


def test_a_damaged_replay_snapshot_is_refused_with_what_to_do(tmp_path: Path) -> None:
    _InterruptedToy.steps, _InterruptedToy.limit = 0, 150
    with pytest.raises(KeyboardInterrupt):
        train(_config(tmp_path / "run", budget=1600), env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    snapshot = next((tmp_path / "run" / "checkpoints").glob("step_*/replay.safetensors"))
    snapshot.write_bytes(snapshot.read_bytes()[:100])  # cut short, as a full disk would leave it
    with pytest.raises(CheckpointError, match=r"replay snapshot .*replay.safetensors cannot be read .*delete it"):
        train(_config(tmp_path / "run", budget=1600), env_factory=_toy)
    snapshot.unlink()
    assert train(_config(tmp_path / "run", budget=1600), env_factory=_toy).env_steps >= 1600


class _PoisonedToy(ToyTeamEnv):
    """Rewards turn NaN after a number of steps, which must stop training at the first update that sees them."""

    steps = 0

    def step(self, actions: dict[str, np.ndarray]) -> StepOutput:  # type: ignore[override]
        out = super().step(actions)
        _PoisonedToy.steps += 1
        if _PoisonedToy.steps > 150:
            out.reward = out.reward * np.float32("nan")
        return out


def test_nan_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    _PoisonedToy.steps = 0
    config = _config(tmp_path / "run", method="qmix", budget=5000)
    config.checkpoint_interval_steps = 200
    config.learner.buffer_episodes = 16  # poisoned episodes reach every batch quickly
    with pytest.raises(TrainingDivergedError, match=r"TD loss=nan.*the last good checkpoint is .*step_"):
        train(config, env_factory=lambda n: _PoisonedToy(n, episode_limit=8))
    latest = json.loads((tmp_path / "run" / "checkpoints" / "latest.json").read_text())
    weights = load_file(str(tmp_path / "run" / "checkpoints" / latest["dir"] / "weights.safetensors"))
    assert all(torch.isfinite(v).all() for k, v in weights.items() if v.is_floating_point())
    assert (tmp_path / "run" / "diverged.json").exists()


def test_type_policies_of_an_stsr_run_and_refusal_for_baselines(tmp_path: Path) -> None:
    train(_config(tmp_path / "stsr", budget=600), env_factory=_toy)
    policies = load_type_policies(tmp_path / "stsr")
    meta = load_policy_metadata(tmp_path / "stsr")
    assert set(policies) == {"scout", "medic"}
    assert meta.hidden_size == 64
    assert meta.action_names["medic"] == ("no_op", "act_1", "act_2")
    q, hidden = policies["medic"](torch.zeros(5, 4), torch.zeros(5, 3), torch.zeros(5, meta.hidden_size))
    assert q.shape == (5, 3)
    assert hidden.shape == (5, 64)
    train(_config(tmp_path / "qmix", method="qmix", budget=600), env_factory=_toy)
    with pytest.raises(PolicyInterfaceError, match=r"method='qmix', which has no per-type policy"):
        load_type_policies(tmp_path / "qmix")


def test_a_failed_background_checkpoint_write_is_reported(tmp_path: Path) -> None:
    blocked = tmp_path / "not_a_dir"
    blocked.write_text("a file where the checkpoint folder should go\n")
    saver = CheckpointWriter()
    saver.submit(prepare_checkpoint(blocked, 7, {"m": torch.nn.Linear(2, 2)}, {}, {"k": 1}))
    with pytest.raises(CheckpointError, match=r"writing checkpoint .*not_a_dir/step_000000007 failed"):
        saver.wait()
    saver.wait()  # reported once; the writer is usable again


def test_a_run_written_before_input_normalisation_still_loads_as_it_was_trained(tmp_path: Path) -> None:
    run = tmp_path / "run"
    config = _config(run, budget=800)
    config.normalization.scale_reward = config.normalization.observations = config.normalization.state = False
    config.intrinsic.relative_to_reward = False
    train(config, env_factory=_toy)
    obs = torch.randn(5, 5) * 4.0 + 2.0  # scout observations (size 5), far from unit scale
    policy = load_type_policies(run)["scout"]
    q_before, _ = policy(obs, torch.zeros(5, 4), torch.zeros(5, config.network.hidden_size))
    # strip everything issue 11 added, as a checkpoint written before it looks
    saved = json.loads((run / "config.json").read_text())
    del saved["normalization"], saved["intrinsic"]["relative_to_reward"]
    (run / "config.json").write_text(json.dumps(saved))
    directory = run / "checkpoints" / json.loads((run / "checkpoints" / "latest.json").read_text())["dir"]
    weights = load_file(str(directory / "weights.safetensors"))
    added = ("obs_normalizers.", "state_normalizer.", "forward_model.reward_scale")
    kept = {k: v for k, v in weights.items() if not any(a in k for a in added)}
    save_file(kept, str(directory / "weights.safetensors"))
    old = load_config(run / "config.json")
    assert (old.normalization.scale_reward, old.normalization.observations, old.normalization.state) == (False,) * 3
    assert old.intrinsic.relative_to_reward is False
    q_after, _ = load_type_policies(run)["scout"](obs, torch.zeros(5, 4), torch.zeros(5, config.network.hidden_size))
    assert torch.equal(q_before, q_after)


def test_the_reward_scale_is_fixed_after_its_warm_up(tmp_path: Path) -> None:
    short, long = _config(tmp_path / "short", budget=800), _config(tmp_path / "long", budget=1600)
    for config in (short, long):
        config.normalization.reward_scale_steps = 300
        train(config, env_factory=_toy)
    fixed = _final_state(tmp_path / "short")["reward_scale"]
    assert 0 < fixed["count"] < 800  # episodes seen before 300 env steps, not all of them
    assert _final_state(tmp_path / "long")["reward_scale"] == fixed  # nothing more after the warm-up
    never_fixed = _config(tmp_path / "never", budget=800)
    never_fixed.normalization.reward_scale_steps = 0
    train(never_fixed, env_factory=_toy)
    assert _final_state(tmp_path / "never")["reward_scale"]["count"] > fixed["count"]


def _best_row(run: Path) -> dict[str, str]:
    """The eval.csv row with the highest win rate, then return; the earliest of equals (a later tie is not better)."""
    rows = read_csv(run / "eval.csv")
    best = rows[0]
    for row in rows[1:]:
        if (float(row["test_win_rate"]), float(row["test_return"])) > (
            float(best["test_win_rate"]),
            float(best["test_return"]),
        ):
            best = row
    return best


def test_the_best_evaluation_is_kept_and_plays_and_exports_as_it_was_evaluated(tmp_path: Path) -> None:
    from stsr_train.robots.export import export_run
    from stsr_train.running.evaluation import evaluate_run

    # the external-env path: the scenario is an import path that make_env builds, as a user's own env would be
    config = _config(tmp_path / "run", budget=2000)
    config.scenario = "tests.helpers.toy_env:make_toy_env"
    config.env_kwargs = {"builds": "team_env", "episode_limit": 8}
    result = train(config)
    run = tmp_path / "run"
    row = _best_row(run)
    # this seed's curve reaches its best before the end (later evaluations only tie it): the selection is tested,
    # not just the last evaluation; if the toy's curve ever changes, pick a budget where that holds again
    assert int(row["env_step"]) < result.env_steps, read_csv(run / "eval.csv")
    pointer = json.loads((run / "checkpoints" / "best.json").read_text())
    assert pointer["env_step"] == int(row["env_step"])
    logged = (float(row["test_win_rate"]), float(row["test_return"]))  # eval.csv keeps 6 significant digits
    assert (pointer["win_rate"], pointer["mean_return"]) == pytest.approx(logged, rel=1e-5)
    assert [p.name for p in (run / "checkpoints").glob("best_*")] == [pointer["dir"]]  # older best ones removed
    final = json.loads((run / "final_eval.json").read_text())
    assert final["best_eval"]["env_step"] == pointer["env_step"]
    best_agent = load_file(str(run / "checkpoints" / pointer["dir"] / "weights.safetensors"))
    assert not all(torch.equal(best_agent[k], v) for k, v in _final_weights(run).items() if k.startswith("agent."))

    # the kept networks are the evaluated ones: the same seeds give the eval.csv row back exactly
    played = evaluate_run(run, episodes=8, seed=config.eval_seed, best=True, trust_run=True)
    assert (played["win_rate"], played["mean_return"]) == (pointer["win_rate"], pointer["mean_return"])
    assert played["step"] == pointer["env_step"]
    assert played["checkpoint"] == "best"

    out = export_run(run, tmp_path / "export", best=True)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["source_step"] == pointer["env_step"]
    assert manifest["extras"]["best_eval"]["env_step"] == pointer["env_step"]


def test_a_new_best_checkpoint_drops_the_older_one_and_a_damaged_one_is_refused(tmp_path: Path) -> None:
    from stsr_train.running.checkpoint import BestEvaluation, best_checkpoint, write_best

    root = tmp_path / "checkpoints"
    module = torch.nn.Linear(2, 1)
    write_best(root, {"agent": module}, BestEvaluation(100, 0.5, 3.0, 8))
    write_best(root, {"agent": module}, BestEvaluation(200, 0.5, 4.0, 8))
    found = best_checkpoint(root)
    assert found is not None
    assert found[1].env_step == 200
    assert found[0].name == "best_000000200"
    assert sorted(p.name for p in root.glob("best_*")) == ["best_000000200"]
    assert BestEvaluation(300, 0.75, 0.0, 8).key() > found[1].key()  # a higher win rate beats any return
    (found[0] / "weights.safetensors").unlink()
    with pytest.raises(CheckpointError, match=r"best.json names 'best_000000200'.*delete best.json"):
        best_checkpoint(root)


def test_syncing_the_best_to_a_checkpoints_record_removes_the_later_ones(tmp_path: Path) -> None:
    from stsr_train.running.checkpoint import BestEvaluation, best_checkpoint, sync_best, write_best

    root, module = tmp_path / "checkpoints", {"agent": torch.nn.Linear(2, 1)}
    recorded, later = BestEvaluation(100, 0.5, 3.0, 8), BestEvaluation(200, 1.0, 5.0, 8)
    write_best(root, module, recorded)
    write_best(root, module, later, keep=recorded.env_step)  # the checkpoint on disk still records step 100
    assert sorted(p.name for p in root.glob("best_*")) == ["best_000000100", "best_000000200"]
    assert sync_best(root, recorded)
    found = best_checkpoint(root)
    assert found is not None
    assert found[1] == recorded
    assert [p.name for p in root.glob("best_*")] == ["best_000000100"]
    assert not sync_best(root, later)  # its directory is gone: nothing is kept, and the caller is told
    assert best_checkpoint(root) is None
    assert not list(root.glob("best_*"))
    assert sync_best(root, None)


def test_best_is_refused_with_what_to_do_where_there_is_none_or_a_step_is_also_given(tmp_path: Path) -> None:
    from stsr_train.running.run_dir import load_run

    train(_config(tmp_path / "run", budget=800), env_factory=_toy)
    run = tmp_path / "run"
    with pytest.raises(CheckpointError, match=r"step=.* and best=True name two checkpoints"):
        load_run(run, 800, best=True)
    (run / "checkpoints" / "best.json").unlink()  # as a run trained before the trainer kept a best checkpoint
    with pytest.raises(CheckpointError, match=r"no best checkpoint \(no checkpoints/best.json\).*--step N"):
        load_run(run, best=True)
