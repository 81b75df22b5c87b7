"""Models in plain PyTorch, one module per model: the Q-model and the NavQ / DUET agent."""
