"""What every run shares: resumed `--set` changes, and actor classes from a fixed table."""

from __future__ import annotations

import pytest

from apricot.errors import ApricotError
from apricot.rl.models import ACTOR_CLASSES, TeacherActor, resolve_actor_class
from apricot.rl.run import resumed_overrides


def test_a_resumed_run_keeps_its_set_changes_and_adds_new_ones_on_top():
  said = []
  assert resumed_overrides(("reward.c_term=0.2",), (), said.append) == ("reward.c_term=0.2",)
  assert "checkpoint's --set reward.c_term=0.2" in said[-1]
  assert resumed_overrides(("reward.c_term=0.2",), ("reward.c_term=0.2",), said.append) == ("reward.c_term=0.2",)
  both = resumed_overrides(("reward.c_term=0.2",), ("reward.c_term=0.3", "episode_length=50"), said.append)
  assert both == ("reward.c_term=0.2", "reward.c_term=0.3", "episode_length=50")  # the later value wins
  assert "on top" in said[-1]
  assert resumed_overrides((), ("episode_length=50",), said.append) == ("episode_length=50",)
  assert "trained without --set" in said[-1]
  # given again on resume, a stored change adds nothing: the run says it keeps the checkpoint's
  again = resumed_overrides(("reward.c_term=0.2", "reward.w_span=5"), ("reward.w_span=5",), said.append)
  assert again == ("reward.c_term=0.2", "reward.w_span=5") and "on top" not in said[-1], said[-1]
  n = len(said)
  assert resumed_overrides((), (), said.append) == () and len(said) == n  # nothing to say


def test_actor_classes_come_from_apricots_table():
  cls, kwargs = resolve_actor_class({"class_name": "apricot.models:TeacherActor", "latent_dim": 8})
  assert cls is TeacherActor and kwargs == {"latent_dim": 8}
  assert set(ACTOR_CLASSES.values()) == {TeacherActor}
  for name in ("os:system", "rsl_rl.models:MLPModel", None):
    with pytest.raises(ApricotError, match="not one of apricot's"):
      resolve_actor_class({"class_name": name})
  cls, kwargs = resolve_actor_class({"class_name": "apricot.rl.models:TeacherActor",
                                     "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5}})
  assert isinstance(kwargs["distribution_cfg"]["class_name"], type)  # a class: rsl-rl resolves no name
  with pytest.raises(ApricotError, match="action distribution 'os:system'"):
    resolve_actor_class({"class_name": "apricot.rl.models:TeacherActor", "distribution_cfg": {"class_name": "os:system"}})


def test_a_policy_is_judged_under_its_tasks_default_rules(tmp_path):
  """A policy trained with a looser Θ1 and a longer episode is judged with the task's own."""
  import dataclasses
  import json
  import math

  from apricot.env.config import EnvConfig
  from apricot.rl.policy import PolicyFile
  from apricot.sim.worlds import SimConfig
  from apricot.tasks import get_task

  task = get_task("primitive_a")
  trained = task.env_config(SimConfig(num_envs=128))
  trained = dataclasses.replace(trained, reward={**trained.reward, "theta1": math.radians(150)}, episode_length=150,
                                action_scale=0.03)
  policy = PolicyFile(tmp_path / "a.pt", {"config": json.dumps({"env": trained.to_dict()})}, task.name, "teacher")
  judged = policy.env_config(8, "cpu", 3)
  assert judged.reward == task.reward and judged.episode_length == task.episode_length
  assert judged.action_scale == 0.03 and judged.sim.num_envs == 8 and judged.sim.seed == 3  # the policy's own actuation
  assert "Σθ > 120°" in policy.rules() and "trained under other settings" in policy.rules()
  same = PolicyFile(tmp_path / "b.pt", {"config": json.dumps({"env": task.env_config(SimConfig()).to_dict()})},
                    task.name, "teacher")
  assert "other settings" not in same.rules()
  assert isinstance(judged, EnvConfig)


def test_the_reward_of_holding_still_is_reported_and_a_loss_warned_of(bank_report):
  from apricot.env.overrides import apply_to_task
  from apricot.rl.run import report_holding_reward
  from apricot.tasks import get_task

  said = []
  paying = apply_to_task(get_task("primitive_a"), ["reward.c_term=1.0"])
  assert report_holding_reward(paying, bank_report.bank, "cpu", 0, said.append) > 0
  assert said[0].startswith("holding still earns +") and len(said) == 1
  costly = apply_to_task(get_task("primitive_a"), ["reward.c_term=0.0", "reward.w_dir=1.0"])
  assert report_holding_reward(costly, bank_report.bank, "cpu", 0, said.append) < 0
  assert said[-1].startswith("warning: holding still does not pay")
  # a loss from r_det alone is the pressure to detach: told apart, no warning
  said.clear()
  detach = apply_to_task(get_task("primitive_a"), ["reward.c_term=0.1", "reward.w_det=100.0"])
  value = report_holding_reward(detach, bank_report.bank, "cpu", 0, said.append)
  assert value < 0 and len(said) == 1 and "until the crossing finger is lifted to the top" in said[0], said
  assert said[0].startswith(f"holding still earns {value:+.4f}")


def test_holding_still_for_an_episode_counts_the_starts_that_end_early(bank_report):
  import dataclasses

  from apricot.env.overrides import apply_to_task
  from apricot.rl.run import holding_episode, report_holding_episode
  from apricot.sim.worlds import Sim, SimConfig
  from apricot.tasks import get_task

  task = apply_to_task(get_task("primitive_a"), ["episode_length=20"])
  bank = bank_report.bank
  held = holding_episode(task, bank, "cpu", 0)
  assert held["worlds"] == len(bank) and held["steps"] == 20
  assert held["ended"] <= len(bank) // 4, held  # grasps hold
  assert sorted(held["by_depth"]) == [20.0, 27.5, 35.0]
  assert sum(n for _, n in held["by_depth"].values()) == len(bank)
  assert sum(e for e, _ in held["by_depth"].values()) == held["ended"]
  # the thumb lifted at the grasps: it alone opposes I, M and R, so the object leaves the hand
  thumbless = holding_episode(apply_to_task(get_task("primitive_b"), ["episode_length=20"]), bank, "cpu", 0,
                              lifted=True)
  assert thumbless["ended"] == thumbless["dropped"] == len(bank), thumbless
  # the object thrown downwards at 6 m/s: every world drops it within a few steps
  qvel = bank.qvel.copy()
  qvel[:, Sim(SimConfig(num_envs=1, device="cpu")).object_dof + 2] = -6.0
  said = []
  thrown = report_holding_episode(task, dataclasses.replace(bank, qvel=qvel), "cpu", 0, said.append)
  assert thrown["ended"] == thrown["dropped"] == len(bank) and thrown["median_step"] <= 5, thrown
  assert said[0].startswith(f"holding still for an episode (20 steps): {len(bank)} of {len(bank)} starts end early")
  assert said[1].startswith(f"  with R lifted (colliding with nothing): {len(bank)} of {len(bank)} end early")
  assert said[2].startswith("warning: most of primitive_a's starts cannot be held still (dropped ends them)")


def _teacher_actor(obs, std_type: str = "scalar", **kwargs) -> TeacherActor:
  """A 13-action teacher over `obs` (policy 126, privileged 25), initial std 0.5."""
  dist = {"class_name": "GaussianDistribution", "init_std": 0.5, "std_type": std_type}
  return TeacherActor(obs, {"actor": ["policy", "privileged"]}, "actor", 13, distribution_cfg=dist, **kwargs)


def _observations(n: int, draw):
  from tensordict import TensorDict

  return TensorDict({"policy": draw(n, 126), "privileged": draw(n, 25)}, batch_size=[n])


@pytest.mark.parametrize("std_type", ["scalar", "log"])
def test_holding_fingers_start_with_their_own_action_std(std_type):
  import torch

  obs = _observations(1, torch.zeros)
  crossing = [9, 10, 11, 12]
  actor = _teacher_actor(obs, std_type, holding_init_std=0.1, crossing_actions=crossing)
  actor(obs, stochastic_output=True)
  std = actor.distribution.std.detach()[0]
  assert torch.allclose(std[crossing], torch.full((4,), 0.5)) and torch.allclose(std[:9], torch.full((9,), 0.1))
  plain = _teacher_actor(obs, std_type)
  plain(obs, stochastic_output=True)
  assert torch.allclose(plain.distribution.std.detach()[0], torch.full((13,), 0.5))
  for bad in (None, [], [13], [-1]):
    with pytest.raises(ValueError, match="crossing finger's action indices"):
      _teacher_actor(obs, std_type, holding_init_std=0.1, crossing_actions=bad)


def test_hidden_privileged_terms_never_reach_the_latent():
  import torch
  from apricot.kernels.observation import PRIV_DIM, PRIV_TERMS

  covered = sorted(i for start, stop in PRIV_TERMS.values() for i in range(start, stop))
  assert covered == list(range(PRIV_DIM))  # the terms tile h_t, none overlapping
  torch.manual_seed(0)
  obs = _observations(64, torch.randn)
  actor = _teacher_actor(obs, hidden_privileged=["position", "orientation"])
  actor.update_normalization(obs)
  moved = obs.clone()
  moved["privileged"][:, :7] = 10.0 * torch.randn(64, 7)  # another pose, the rest of h_t as it was
  with torch.no_grad():
    assert torch.equal(actor.encode(moved), actor.encode(obs))
    moved["privileged"][:, 7] += 1.0  # a shape term: still seen
    assert not torch.allclose(actor.encode(moved), actor.encode(obs))
    plain = _teacher_actor(obs)
    plain.encoder.load_state_dict(actor.encoder.state_dict())
    assert not torch.allclose(plain.encode(obs), actor.encode(obs))
  assert set(actor.state_dict()) == set(plain.state_dict())  # the mask comes from the config, not the weights
  with pytest.raises(ValueError, match="unknown term 'pose'"):
    _teacher_actor(obs, hidden_privileged=["pose"])


def test_a_small_output_gain_starts_the_policy_near_zero_actions():
  import torch

  torch.manual_seed(0)
  obs = _observations(256, torch.randn)
  small = _teacher_actor(obs, output_init_gain=0.01)
  last = [m for m in small.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]
  assert torch.count_nonzero(last.bias) == 0
  assert torch.allclose(last.weight @ last.weight.T, 1e-4 * torch.eye(13), atol=1e-7)  # orthogonal rows, gain 0.01
  plain = _teacher_actor(obs)
  with torch.no_grad():
    assert small(obs).abs().max() < 0.05 < plain(obs).abs().max()
