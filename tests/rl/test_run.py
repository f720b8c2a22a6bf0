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
