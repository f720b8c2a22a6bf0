"""Rolling a policy out for one episode per world, and keeping the final states of its
successful episodes as the next primitive's bank."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.rl.policy import Actor, load_policy
from apricot.rl.run import generated_bank_worlds
from apricot.rl.shipped import PRIMITIVES, shipped_chain
from apricot.sim.bank import Bank, BankConfig, generate_bank
from apricot.tasks import get_task


_FINALS = ("qpos", "qvel", "ctrl", "contacts", "friction", "success")


@dataclasses.dataclass
class Episode:
  """Per world, at the end of its first episode (the state it ended in and why it ended)."""

  qpos: np.ndarray
  qvel: np.ndarray
  ctrl: np.ndarray
  contacts: np.ndarray
  friction: np.ndarray
  success: np.ndarray
  terminated: np.ndarray
  cause: np.ndarray
  broken: np.ndarray
  shape_id: np.ndarray
  steps: int
  highest_stage: np.ndarray
  """The crossing finger's highest stage now (0..3) over the episode's steps (0 for a baseline)."""
  pointing: np.ndarray
  """[n, 4] each finger's pointing angle from the object's −z (rad, T I M R), mean over the episode's steps."""


def first_episode(env: ApricotEnv, act, on_step=None) -> Episode:
  """Step until every world's first episode has ended; keep what it ended in, with the
  termination flags of that step. on_step(env, ended_now) after each step; True stops early
  (worlds not ended then are reported as they are now, not terminated, not succeeded)."""
  n, dev = env.num_envs, env.device
  seen = torch.zeros(n, dtype=torch.bool, device=dev)
  keep = {k: torch.zeros_like(getattr(env, f"final_{k}")) for k in _FINALS}
  flags = {k: torch.zeros(n, dtype=torch.int32, device=dev) for k in ("terminated", "cause", "broken")}
  highest = torch.zeros(n, dtype=torch.int32, device=dev)
  theta_sum, counted = torch.zeros(n, 4, device=dev), torch.zeros(n, device=dev)
  obs = env.get_observations()
  step = 0
  with torch.inference_mode():
    for step in range(1, env.max_episode_length + 1):
      obs, _, dones, _ = env.step(act(obs))
      new = dones.bool() & ~seen
      running = ~seen  # this step belongs to the first episode (the task phase ran before any restart)
      highest.copy_(torch.where(running, torch.maximum(highest, env.stage.to(torch.int32)), highest))
      theta_sum += env.theta * running.unsqueeze(1)
      counted += running
      for k, v in keep.items():
        src = getattr(env, f"final_{k}")
        v.copy_(torch.where(new.view(-1, *([1] * (src.dim() - 1))), src, v))
      for k, v in flags.items():
        v.copy_(torch.where(new, getattr(env, k).to(torch.int32), v))
      seen |= new
      if on_step is not None and on_step(env, new):
        live = ~seen
        keep["qpos"][live], keep["contacts"][live] = env.sim.qpos[live], env.sim.contacts[live]
        keep["success"][live] = 0
        break
      if step % 10 == 0 and bool(seen.all()):
        break
  out = {k: v.cpu().numpy() for k, v in keep.items()}
  out.update({k: v.cpu().numpy() for k, v in flags.items()})
  out["success"] = (out["success"] != 0) & (out["broken"] == 0)
  out["terminated"], out["broken"] = out["terminated"] != 0, out["broken"] != 0
  return Episode(**out, shape_id=env.sim.world_shapes.copy(), steps=step, highest_stage=highest.cpu().numpy(),
                 pointing=(theta_sum / counted.clamp(min=1).unsqueeze(1)).cpu().numpy())


def chain_bank(checkpoint: str | Path, next_task: str, bank: Bank, num_envs: int, device: str | None,
               seed: int = 0) -> tuple[Bank, Episode]:
  """Roll out the checkpoint's policy (a teacher, or a student on its own observation history)
  from `bank`; its successful final states start `next_task`."""
  policy = load_policy(checkpoint)
  nxt = get_task(next_task)
  if nxt.initial_states != policy.task:
    raise ApricotError(f"{next_task} starts from {nxt.initial_states}'s final states, but {checkpoint} is a "
                       f"{policy.task} checkpoint")
  env = ApricotEnv(policy.env_config(num_envs, device, seed), bank)
  finals = first_episode(env, Actor(policy, env).act)
  return finals_to_bank(finals, f"{policy.task}@{Path(checkpoint).name}:iteration{policy.ckpt['iteration']}"), finals


def finals_to_bank(finals: Episode, source: str) -> Bank:
  """The successful final states as a bank (what the next primitive starts from)."""
  ok = finals.success.astype(bool)
  return Bank(qpos=finals.qpos[ok], qvel=finals.qvel[ok], ctrl=finals.ctrl[ok], shape_id=finals.shape_id[ok],
              friction=finals.friction[ok], contacts=finals.contacts[ok].astype(np.int8), source=source)


def shipped_chain_starts(task: str, num_envs: int, device: str | None, seed: int = 0, log=print) -> Bank:
  """The starts of primitive B, C or D without a bank file: held grasps (as many as the run has
  worlds, 64 to 8,192) rolled out through the shipped teachers of the primitives before it;
  each one's successful final states start the next."""
  before = PRIMITIVES[:PRIMITIVES.index(task)]
  teachers = shipped_chain("teacher", through=before[-1])
  worlds = generated_bank_worlds(num_envs)
  log(f"no --bank given: {task} starts where the shipped {' → '.join(before)} teacher{'s' * (len(before) > 1)} "
      f"(policies/) leave{'s' * (len(before) == 1)} {worlds} generated grasps")
  bank = generate_bank(BankConfig(num_envs=worlds, device=device, seed=seed)).bank
  for policy, nxt in zip(teachers, PRIMITIVES[1:]):
    bank, finals = chain_bank(policy.path, nxt, bank, len(bank), device, seed)
    log(f"  {policy.task}: {int(finals.success.sum())} of {len(finals.success)} succeeded")
    if not len(bank):
      raise ApricotError(f"no episode of the shipped {policy.task} teacher succeeded; pass --bank FILE")
  return bank
