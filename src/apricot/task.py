"""What a task is (TaskSpec) and the registry of tasks by name; the tasks themselves live
in tasks/, one file each."""

from __future__ import annotations

import copy
import dataclasses
import importlib
import pkgutil

from apricot.errors import ApricotError


def default_ppo() -> dict:
  """rsl-rl-lib runner config of the teacher (SPEC §6): μ = MLP[256, 64] → z (8, tanh),
  π and critic = MLP[512, 256, 128, 64] on {z, o_{t−2:t}}, ELU."""
  return {
    "num_steps_per_env": 24,
    "check_for_nan": False,  # the env already resets broken worlds and zeroes their rewards
    "save_interval": 50,
    "obs_groups": {"actor": ["policy", "privileged"], "critic": ["policy", "privileged"]},
    "actor": {
      "class_name": "apricot.models:TeacherActor",
      "hidden_dims": [512, 256, 128, 64],
      "activation": "elu",
      "encoder_dims": [256, 64],
      "latent_dim": 8,
      "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5, "std_type": "scalar"},
    },
    "critic": {
      "class_name": "MLPModel",
      "hidden_dims": [512, 256, 128, 64],
      "activation": "elu",
      "obs_normalization": True,
    },
    "algorithm": {
      "class_name": "PPO",
      "num_learning_epochs": 5,
      "num_mini_batches": 4,
      "clip_param": 0.2,
      "gamma": 0.99,
      "lam": 0.95,
      "value_loss_coef": 1.0,
      "entropy_coef": 0.005,
      "learning_rate": 5e-4,
      "max_grad_norm": 1.0,
      "schedule": "adaptive",
      "desired_kl": 0.01,
    },
    "logger": "tensorboard",
  }


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  name: str
  summary: str
  crossing_finger: int | None
  """0..3 = T, I, M, R; None for single-policy baselines."""
  reward: dict
  """Reward parameters (a Table II row) as RewardParams fields."""
  initial_states: str
  """'sim' (a generated grasp bank) or the name of the task whose final states start this one."""
  episode_length: int = 100
  reward_kind: str = "apricot"
  """'apricot' (reward_kernel: RewardParams) or 'rotation' (rotation_reward_kernel: RotationParams)."""
  ppo: dict = dataclasses.field(default_factory=default_ppo)

  def ppo_config(self) -> dict:
    return copy.deepcopy(self.ppo)


def _discover() -> dict[str, TaskSpec]:
  import apricot.tasks as pkg

  found = {}
  for info in pkgutil.iter_modules(pkg.__path__):
    module = importlib.import_module(f"apricot.tasks.{info.name}")
    spec = getattr(module, "TASK", None)
    if isinstance(spec, TaskSpec):
      found[spec.name] = spec
  return dict(sorted(found.items()))


_REGISTRY: dict[str, TaskSpec] | None = None


def tasks() -> dict[str, TaskSpec]:
  global _REGISTRY
  if _REGISTRY is None:
    _REGISTRY = _discover()
  return _REGISTRY


def get_task(name: str) -> TaskSpec:
  registry = tasks()
  if name not in registry:
    raise ApricotError(f"unknown task {name!r}; valid tasks: {', '.join(registry)}")
  return registry[name]
