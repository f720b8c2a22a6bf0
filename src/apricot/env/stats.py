"""Per-episode statistics of the env for logging, kept on the device (no host sync per step).

Each world keeps its last finished episode's per-step means; the logs are means over worlds.
Episodes that started from the task's own bank (start row < own_bank_size) are logged as
`Episode/*` and `Termination/*`, the figures that count; those that started from a curriculum's
archive as `Curriculum/*`. With an archive, every finished episode's outcome is also added to
its start row's counts (`row_episodes`, `row_successes`), which the curriculum reads."""

from __future__ import annotations

import torch

CAUSES = ("dropped", "finger_angle", "roll")
"""env.cause bits 1, 2, 4."""


class EpisodeStats:
  def __init__(self, env):
    n, device = env.num_envs, env.device
    z = lambda *s: torch.zeros(*s, device=device)  # noqa: E731
    self.term_names = env.term_names
    self.own_bank_size = env.own_bank_size
    self.sum_terms, self.sum_stage, self.steps = z(n, len(self.term_names)), z(n), z(n)
    self.last_terms, self.last_stage = z(n, len(self.term_names)), z(n)
    self.max_stage, self.last_max_stage = z(n), z(n)
    self.last_success, self.last_causes = z(n), z(n, len(CAUSES))
    self.finished_own, self.finished_archive = z(n), z(n)
    self.row = env.start_row.to(torch.int64).clone()
    """The start row of each world's current episode."""
    pool = env.own_bank_size + env.archive_capacity
    self.row_episodes, self.row_successes = (z(pool) if env.archive_capacity else None for _ in range(2))
    self.faults = torch.zeros(2, dtype=torch.int64, device=device)
    """Worlds reset for a broken state (NaN / blow-up) and for a buffer overflow, since the runner last read it."""
    self.faults_total = torch.zeros(2, dtype=torch.int64, device=device)

  def update(self, env) -> dict[str, torch.Tensor]:
    # the step's reward and stage belong to the episode that just ended in done worlds
    self.sum_terms += env.terms
    self.sum_stage += env.stage.float()
    self.max_stage = torch.maximum(self.max_stage, env.stage.float())
    self.steps += 1
    done = env.dones.bool()
    d = done.unsqueeze(1)
    steps = self.steps.clamp(min=1)
    success = env.success.bool() & (env.broken == 0)
    self.last_terms = torch.where(d, self.sum_terms / steps.unsqueeze(1), self.last_terms)
    self.last_stage = torch.where(done, self.sum_stage / steps, self.last_stage)
    self.last_max_stage = torch.where(done, self.max_stage, self.last_max_stage)
    self.last_success = torch.where(done, success.float(), self.last_success)
    bits = torch.stack([(env.cause & (1 << i)) != 0 for i in range(len(CAUSES))], dim=1).float()
    self.last_causes = torch.where(d, bits, self.last_causes)
    own = self.row < self.own_bank_size
    self.finished_own = torch.where(done, own.float(), self.finished_own)
    self.finished_archive = torch.where(done, (~own).float(), self.finished_archive)
    if self.row_episodes is not None:
      self.row_episodes.scatter_add_(0, self.row, done.float())
      self.row_successes.scatter_add_(0, self.row, (done & success).float())
    self.row = torch.where(done, env.start_row.to(torch.int64), self.row)
    self.sum_terms = torch.where(d, 0.0, self.sum_terms)
    self.sum_stage = torch.where(done, 0.0, self.sum_stage)
    self.max_stage = torch.where(done, 0.0, self.max_stage)
    self.steps = torch.where(done, 0.0, self.steps)

    w = self.finished_own / self.finished_own.sum().clamp(min=1)
    log = {f"Reward/{name}": (self.last_terms[:, i] * w).sum() for i, name in enumerate(self.term_names)}
    log["Episode/success_rate"] = (self.last_success * w).sum()
    log["Episode/mean_stage"] = (self.last_stage * w).sum()
    log["Episode/highest_stage"] = (self.last_max_stage * w).sum()
    for i, name in enumerate(CAUSES):
      log[f"Termination/{name}"] = (self.last_causes[:, i] * w).sum()
    if self.row_episodes is not None:
      a = self.finished_archive / self.finished_archive.sum().clamp(min=1)
      log["Curriculum/success_rate"] = (self.last_success * a).sum()
      log["Curriculum/mean_stage"] = (self.last_stage * a).sum()
      log["Curriculum/highest_stage"] = (self.last_max_stage * a).sum()
      log["Curriculum/episode_share"] = self.finished_archive.sum() / (self.finished_archive.sum()
                                                                       + self.finished_own.sum()).clamp(min=1)
    faults = torch.stack([((env.broken & b) != 0).sum() for b in (1, 2)])
    self.faults += faults
    self.faults_total += faults
    log["Episode/stage_now"] = env.stage.float().mean()
    log["Faults/nan_or_blowup_resets"] = faults[0].float()
    log["Faults/overflow_resets"] = faults[1].float()
    return log
