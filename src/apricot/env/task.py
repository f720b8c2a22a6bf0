"""What a task is: a TaskSpec names the crossing finger, the reward row, where its initial
states come from, and its PPO config. The tasks themselves live in tasks/, one file each, and
`apricot.tasks` finds them by name."""

from __future__ import annotations

import copy
import dataclasses
import math

from apricot.env.config import EnvConfig
from apricot.sim.worlds import SimConfig


def default_ppo(holding_init_std: float | None = None, output_init_gain: float | None = None,
                entropy_coef: float = 0.005) -> dict:
  """rsl-rl-lib runner config of the teacher (docs/design.md §6): μ = MLP[256, 64] → z (8, tanh),
  π and critic = MLP[512, 256, 128, 64] on {z, o_{t−2:t}}, ELU. holding_init_std: the initial
  action std of the fingers that hold the object (None: init_std for every actuator), so that
  exploring the crossing finger does not shake the grasp loose. output_init_gain: the gain of
  the actor's orthogonally initialised output layer, bias zero (None: rsl-rl's initialisation),
  so that a small gain starts the policy near zero actions, which hold the start's grasp.
  entropy_coef: PPO's entropy bonus; at 0 the quiet start's small noise is not widened by it.
  actor.hidden_privileged: terms of h_t kept from μ (none by default; see rl/models.py)."""
  return {
    "num_steps_per_env": 24,
    "check_for_nan": False,  # the env already resets broken worlds and zeroes their rewards
    "save_interval": 50,
    "obs_groups": {"actor": ["policy", "privileged"], "critic": ["policy", "privileged"]},
    "actor": {
      "class_name": "apricot.rl.models:TeacherActor",
      "hidden_dims": [512, 256, 128, 64],
      "activation": "elu",
      "encoder_dims": [256, 64],
      "latent_dim": 8,
      "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5, "std_type": "scalar"},
      "holding_init_std": holding_init_std,
      "output_init_gain": output_init_gain,
      "hidden_privileged": [],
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
      "use_clipped_value_loss": True,
      "entropy_coef": entropy_coef,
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
  action_scale: float = EnvConfig.action_scale
  """rad of target change per control step at |a| = 1."""
  reward_kind: str = "apricot"
  """'apricot' (kernels/reward.py, RewardParams) or 'rotation' (kernels/baseline_reward.py, RotationParams)."""
  ppo: dict = dataclasses.field(default_factory=default_ppo)
  student: dict = dataclasses.field(default_factory=dict)
  """StudentConfig fields this task's students distil with unless --set says otherwise."""

  def ppo_config(self) -> dict:
    return copy.deepcopy(self.ppo)

  def rules(self) -> str:
    """The termination and success rules in words, for the evaluation reports."""
    if self.reward_kind == "rotation":
      return (f"dropped beyond {100 * self.reward['drop_distance']:g} cm, {self.episode_length} steps, "
              "success by the half-turn test")
    r = self.reward
    return (f"Σθ > {math.degrees(r['theta1']):.0f}°, |roll| > {math.degrees(r['theta2']):.0f}°, dropped beyond "
            f"{100 * r['drop_distance']:g} cm; {self.episode_length} steps; success = the desired contact-state "
            "at the episode's end")

  def env_config(self, sim: SimConfig) -> EnvConfig:
    """The environment this task trains in, over the given worlds."""
    return EnvConfig(sim=sim, crossing_finger=self.crossing_finger or 0, reward=dict(self.reward),
                     reward_kind=self.reward_kind, episode_length=self.episode_length, action_scale=self.action_scale)
