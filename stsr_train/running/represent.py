"""Paper Fig. 8: the two branches of the common representation, projected to 2D and coloured by agent type.

The RL branch is the agent's shared layer fed (obs, last action); the predictor branch is the forward model's shared
layer fed (obs, action taken). Both are read on greedy episodes of the trained policy. How well types separate is the
silhouette score (euclidean, in numpy) over type labels, in the full latent space and in the 2D projection.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from stsr_train.envs import make_env
from stsr_train.errors import ConfigError
from stsr_train.method._batch_ops import active_agents, last_action_onehot, onehot_actions
from stsr_train.method.replay_buffer import EpisodeBatch
from stsr_train.running.rollout import run_episodes
from stsr_train.running.run_dir import load_run, scenario_to_play

__all__ = ["RepresentationReport", "pca_2d", "represent_run", "silhouette_score"]

F64 = npt.NDArray[np.float64]


def pca_2d(points: F64) -> F64:
    """Project onto the two leading principal components."""
    centred = points - points.mean(axis=0, keepdims=True)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    projected: F64 = centred @ vt[:2].T
    return projected


def silhouette_score(points: F64, labels: npt.NDArray[np.int64]) -> float:
    """Mean silhouette (b - a) / max(a, b) over points; needs at least two labels (else nan).

    >>> float(round(silhouette_score(np.array([[0.0], [0.1], [5.0], [5.1]]), np.array([0, 0, 1, 1])), 3))
    0.98
    """
    unique = np.unique(labels)
    if len(unique) < 2:
        return float("nan")
    sq = (points * points).sum(axis=1)
    distance = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * points @ points.T, 0.0))
    own = np.zeros(len(points))
    nearest_other = np.full(len(points), np.inf)
    for label in unique:
        members = labels == label
        count = members.sum()
        mean_to = distance[:, members].sum(axis=1)
        own = np.where(members, mean_to / max(count - 1, 1), own)
        nearest_other = np.where(members, nearest_other, np.minimum(nearest_other, mean_to / count))
    singleton = np.array([(labels == lab).sum() == 1 for lab in labels])
    score = (nearest_other - own) / np.maximum(np.maximum(own, nearest_other), 1e-12)
    return float(np.where(singleton, 0.0, score).mean())


@dataclass
class RepresentationReport:
    run_dir: str
    step: int
    points: int
    silhouette_rl: float
    silhouette_predictor: float
    silhouette_rl_2d: float
    silhouette_predictor_2d: float
    spread_rl: float
    spread_predictor: float
    png: str
    silhouette_decoded: float
    """Silhouette of the decoder's features once z is in (each agent given its type's mean z): with the type
    bottleneck the decoder's other inputs hide the type, so this is where Fig. 8's type clusters are read."""
    silhouette_decoded_2d: float
    spread_decoded: float


def represent_run(
    run_dir: Path,
    out_dir: Path,
    *,
    episodes: int = 8,
    max_points: int = 2000,
    step: int | None = None,
    seed: int = 0,
    trust_run: bool = False,
) -> RepresentationReport:
    run = load_run(run_dir, step)
    scenario = scenario_to_play(run, None, trust_run=trust_run)
    forward_model = run.learner.forward_model
    if forward_model is None:
        raise ConfigError(
            f"run {str(run_dir)!r} has method={run.config.method!r}, which has no forward model and so no predictor "
            "branch; the representation plot needs an STSR run (--method stsr)"
        )
    env = make_env(scenario, episodes, run.config.env_kwargs)
    result = run_episodes(
        env, run.learner.agent, [run.config.eval_seed + k for k in range(episodes)], 0.0, np.random.default_rng(seed)
    )
    batch = EpisodeBatch.from_arrays(result.episodes)
    spec = run.spec
    with torch.no_grad():
        obs = {k: v[:, :-1] for k, v in batch.obs.items()}
        previous = {k: v[:, :-1] for k, v in last_action_onehot(spec, batch.actions).items()}
        rl = run.learner.agent.representation(obs, previous)  # (M, T, N, latent)
        actions = onehot_actions(spec, batch.actions)
        predictor = forward_model.representation(obs, actions)
        type_z = forward_model.type_latents()[forward_model.agent_type]  # (N, z): each agent its type's mean z
        context = forward_model.context(obs, actions)
        decoded = forward_model.decoded_features(context, type_z.expand(*context.shape[:-1], -1))
    valid = (active_agents(spec, {k: v[:, :-1] for k, v in batch.avail.items()}) & batch.filled.unsqueeze(-1)).numpy()
    type_of_slot = np.array([i for i, t in enumerate(spec.types) for _ in range(t.n_agents)])
    labels = np.broadcast_to(type_of_slot, valid.shape)[valid]
    rl_points, predictor_points = rl.numpy()[valid].astype(np.float64), predictor.numpy()[valid].astype(np.float64)
    decoded_points = decoded.numpy()[valid].astype(np.float64)
    rng = np.random.default_rng(seed)
    if len(labels) > max_points:
        keep = np.sort(rng.choice(len(labels), max_points, replace=False))
        labels, rl_points, predictor_points = labels[keep], rl_points[keep], predictor_points[keep]
        decoded_points = decoded_points[keep]
    rl_2d, predictor_2d = pca_2d(rl_points), pca_2d(predictor_points)
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / "representation.png"
    report = RepresentationReport(
        run_dir=str(run_dir),
        step=run.step,
        points=len(labels),
        silhouette_rl=silhouette_score(rl_points, labels),
        silhouette_predictor=silhouette_score(predictor_points, labels),
        silhouette_rl_2d=silhouette_score(rl_2d, labels),
        silhouette_predictor_2d=silhouette_score(predictor_2d, labels),
        spread_rl=_spread(rl_points, labels),
        spread_predictor=_spread(predictor_points, labels),
        png=str(png),
        silhouette_decoded=silhouette_score(decoded_points, labels),
        silhouette_decoded_2d=silhouette_score(pca_2d(decoded_points), labels),
        spread_decoded=_spread(decoded_points, labels),
    )
    _plot(rl_2d, predictor_2d, labels, [t.name for t in spec.types], report=report, png=png)
    (out_dir / "representation.json").write_text(json.dumps(report.__dict__, indent=1) + "\n")
    return report


def _spread(points: F64, labels: npt.NDArray[np.int64]) -> float:
    """Mean distance to the type's centroid over the overall RMS distance to the mean (lower = denser)."""
    overall = np.sqrt(((points - points.mean(axis=0)) ** 2).sum(axis=1).mean()) + 1e-12
    within = [
        np.linalg.norm(points[labels == k] - points[labels == k].mean(axis=0), axis=1).mean() for k in np.unique(labels)
    ]
    return float(np.mean(within) / overall)


def _plot(
    rl_2d: F64,
    predictor_2d: F64,
    labels: npt.NDArray[np.int64],
    names: list[str],
    *,
    report: RepresentationReport,
    png: Path,
) -> None:
    import matplotlib  # noqa: PLC0415 - matplotlib only when plotting, Agg backend first

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 - matplotlib only when plotting, Agg backend first

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    panels = (
        (rl_2d, f"RL branch (silhouette {report.silhouette_rl:.2f})"),
        (predictor_2d, f"predictor branch (silhouette {report.silhouette_predictor:.2f})"),
    )
    for ax, (points, title) in zip(axes, panels, strict=True):
        for k, name in enumerate(names):
            members = labels == k
            ax.scatter(points[members, 0], points[members, 1], s=6, alpha=0.6, label=name)
        ax.set(title=title, xlabel="PC 1", ylabel="PC 2")
        ax.legend(markerscale=3, fontsize=8)
    fig.suptitle(f"common representation, step {report.step}, {report.points} agent-steps")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
