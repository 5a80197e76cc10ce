"""The device choice (`TrainConfig.device`, `eval --device`): resolution, the refusal of cuda without a GPU, resume and
evaluation on another device, and every learner tensor on the configured device.

This machine has no GPU. The CPU paths run for real; `torch.cuda.is_available` is replaced only to reach the branches
of `resolve_device` that depend on it, and the `meta` device (tensors without data, which refuse to meet tensors of
another device as CUDA ones do) stands for a second device where the learner's placement is checked.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from stsr_train.cli import main as cli_main
from stsr_train.cli.train import config_from_args
from stsr_train.config import TrainConfig, resolve_device
from stsr_train.errors import ConfigError
from stsr_train.method._batch_ops import last_action_onehot
from stsr_train.method.forward_model import Transitions
from stsr_train.method.learner import Learner, td_lambda_targets
from stsr_train.method.replay_buffer import EpisodeBuffer
from stsr_train.robots.export import export_run
from stsr_train.running.evaluation import evaluate_run
from stsr_train.running.rollout import run_episodes
from stsr_train.running.trainer import train
from tests.helpers.toy_env import ToyTeamEnv
from tests.unit.test_train_trainer import _config, _final_weights, _InterruptedToy, _toy

pytestmark = pytest.mark.slow  # real training runs on both devices: make test-fast skips this file

_TOY = "tests.helpers.toy_env:make_toy_env"
_NO_GPU = pytest.mark.skipif(torch.cuda.is_available(), reason="checks the behaviour of a machine without CUDA")


# ----- resolution -----
def test_cpu_is_the_default_and_resolves_to_the_cpu() -> None:
    assert TrainConfig().device == "cpu"
    assert resolve_device("cpu") == torch.device("cpu")


@_NO_GPU
def test_auto_takes_the_cpu_on_a_machine_without_cuda() -> None:
    assert resolve_device("auto") == torch.device("cpu")


def test_auto_takes_cuda_where_torch_sees_a_gpu(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda") == torch.device("cuda")


def test_cuda_without_a_gpu_is_refused_with_what_to_do(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=r"device='cuda' needs a CUDA GPU.*use --device cpu, or --device auto"):
        resolve_device("cuda")


def test_an_unknown_device_is_refused_by_name() -> None:
    with pytest.raises(ConfigError, match=r"device='gpu' is not allowed; choose one of cpu, cuda, auto"):
        TrainConfig(device="gpu").validate()  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"device='cuda:0' is not allowed"):
        resolve_device("cuda:0")


def test_the_train_flag_sets_the_device() -> None:
    assert config_from_args(["--device", "auto"]).device == "auto"
    assert config_from_args([]).device == "cpu"


@_NO_GPU
def test_training_on_cuda_without_a_gpu_stops_before_writing_anything(tmp_path: Path) -> None:
    config = _config(tmp_path / "run")
    config.device = "cuda"
    with pytest.raises(ConfigError, match=r"device='cuda' needs a CUDA GPU"):
        train(config, env_factory=_toy)
    assert not (tmp_path / "run").exists()


# ----- checkpoints across devices -----
def _evaluable_run(run: Path) -> Path:
    """A short CPU run whose config lets `evaluate_run` build the same toy team from `_TOY`."""
    config = _config(run, budget=400)
    config.env_kwargs = {"builds": "team_env", "episode_limit": 8}  # what make_env needs; env_factory ignores it
    train(config, env_factory=_toy)
    return run


def test_a_cpu_run_resumed_with_device_auto_stays_bit_identical(tmp_path: Path) -> None:
    _InterruptedToy.steps, _InterruptedToy.limit = 0, -1
    whole = train(_config(tmp_path / "whole", budget=1600), env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    _InterruptedToy.steps, _InterruptedToy.limit = 0, int(0.7 * _InterruptedToy.steps)
    with pytest.raises(KeyboardInterrupt):
        train(_config(tmp_path / "cut", budget=1600), env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    on_auto = _config(tmp_path / "cut", budget=1600)
    on_auto.device = "auto"  # a run-time choice: allowed to differ from the interrupted run's
    resumed = train(on_auto, env_factory=_toy)
    assert resumed.resumed_from is not None
    assert 0 < resumed.resumed_from < 1600
    a, b = _final_weights(tmp_path / "whole"), _final_weights(tmp_path / "cut")
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])]
    assert resumed.final_eval.as_dict() == whole.final_eval.as_dict()
    assert json.loads((tmp_path / "cut" / "final_eval.json").read_text())["device"] == str(resolve_device("auto"))


def test_a_run_trained_on_a_gpu_evaluates_and_exports_on_the_cpu(tmp_path: Path) -> None:
    run = _evaluable_run(tmp_path / "run")
    config_path = run / "config.json"
    trained_on_cpu = evaluate_run(run, scenario=_TOY, episodes=4)
    # what a GPU machine writes: config.json says cuda; the checkpoint is CPU tensors either way
    config_path.write_text(config_path.read_text().replace('"device": "cpu"', '"device": "cuda"'))
    assert json.loads(config_path.read_text())["device"] == "cuda"
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())["dir"]
    assert {t.device for t in load_file(str(run / "checkpoints" / latest / "weights.safetensors")).values()} == {
        torch.device("cpu")
    }
    for device in ("cpu", "auto"):
        result = evaluate_run(run, scenario=_TOY, episodes=4, device=device)
        assert result["device"] == str(resolve_device(device))
        assert {k: v for k, v in result.items() if k != "device"} == {
            k: v for k, v in trained_on_cpu.items() if k != "device"
        }
    assert (export_run(run, tmp_path / "export") / "manifest.json").is_file()


@_NO_GPU
def test_eval_on_cuda_without_a_gpu_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _evaluable_run(tmp_path / "run")
    code = cli_main(["eval", str(run), "--scenario", _TOY, "--episodes", "2", "--device", "cuda"])
    assert code != 0
    assert "device='cuda' needs a CUDA GPU" in capsys.readouterr().err
    assert cli_main(["eval", str(run), "--scenario", _TOY, "--episodes", "2", "--device", "auto"]) == 0


# ----- where the learner's tensors are -----
def _toy_buffer() -> tuple[ToyTeamEnv, EpisodeBuffer]:
    env = ToyTeamEnv(8, episode_limit=6)
    buffer = EpisodeBuffer(env.spec, 16)
    buffer.insert(run_episodes(env, None, list(range(8)), 1.0, np.random.default_rng(0)).episodes)
    return env, buffer


def _learner_tensors(learner: Learner) -> dict[str, torch.device]:
    out = {}
    for name, module in learner.modules().items():
        for key, value in [*module.named_parameters(), *module.named_buffers()]:
            out[f"{name}.{key}"] = value.device
    for name, optimizer in learner.optimizers().items():
        for index, group in enumerate(optimizer.param_groups):
            for k, p in enumerate(group["params"]):
                out[f"{name}.group{index}.param{k}"] = p.device
    return out


def test_a_cpu_learner_trains_on_the_cpu() -> None:
    env, buffer = _toy_buffer()
    config = TrainConfig(scenario="toy", method="stsr").validate()
    learner = Learner(env.spec, config, resolve_device(config.device))
    learner.train_step(buffer.sample(8, np.random.default_rng(0)), 0)
    assert set(_learner_tensors(learner).values()) == {torch.device("cpu")}
    assert all(s["exp_avg"].device == torch.device("cpu") for s in learner.optimizer.state.values())


@pytest.mark.parametrize("method", ["stsr", "qmix", "vdn", "iql"])
def test_every_learner_tensor_and_the_update_s_forward_passes_are_on_the_learner_s_device(method: str) -> None:
    """On `meta` (a device other than the host's) every module, buffer and optimised parameter is there, a replay
    batch moves there, and each forward pass of the update (agent and target unrolls from the initial hidden state,
    state normaliser, mixer and p_i^m, Eq. 1, TD(lambda)) runs there: a tensor made on the host inside any of them
    would raise, as it would on a GPU. Not checkable on meta, which has no data: the update's read-outs (float(loss))
    and the intrinsic rewards of Eqs. 2-3 (their per-type counts, bincount, depend on data)."""
    env, buffer = _toy_buffer()
    meta = torch.device("meta")
    config = TrainConfig(scenario="toy", method=method).validate()  # type: ignore[arg-type]
    learner = Learner(env.spec, config, meta)
    placed = _learner_tensors(learner)
    assert placed
    assert set(placed.values()) == {meta}, {k: v for k, v in placed.items() if v != meta}

    batch = buffer.sample(8, np.random.default_rng(0)).to(meta)
    assert {t.device for t in [*batch.obs.values(), *batch.actions.values(), batch.state, batch.filled]} == {meta}
    rows = batch.batch_size
    state = learner.state_normalizer(batch.state)
    last_action = last_action_onehot(env.spec, batch.actions)
    q_values, _ = learner.agent(batch.obs, last_action, learner.agent.initial_hidden(rows))
    target_q, _ = learner.target_agent(batch.obs, last_action, learner.target_agent.initial_hidden(rows))
    outputs = [state, *q_values.values(), *target_q.values()]
    if learner.mixer is not None and learner.target_mixer is not None:
        agent_qs = torch.zeros(rows, batch.max_steps, env.spec.n_agents, device=meta)
        mixed = learner.mixer(agent_qs, state[:, :-1])
        weights = learner.mixer.agent_weights(state[:, :-1])
        outputs += [mixed, weights, learner.target_mixer(agent_qs, state[:, 1:])]
        outputs.append(
            td_lambda_targets(
                reward=batch.reward.unsqueeze(-1),
                terminated=batch.terminated.unsqueeze(-1),
                filled=batch.filled.float().unsqueeze(-1),
                next_values=mixed,
                gamma=0.99,
                td_lambda=0.6,
            )
        )
    if learner.forward_model is not None:
        data = Transitions.from_batch(env.spec, batch)
        # (select_rows, not sample_steps: meta cannot count the valid rows that sample_steps draws from)
        loss = learner.forward_model.loss(data.select_rows(torch.arange(16, device=meta)))
        outputs += [loss.total, *learner.forward_model.encode()]
    assert {t.device for t in outputs} == {meta}
