"""Running the method: the training loop, batched rollouts, greedy evaluation, checkpoints and the run directory."""
