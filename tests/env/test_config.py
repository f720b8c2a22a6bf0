"""EnvConfig holds a SimConfig; the one rebuild from stored dicts reads both layouts."""

from __future__ import annotations

import dataclasses

import pytest

from apricot.env.config import EnvConfig
from apricot.errors import ApricotError
from apricot.sim.worlds import DEFAULT_NUM_ENVS, SimConfig, default_num_envs
from apricot.tasks import get_task


def test_round_trip_through_a_dict():
  cfg = EnvConfig(sim=SimConfig(num_envs=5, device="cpu", seed=3, nconmax=31, friction_range=(0.8, 1.2)),
                  crossing_finger=1, episode_length=77, history=30)
  again = EnvConfig.from_dict(cfg.to_dict())
  assert again == cfg
  assert isinstance(again.sim.friction_range, tuple)


def test_the_flat_layout_of_older_checkpoints_loads():
  """Before the env config held a SimConfig it stored num_envs … njmax beside its own fields."""
  flat = {"num_envs": 16, "device": None, "seed": 4, "crossing_finger": 0, "reward_kind": "apricot",
          "reward": get_task("primitive_b").reward, "episode_length": 90, "action_scale": 0.04, "joint_noise": 0.05,
          "history": 3, "teacher_frames": 3, "friction_range": [0.7, 1.3], "max_speed": 200.0, "nconmax": 30,
          "njmax": 70}
  cfg = EnvConfig.from_dict(flat, num_envs=2, device="cpu")
  assert cfg.sim == SimConfig(num_envs=2, device="cpu", seed=4, friction_range=(0.7, 1.3), nconmax=30, njmax=70)
  assert (cfg.crossing_finger, cfg.episode_length, cfg.action_scale) == (0, 90, 0.04)


def test_a_stored_config_that_does_not_fit_is_one_error():
  with pytest.raises(ApricotError, match="does not fit"):
    EnvConfig.from_dict({"sim": {"num_envs": 2}, "history": 3}, no_such_field=1)
  with pytest.raises(ApricotError, match="not a mapping"):
    EnvConfig.from_dict(["num_envs", 2])


def test_one_default_for_buffers_and_worlds():
  """The env, the run and the bare simulator share SimConfig's buffer sizes and world counts."""
  from apricot.rl.run import RunConfig

  sim = RunConfig(task="primitive_a", num_envs=8).sim_config()
  assert (sim.nconmax, sim.njmax) == (SimConfig.nconmax, SimConfig.njmax) == (EnvConfig().sim.nconmax,
                                                                             EnvConfig().sim.njmax)
  assert default_num_envs("cpu") == DEFAULT_NUM_ENVS["cpu"]
  task_cfg = get_task("primitive_c").env_config(SimConfig(num_envs=3))
  assert task_cfg.sim.num_envs == 3 and task_cfg.crossing_finger == 2
  assert dataclasses.replace(task_cfg.sim, num_envs=16) == SimConfig()
