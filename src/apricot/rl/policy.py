"""Trained policies from checkpoints: a teacher's actor or a student, acting deterministically."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.rl.checkpoint import checkpoint_meta, env_config_of, load_checkpoint
from apricot.rl.models import resolve_actor_class
from apricot.rl.student import load_student
from apricot.tasks import get_task


def build_actor(ckpt: dict, env: ApricotEnv) -> torch.nn.Module:
  """The teacher actor of a checkpoint, on the env's device, in eval mode."""
  cfg = checkpoint_meta(ckpt)["train"]
  actor_class, actor_cfg = resolve_actor_class(cfg["actor"])
  actor = actor_class(env.get_observations(), cfg["obs_groups"], "actor", env.num_actions, **actor_cfg)
  actor.load_state_dict(ckpt["actor_state_dict"])
  return actor.to(env.device).eval()


@dataclasses.dataclass
class PolicyFile:
  path: Path
  ckpt: dict
  task: str
  stage: str

  def env_config(self, num_envs: int, device, seed: int) -> EnvConfig:
    """The env a policy is judged in: the one it was trained in (action scale, noise, history,
    buffers), over num_envs worlds of this device and seed, under its task's default reward,
    termination and success rules and episode length, whatever `--set` changed in training."""
    trained = env_config_of(self.ckpt, num_envs=num_envs, device=device, seed=seed)
    task = get_task(self.task)
    return dataclasses.replace(trained, reward=dict(task.reward), episode_length=task.episode_length)

  def rules(self) -> str:
    """One line: the rules this policy is judged by, and whether its training changed them."""
    task = get_task(self.task)
    trained = env_config_of(self.ckpt)
    changed = trained.reward != task.reward or trained.episode_length != task.episode_length
    return (f"{self.path.name} judged under {task.name}'s default rules ({task.rules()})"
            + ("; it was trained under other settings" if changed else ""))


def load_policy(path: str | Path) -> PolicyFile:
  ckpt = load_checkpoint(path)
  stage = ckpt.get("stage")
  if stage not in ("teacher", "student"):
    raise ApricotError(f"{path} is not a policy checkpoint (stage {stage!r})")
  task = get_task(str(ckpt.get("task"))).name
  return PolicyFile(Path(path), ckpt, task, stage)


class Actor:
  """Deterministic actions and the latent (teacher: z = tanh μ(h); student: ẑ = φ(o_{t−29:t}))."""

  def __init__(self, policy: PolicyFile, env):
    self.stage = policy.stage
    if policy.stage == "teacher":
      self.net = build_actor(policy.ckpt, env)
      return
    self.net = load_student(policy.ckpt, env.device)

  def act(self, obs) -> torch.Tensor:
    return self.net(obs) if self.stage == "teacher" else self.net(obs["student"])

  def latent(self, obs) -> torch.Tensor:
    return self.net.encode(obs) if self.stage == "teacher" else self.net.latent(obs["student"])
