"""Same-start evaluation: one deterministic episode per world from a fresh env's fixed starts.

Construction draws every world's start (bank state, friction) at RNG counter 0 and the joint
noise follows the same counter, so every evaluation of one config and bank — of a student, its
teacher or a teacher's successive checkpoints — starts from the same states. The runners use it
to keep their best checkpoint (model_best.pt). A teacher of a primitive another starts from is
also judged by what it hands on: the hand-over test (apricot.rl.handover) of up to HANDOVER_WORLDS
of its successful ends, and `handed_over` = success × the share of them that hold, what its best
checkpoint is ranked by."""

from __future__ import annotations

import numpy as np
import torch

from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.rl.handover import HANDOVER_WORLDS, lifted_hold
from apricot.sim.bank import Bank


def same_start_eval(env_cfg: EnvConfig, bank, act, handover: str | None = None) -> dict[str, float]:
  """Success rate (a blown-up world counts as a failure), the mean crossing stage at the
  episode's end (0..3) and the mean undiscounted return. act: TensorDict obs → actions. The
  stage and the return compare policies where none succeeds yet. handover: the task's name, for
  a primitive another starts from: also `held` (the share of the tested successful ends that
  hold in the hand-over test, 0 without a success), `tested` and `handed_over`."""
  env = ApricotEnv(env_cfg, bank)
  # the state each world's first episode ended in, kept only for the hand-over test
  ends = ({k: torch.zeros_like(getattr(env, f"final_{k}")) for k in ("qpos", "qvel", "ctrl", "contacts", "friction")}
          if handover is not None else {})
  obs = env.get_observations()
  finished = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
  success = torch.zeros_like(finished)
  final_stage = torch.zeros(env.num_envs, device=env.device)
  returns, total = torch.zeros_like(final_stage), torch.zeros_like(final_stage)
  with torch.inference_mode():
    for _ in range(env.max_episode_length):  # every world times out by then at the latest
      obs, rewards, dones, _ = env.step(act(obs))
      new = dones.bool() & ~finished
      total += torch.where(finished, 0.0, rewards)
      success |= new & env.success.bool() & ~env.broken.bool()
      final_stage = torch.where(new, env.stage.float(), final_stage)  # the step's stage is the ended episode's
      returns = torch.where(new, total, returns)
      for k, v in ends.items():
        src = getattr(env, f"final_{k}")
        v.copy_(torch.where(new.view(-1, *([1] * (src.dim() - 1))), src, v))
      finished |= new
  result = {"success": success.float().mean().item(), "stage": final_stage.mean().item(),
            "return": returns.mean().item()}
  if handover is not None:
    rows = torch.nonzero(success).flatten()[:HANDOVER_WORLDS].cpu().numpy()
    held = 0.0
    if len(rows):
      e = {k: v.cpu().numpy()[rows] for k, v in ends.items()}
      states = Bank(qpos=e["qpos"], qvel=e["qvel"], ctrl=e["ctrl"], shape_id=env.sim.world_shapes[rows],
                    friction=e["friction"], contacts=e["contacts"].astype(np.int8), source=f"{handover} ends")
      held = 1.0 - float(lifted_hold(handover, states, env_cfg.sim.device, env_cfg.sim.seed).mean())
    result.update(held=held, tested=float(len(rows)), handed_over=result["success"] * held)
  return result
