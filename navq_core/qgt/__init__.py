"""Ground-truth Q-features (paper Eq. 1-4): exact shortest-path policy, random-policy
ablation, and the per-source reference DP used as a benchmark baseline."""

from navq_core.qgt.random_policy import q_features_random, random_rollout_coefficients
from navq_core.qgt.reference import q_features_reference
from navq_core.qgt.shortest_path import EdgeQ, feasible_edges, q_features, rollout_coefficients

__all__ = [
    "EdgeQ",
    "feasible_edges",
    "q_features",
    "q_features_random",
    "q_features_reference",
    "random_rollout_coefficients",
    "rollout_coefficients",
]
