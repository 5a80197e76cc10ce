"""The compact replay buffer against the padded one it replaced: same batches, same runs, bit for bit.

`PaddedEpisodeBuffer` (tests/helpers/padded_buffer.py) is the padded buffer of commit 87e2762, kept verbatim for this
test and bench/bench_buffer.py only. Both run in the same process rather than against committed numbers, because the
same code and seed give different float rounding on another CPU (README: an AVX-512 machine): expectations written on
one machine would fail on the next, while two layouts on one machine must agree exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import torch
from safetensors.torch import load_file

from stsr_ros.contract import TeamSpec
from stsr_train.config import TrainConfig
from stsr_train.errors import ReplayBufferError
from stsr_train.method.replay_buffer import EpisodeArrays, EpisodeBatch, EpisodeBuffer, _RowPool, action_dtype
from stsr_train.running import trainer
from stsr_train.running.rollout import run_episodes
from stsr_train.running.run_logs import read_csv
from tests.helpers.padded_buffer import PaddedEpisodeBuffer
from tests.helpers.toy_env import ToyTeamEnv


def _toy(num_worlds: int) -> ToyTeamEnv:
    # win_streak=1: random play wins early in some worlds, so episodes of one rollout differ in length and the
    # padded buffer holds what the env returned for finished worlds past their end (never zeros here)
    return ToyTeamEnv(num_worlds, episode_limit=8, win_streak=1)


def _rollouts(env: ToyTeamEnv, count: int, seed: int = 0) -> list[EpisodeArrays]:
    rng = np.random.default_rng(seed)
    worlds = env.num_worlds
    return [run_episodes(env, None, list(range(k * worlds, (k + 1) * worlds)), 1.0, rng).episodes for k in range(count)]


def _assert_same_batch(a: EpisodeBatch, b: EpisodeBatch) -> None:
    for field in ("obs", "avail", "actions"):
        left, right = getattr(a, field), getattr(b, field)
        assert left.keys() == right.keys()
        for name in left:
            assert left[name].dtype == right[name].dtype, (field, name)
            assert torch.equal(left[name], right[name]), (field, name)
    for field in ("state", "reward", "terminated", "filled"):
        left, right = getattr(a, field), getattr(b, field)
        assert left.dtype == right.dtype, field
        assert torch.equal(left, right), field


def _played_part(batch: EpisodeBatch) -> EpisodeBatch:
    """The batch with everything past each episode's end (step L+1 on for obs-like arrays) set to zero."""
    lengths = batch.filled.sum(dim=1)
    steps = torch.arange(batch.max_steps + 1)
    seen = steps[None, :] <= lengths[:, None]  # (B, L + 1): the played steps and the observation after the last

    def cut(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        return x * rows.reshape(*rows.shape, *([1] * (x.dim() - 2))).to(x.dtype)

    return EpisodeBatch(
        obs={k: cut(v, seen) for k, v in batch.obs.items()},
        avail={k: cut(v, seen) for k, v in batch.avail.items()},
        actions={k: cut(v, batch.filled) for k, v in batch.actions.items()},
        state=cut(batch.state, seen),
        reward=cut(batch.reward, batch.filled),
        terminated=cut(batch.terminated, batch.filled),
        filled=batch.filled,
    )


def test_batches_are_the_padded_buffers_with_zeros_past_each_episodes_end() -> None:
    env = _toy(8)
    compact, padded = EpisodeBuffer(env.spec, 20), PaddedEpisodeBuffer(env.spec, 20)
    for episodes in _rollouts(env, 4):  # 32 episodes into 20 slots: the ring wraps
        compact.insert(episodes)
        padded.insert(episodes)
    lengths = padded.storage.filled.sum(axis=1)
    assert len(set(lengths.tolist())) > 1
    past_end = np.arange(9)[None, :] > lengths[:, None]
    assert padded.storage.obs["scout"][past_end].any()  # the padded buffer holds non-zero junk there
    for seed in range(5):
        new, old = compact.sample(10, np.random.default_rng(seed)), padded.sample(10, np.random.default_rng(seed))
        assert not torch.equal(new.obs["scout"], old.obs["scout"])
        _assert_same_batch(new, _played_part(old))
    # what the padded buffer gave after a resume (its snapshot keeps no junk either): equal to the last tensor
    restored = PaddedEpisodeBuffer(env.spec, 20)
    restored.load_state_tensors(padded.state_tensors())
    _assert_same_batch(compact.sample(10, np.random.default_rng(7)), restored.sample(10, np.random.default_rng(7)))


def test_every_stored_episode_stays_exact_while_the_rows_wrap_many_times() -> None:
    """The row rings of 22 episodes at the limit wrap every ~40 short episodes: 200 inserts wrap them ~5 times."""
    env = _toy(8)
    compact, padded = EpisodeBuffer(env.spec, 20), PaddedEpisodeBuffer(env.spec, 20)
    every = list(range(20))
    placed = 0
    for episodes in _rollouts(env, 25, seed=4):
        compact.insert(episodes)
        padded.insert(episodes)
        placed += int((episodes.lengths + 1).sum())
        _assert_same_batch(compact.batch_of(every[: len(compact)]), _played_part(_padded_batch(padded, len(compact))))
    assert placed > 3 * compact._obs_ring.size  # the rows went round the ring more than three times


def _padded_batch(padded: PaddedEpisodeBuffer, size: int) -> EpisodeBatch:
    return EpisodeBatch.from_arrays(padded.storage, np.arange(size))


def test_a_released_page_reads_zeros_and_a_page_with_a_live_row_is_kept() -> None:
    pool = _RowPool(64, (256,), np.dtype(np.float32))  # one 1 KiB row: four rows a 4 KiB page
    pool.rows[:64] = 1.0
    pool.release(0, 6, 0)  # rows 0-5 are dead: the first page (rows 0-3) goes, the second holds live rows 6-7
    assert not pool.rows[:4].any()
    assert pool.rows[4:64].all()
    pool.release(6, 13, 5)  # rows 5-12 are dead, row 4 lives: only the third page (rows 8-11) goes
    assert pool.rows[4:8].all()
    assert not pool.rows[8:12].any()
    assert pool.rows[12:64].all()
    assert not pool.rows[pool.zero_row].any()


def test_snapshots_of_either_layout_load_in_the_other() -> None:
    env = _toy(8)
    compact, padded = EpisodeBuffer(env.spec, 20), PaddedEpisodeBuffer(env.spec, 20)
    for episodes in _rollouts(env, 3):
        compact.insert(episodes)
        padded.insert(episodes)
    new_snapshot, old_snapshot = compact.state_tensors(), padded.state_tensors()
    assert new_snapshot.keys() == old_snapshot.keys()
    for key in new_snapshot:
        assert new_snapshot[key].dtype == old_snapshot[key].dtype, key
        assert torch.equal(new_snapshot[key], old_snapshot[key]), key
    from_old = EpisodeBuffer(env.spec, 20)
    from_old.load_state_tensors(old_snapshot)
    assert (len(from_old), from_old._next) == (20, 4)
    _assert_same_batch(from_old.sample(12, np.random.default_rng(3)), compact.sample(12, np.random.default_rng(3)))
    for episodes in _rollouts(env, 8, seed=9):  # evictions after a restore: the rows go round the ring again
        from_old.insert(episodes)
        compact.insert(episodes)
        _assert_same_batch(from_old.batch_of(list(range(20))), compact.batch_of(list(range(20))))


def _floor_bytes(spec: TeamSpec, lengths: npt.NDArray[np.int64]) -> int:
    """The played steps at the smallest exact dtypes: float32 obs/state and bool avail at L+1 rows, actions in one
    byte (the toy's types have < 256 actions) and float32 reward at L rows, plus length, terminated and won."""
    per_obs_row = sum(t.n_agents * (4 * t.obs_size + t.n_actions) for t in spec.types) + 4 * spec.state_size
    per_step = sum(t.n_agents for t in spec.types) + 4
    return int(sum((length + 1) * per_obs_row + length * per_step + 6 for length in lengths))


def test_the_buffer_holds_the_played_steps_only_at_the_smallest_exact_dtypes() -> None:
    env = _toy(8)
    buffer = EpisodeBuffer(env.spec, 16)
    lengths = []
    for episodes in _rollouts(env, 2):
        buffer.insert(episodes)
        lengths += episodes.lengths.tolist()
    floor = _floor_bytes(env.spec, np.array(lengths))
    assert buffer.nbytes == floor - 6 * len(lengths) + 26 * 16  # the floor's scalars are the slots' bookkeeping
    assert [action_dtype(n) for n in (5, 256, 257)] == [np.uint8, np.uint8, np.uint16]
    assert buffer.sample(4, np.random.default_rng(0)).actions["scout"].dtype == torch.int64


def test_episodes_the_buffer_cannot_store_exactly_are_refused() -> None:
    env = _toy(4)
    (episodes,) = _rollouts(env, 1)
    buffer = EpisodeBuffer(env.spec, 8)
    gap = EpisodeArrays(**{**episodes.__dict__, "filled": episodes.filled.copy()})
    gap.filled[0, 1] = False
    with pytest.raises(ReplayBufferError, match=r"episode 0 has filled=\[1, 0, .*the played steps must come first"):
        buffer.insert(gap)
    early = EpisodeArrays(**{**episodes.__dict__, "terminated": episodes.terminated.copy()})
    early.terminated[1, 0] = True
    with pytest.raises(ReplayBufferError, match=r"episode 1 has terminated=\[1, .*can end only at the last played"):
        buffer.insert(early)
    wrong = EpisodeArrays(**{**episodes.__dict__, "actions": {k: v.copy() for k, v in episodes.actions.items()}})
    wrong.actions["scout"][2, 0, 1] = 300
    with pytest.raises(ReplayBufferError, match=r"type 'scout' played action 300, outside 0\.\.3 \(its n_actions=4\)"):
        buffer.insert(wrong)
    assert len(buffer) == 0


def _config(run_dir: Path, method: str) -> TrainConfig:
    config = TrainConfig(
        scenario="toy",
        method=method,  # type: ignore[arg-type]
        budget_steps=900,
        seed=3,
        run_dir=str(run_dir),
        num_worlds=8,
        eval_interval_steps=300,
        eval_episodes=8,
        checkpoint_interval_steps=450,
        log_interval_steps=150,
        progress=False,
    )
    config.learner.batch_size = 8
    config.learner.buffer_episodes = 48  # wraps within the run
    config.forward_model.pretrain_episodes = 16
    config.forward_model.pretrain_updates = 5
    return config


def _run_record(run: Path) -> tuple[dict[str, torch.Tensor], list[dict[str, str]], list[dict[str, str]], object]:
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())["dir"]
    weights = load_file(str(run / "checkpoints" / latest / "weights.safetensors"))
    clock = {"wall_s", "steps_per_s"}
    metrics = [{k: v for k, v in row.items() if k not in clock} for row in read_csv(run / "metrics.csv")]
    evals = [{k: v for k, v in row.items() if k not in clock} for row in read_csv(run / "eval.csv")]
    final = json.loads((run / "final_eval.json").read_text())
    return weights, metrics, evals, (final["final_eval"], final["best_eval"], final["updates"])


@pytest.mark.parametrize("method", ["stsr", "qmix"])
def test_a_run_with_the_compact_buffer_is_bit_identical_to_one_with_the_padded(
    tmp_path: Path, method: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    compact = trainer.train(_config(tmp_path / "compact", method), env_factory=_toy)
    with monkeypatch.context() as patch:
        patch.setattr(trainer, "EpisodeBuffer", PaddedEpisodeBuffer)
        padded = trainer.train(_config(tmp_path / "padded", method), env_factory=_toy)
    assert compact.env_steps == padded.env_steps
    new_weights, new_metrics, new_evals, new_final = _run_record(tmp_path / "compact")
    old_weights, old_metrics, old_evals, old_final = _run_record(tmp_path / "padded")
    assert new_weights.keys() == old_weights.keys()
    differing = [k for k in new_weights if not torch.equal(new_weights[k], old_weights[k])]
    assert not differing, differing  # every module, optimiser moment and RNG state
    assert new_metrics == old_metrics  # td_loss, grad_norm, q_tot_mean, ... at every logged row (6 significant digits)
    assert len(new_metrics) >= 5
    assert sum(row["td_loss"] != "" for row in new_metrics) >= 3  # rows with updates were compared
    assert new_evals == old_evals
    assert new_final == old_final
