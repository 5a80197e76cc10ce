"""Trainer flags of the tiny runs the CLI tests train (seconds each: a few episodes, batches of 4, two pretraining
updates), stated once."""

from __future__ import annotations

SMALL_LEARNER = (
    "--no-progress",
    "--learner.batch-size",
    "4",
    "--forward-model.pretrain-episodes",
    "4",
    "--forward-model.pretrain-updates",
    "2",
)
"""A learner and forward model small enough that a run of a few hundred env steps updates at all."""

TINY_1S1Z = (
    "--scenario",
    "1s1z_vs_1z",
    "--num-worlds",
    "4",
    "--eval-interval-steps",
    "300",
    "--eval-episodes",
    "2",
    "--checkpoint-interval-steps",
    "300",
    *SMALL_LEARNER,
)
"""The smallest map with two types, evaluated and checkpointed every 300 env steps (give --budget-steps)."""
