"""The learning environment over the batched worlds: its config, the rsl-rl VecEnv and its
captured step, episode statistics, what a task is, and `--set` overrides."""

__all__ = ["config", "overrides", "stats", "task", "vec_env"]
