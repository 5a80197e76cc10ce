"""The method: agent networks, mixers, the forward model and its intrinsic rewards, the replay buffer, the learner."""
