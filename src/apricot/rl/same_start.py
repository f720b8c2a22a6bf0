"""Same-start evaluation: one deterministic episode per world from a fresh env's fixed starts.

Construction draws every world's start (bank state, friction) at RNG counter 0 and the joint
noise follows the same counter, so every evaluation of one config and bank — of a student, its
teacher or a teacher's successive checkpoints — starts from the same states. The runners use it
to keep their best checkpoint (model_best.pt)."""

from __future__ import annotations

import torch

from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv


def same_start_eval(env_cfg: EnvConfig, bank, act) -> dict[str, float]:
  """Success rate (a blown-up world counts as a failure), the mean crossing stage at the
  episode's end (0..3) and the mean undiscounted return. act: TensorDict obs → actions. The
  stage and the return compare policies where none succeeds yet."""
  env = ApricotEnv(env_cfg, bank)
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
      finished |= new
  return {"success": success.float().mean().item(), "stage": final_stage.mean().item(),
          "return": returns.mean().item()}
