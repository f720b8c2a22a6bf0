"""The env step is its public phases in order, captured as one graph."""

from __future__ import annotations

import torch

from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.sim.worlds import SimConfig


def test_the_captured_step_is_its_phases_in_order(bank_report):
  """Two envs from the same seed: one steps through its captured graph, the other calls the
  phases by hand. Their states, rewards and observations stay equal, step after step."""
  cfg = EnvConfig(sim=SimConfig(num_envs=4, device="cpu", seed=5))
  graph, by_hand = ApricotEnv(cfg, bank_report.bank), ApricotEnv(cfg, bank_report.bank)
  assert list(by_hand.phases()) == ["apply_actions", "physics", "task", "episode"]
  gen = torch.Generator().manual_seed(0)
  for _ in range(4):
    actions = torch.rand(4, graph.num_actions, generator=gen) * 2 - 1
    graph.step(actions)
    by_hand.actions_buf.copy_(actions)
    for phase in by_hand.phases().values():
      phase()
    for name in ("rewards", "dones", "stage", "history", "privileged"):
      assert torch.equal(getattr(graph, name), getattr(by_hand, name)), name
    assert torch.equal(graph.sim.qpos, by_hand.sim.qpos)
  assert graph.rng_counter == by_hand.rng_counter > 0


def test_rng_counter_round_trips(bank_report):
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=2, device="cpu")), bank_report.bank)
  env.rng_counter = 41
  assert env.rng_counter == 41
