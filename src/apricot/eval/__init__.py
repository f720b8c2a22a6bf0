"""Does the skill work: rollouts, chained execution, the half-turn metric, initial worlds for
evaluation, the robustness grid and the comparison of methods."""

__all__ = ["chain", "compare", "grid", "halfturn", "rollout", "starts"]
