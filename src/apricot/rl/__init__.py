"""Learning: the teacher model, the PPO runner, the student distillation, checkpoints, and
trained policies loaded back from them."""

__all__ = ["checkpoint", "models", "policy", "precision", "run", "student", "train"]
