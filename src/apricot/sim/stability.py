"""Random-action stability check: held grasps driven by random Δq for many control steps."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from apricot.sim.worlds import DeviceBank, Sim, SimConfig

MAX_HAND_SPEED = 100.0
"""rad/s: a hand joint faster than this has blown up (position actuators cap real motion far lower)."""
MAX_OBJECT_SPIN = 200.0
"""rad/s: an object spinning faster than this has been ejected by a solver blow-up."""


@dataclasses.dataclass(frozen=True)
class StabilityResult:
  worlds: int
  steps: int
  unstable: int  # non-finite state or speeds past the bounds above, at any step
  nonfinite: int
  dropped: int  # object left the hand (informative: random actions may drop it)
  max_hand_speed: float
  seconds: float


def random_action_rollout(bank, num_envs: int, steps: int, device: str | None = None, seed: int = 0,
                          action_scale: float = 0.1) -> StabilityResult:
  """From bank states, apply Δq ~ U[-action_scale, action_scale] per control step to the
  joint targets (clipped to the actuator ranges); count worlds that ever go unstable."""
  rng = np.random.default_rng(seed)
  rows = rng.integers(0, len(bank), num_envs)
  sim = Sim(SimConfig(num_envs=num_envs, device=device, seed=seed), world_shapes=bank.shape_id[rows],
            world_friction=bank.friction[rows])
  dev = sim.torch_device
  states = DeviceBank.from_numpy(bank.qpos[rows], bank.qvel[rows], bank.ctrl[rows], sim.device)
  sim.reset(torch.ones(num_envs, dtype=torch.int32, device=dev), torch.arange(num_envs, dtype=torch.int32, device=dev),
            states)
  lo = torch.as_tensor(sim.mjm.actuator_ctrlrange[:, 0], dtype=torch.float32, device=dev)
  hi = torch.as_tensor(sim.mjm.actuator_ctrlrange[:, 1], dtype=torch.float32, device=dev)
  gen = torch.Generator(device=dev).manual_seed(seed)
  bad = torch.zeros(num_envs, dtype=torch.bool, device=dev)
  nonfinite = torch.zeros_like(bad)
  peak = torch.zeros(num_envs, device=dev)
  start_pos = sim.qpos[:, sim.object_qpos:sim.object_qpos + 3].clone()
  oq, ov = sim.object_qpos, sim.object_dof
  t0 = time.time()
  for _ in range(steps):
    delta = (torch.rand(num_envs, sim.mjm.nu, generator=gen, device=dev) * 2 - 1) * action_scale
    sim.ctrl.copy_(torch.clamp(sim.ctrl + delta, lo, hi))
    sim.step()
    finite = torch.isfinite(sim.qpos).all(1) & torch.isfinite(sim.qvel).all(1)
    hand = sim.qvel[:, :sim.nhand].abs().amax(1)
    spin = sim.qvel[:, ov + 3:ov + 6].norm(dim=1)
    nonfinite |= ~finite
    bad |= ~finite | (hand > MAX_HAND_SPEED) | (spin > MAX_OBJECT_SPIN)
    peak = torch.maximum(peak, torch.nan_to_num(hand, nan=float("inf")))
  sim.synchronize()
  dropped = (sim.qpos[:, oq:oq + 3] - start_pos).norm(dim=1) > 0.05
  return StabilityResult(worlds=num_envs, steps=steps, unstable=int(bad.sum()), nonfinite=int(nonfinite.sum()),
                         dropped=int(dropped.sum()), max_hand_speed=float(peak.max()), seconds=time.time() - t0)
