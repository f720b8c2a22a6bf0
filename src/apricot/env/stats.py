"""Per-episode statistics of the env for logging, kept on the device (no host sync per step)."""

from __future__ import annotations

import torch


class EpisodeStats:
  """Per-episode means of every reward term, success, crossing stage and termination causes,
  kept per world for the last finished episode; logged as means over worlds (no host sync)."""

  def __init__(self, n: int, device, term_names: tuple[str, ...]):
    z = lambda *s: torch.zeros(*s, device=device)  # noqa: E731
    self.term_names = term_names
    self.sum_terms, self.sum_stage, self.steps = z(n, len(term_names)), z(n), z(n)
    self.last_terms, self.last_stage = z(n, len(term_names)), z(n)
    self.max_stage, self.last_max_stage = z(n), z(n)
    self.last_success, self.last_causes = z(n), z(n, 3)
    self.finished = z(n)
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
    self.last_terms = torch.where(d, self.sum_terms / steps.unsqueeze(1), self.last_terms)
    self.last_stage = torch.where(done, self.sum_stage / steps, self.last_stage)
    self.last_max_stage = torch.where(done, self.max_stage, self.last_max_stage)
    self.last_success = torch.where(done, env.success.float(), self.last_success)
    bits = torch.stack([(env.cause & b) != 0 for b in (1, 2, 4)], dim=1).float()
    self.last_causes = torch.where(d, bits, self.last_causes)
    self.finished = torch.maximum(self.finished, done.float())
    self.sum_terms = torch.where(d, 0.0, self.sum_terms)
    self.sum_stage = torch.where(done, 0.0, self.sum_stage)
    self.max_stage = torch.where(done, 0.0, self.max_stage)
    self.steps = torch.where(done, 0.0, self.steps)
    w = self.finished / self.finished.sum().clamp(min=1)
    log = {f"Reward/{name}": (self.last_terms[:, i] * w).sum() for i, name in enumerate(self.term_names)}
    log["Episode/success_rate"] = (self.last_success * w).sum()
    log["Episode/mean_stage"] = (self.last_stage * w).sum()
    log["Episode/highest_stage"] = (self.last_max_stage * w).sum()
    for i, name in enumerate(("dropped", "finger_angle", "roll")):
      log[f"Termination/{name}"] = (self.last_causes[:, i] * w).sum()
    faults = torch.stack([((env.broken & b) != 0).sum() for b in (1, 2)])
    self.faults += faults
    self.faults_total += faults
    log["Episode/stage_now"] = env.stage.float().mean()
    log["Faults/nan_or_blowup_resets"] = faults[0].float()
    log["Faults/overflow_resets"] = faults[1].float()
    return log
