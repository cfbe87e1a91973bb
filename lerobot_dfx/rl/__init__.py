"""The online RL machinery shared by every algorithm: the fleet collector, replay buffer, n-step rows, the training
loop, checkpoints, distributed fleets and episode rollouts."""
