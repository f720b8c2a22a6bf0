"""The hand-over test: can the three fingers that stay hold a primitive's final state while the
next primitive's crossing finger crosses? One episode of the next primitive from each state, zero
actions (the targets stay where the state put them), that finger colliding with nothing
(`SceneConfig.lifted_finger`); a world that ends early (terminates or blows up) fails it.
`apricot eval` reports it after each primitive; a teacher's same-start evaluation ranks by it."""

from __future__ import annotations

import numpy as np
import torch

from apricot.env.task import TaskSpec
from apricot.env.vec_env import ApricotEnv
from apricot.sim.bank import Bank
from apricot.sim.scene import SceneConfig
from apricot.sim.worlds import SimConfig
from apricot.tasks import tasks

HANDOVER_WORLDS = 64
"""Successful ends of a primitive given the hand-over test (apricot eval's report, a teacher's
same-start evaluation)."""


def next_task(task: str) -> TaskSpec | None:
  """The primitive that starts from task's final states (None: none does)."""
  return next((t for t in tasks().values() if t.initial_states == task), None)


def lifted_hold(task: str, ends: Bank, device, seed: int) -> np.ndarray:
  """(n,) 1.0 where a world of `ends` (task's final states, world w = row w) ends early in the
  hand-over test, else 0.0."""
  nxt = next_task(task)
  if nxt is None:
    raise ValueError(f"no primitive starts from {task}'s final states")
  sim = SimConfig(num_envs=len(ends), device=device, seed=seed, scene=SceneConfig(lifted_finger=nxt.crossing_finger))
  env = ApricotEnv(nxt.env_config(sim), ends, start_rows=np.arange(len(ends)))
  zeros = torch.zeros(env.num_envs, env.num_actions, device=env.device)
  ended = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
  running = torch.ones_like(ended)
  with torch.inference_mode():
    for _ in range(env.max_episode_length):
      env.step(zeros)
      ended |= running & ((env.terminated != 0) | (env.broken != 0))
      running &= env.dones == 0
  return ended.cpu().numpy().astype(np.float64)
