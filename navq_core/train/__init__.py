"""Training: stage 1 (the Q-model, ``stage1``), the agent stages, checkpoints, DDP plumbing."""
