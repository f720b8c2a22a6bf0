"""`--set KEY=VALUE` overrides: values land where the key says, typed as before; typos fail."""

from __future__ import annotations

import dataclasses

import pytest

from apricot.env.overrides import apply_to_dataclass, apply_to_task, parse
from apricot.errors import ApricotError
from apricot.rl.student import StudentConfig, task_student_config
from apricot.rl.validate import validate_student_config
from apricot.tasks import get_task, tasks


def test_parse_reads_python_literals_and_keeps_strings():
  assert parse("algorithm.learning_rate=3e-4") == ("algorithm.learning_rate", 3e-4)
  assert parse("actor.hidden_dims=[256, 128]") == ("actor.hidden_dims", [256, 128])
  assert parse("algorithm.schedule=fixed") == ("algorithm.schedule", "fixed")
  assert parse(" reward.c_term = 0.2 ") == ("reward.c_term", 0.2)


def test_task_overrides_change_a_copy_only():
  task = get_task("primitive_a")
  before = task.ppo_config()
  new = apply_to_task(task, ["algorithm.learning_rate=1e-3", "num_steps_per_env=32", "reward.c_term=1",
                             "episode_length=150", "actor.distribution_cfg.init_std=0.3"])
  cfg = new.ppo_config()
  assert cfg["algorithm"]["learning_rate"] == 1e-3 and cfg["num_steps_per_env"] == 32
  assert cfg["actor"]["distribution_cfg"]["init_std"] == 0.3
  assert new.reward["c_term"] == 1.0 and isinstance(new.reward["c_term"], float) and new.episode_length == 150
  assert task.ppo_config() == before and task.reward["c_term"] == pytest.approx(0.1) and task.episode_length == 100


PRIMITIVES = ("primitive_a", "primitive_b", "primitive_c", "primitive_d")
TASK_READINGS = {("primitive_b", "angle_term_stage"): 3.0}
"""The tasks whose reading of a field differs from READINGS' default (reward.DEFAULT_CHANGES)."""


@pytest.mark.parametrize("field, default, value, task_name", [
  ("det_to_face", 0.0, 1, "primitive_a"),  # 1: r_det on the distance to the top face
  ("det_max_stage", 1.0, 0, "primitive_c"),  # 0: r_det before the crossover only
  ("angle_term_stage", 2.0, 3, "primitive_d"),  # 3: theta_F in the finger-angle termination once attached
  ("c_release", 0.0, 1, "primitive_b"),  # 1: a bonus for each step the thumb is off the object while detaching
])
def test_reward_options_are_task_settings(field, default, value, task_name):
  """Every primitive's reward carries the option at its default; `--set reward.F=V` (int or
  float text) stores a float that reaches RewardParams and changes nothing else."""
  from apricot.kernels import reward as rw

  for name in PRIMITIVES:
    own = TASK_READINGS.get((name, field), default)
    assert get_task(name).reward[field] == own and rw.READINGS[field] == default, name
  task = get_task(task_name)
  for text in (f"reward.{field}={value}", f"reward.{field}={value}.0"):
    new = apply_to_task(task, [text])
    assert new.reward[field] == float(value) and isinstance(new.reward[field], float), text
    assert getattr(rw.make_params(**new.reward), field) == float(value)
    assert {k: v for k, v in new.reward.items() if k != field} == \
      {k: v for k, v in task.reward.items() if k != field}, "other fields changed"
  assert task.reward[field] == default
  with pytest.raises(ApricotError, match="expected a float"):
    apply_to_task(task, [f"reward.{field}=word"])


@pytest.mark.parametrize("field", ["det_far_edge", "det_potential", "dir_all_from_stage", "angle_all_from_stage"])
def test_removed_reward_options_fail_listing_the_valid_keys(field):
  """A reward option that is gone fails before any work starts, with one line naming it and
  listing the reward keys there are (the RewardParams fields)."""
  from apricot.kernels import reward as rw

  task = get_task("primitive_c")
  with pytest.raises(ApricotError) as err:
    apply_to_task(task, [f"reward.{field}=1"])
  text = str(err.value)
  assert "\n" not in text and f"unknown key {field!r} in reward" in text, text
  valid = text.split("valid: ", 1)[1].split(", ")
  assert valid == list(task.reward) and set(valid) == set(rw.PARAM_NAMES), text


@pytest.mark.parametrize("text", ["reward.det_to_face=-0.1", "reward.det_to_face=1.5"])
def test_r_det_mix_weight_out_of_range_fails(text):
  with pytest.raises(ApricotError, match=r"must be in \[0, 1\]"):
    apply_to_task(get_task("primitive_a"), [text])
  for ok in (0.0, 0.5, 1.0):
    assert apply_to_task(get_task("primitive_a"), [f"reward.det_to_face={ok}"]).reward["det_to_face"] == ok


def test_action_scale_is_a_task_setting():
  """`--set action_scale=X` changes the task's rad per step (and its env's), on a copy; a
  scale that is not positive, or not a number, is refused."""
  from apricot.sim.worlds import SimConfig

  task = get_task("primitive_b")
  before = task.action_scale
  new = apply_to_task(task, ["action_scale=0.03"])
  assert new.action_scale == 0.03 and isinstance(new.action_scale, float) and before != 0.03
  assert new.env_config(SimConfig(num_envs=2, device="cpu")).action_scale == 0.03
  assert task.action_scale == before and task.env_config(SimConfig(num_envs=2, device="cpu")).action_scale == before
  assert apply_to_task(task, ["action_scale=1"]).action_scale == 1.0
  assert new.reward == task.reward and new.episode_length == task.episode_length and new.ppo == task.ppo
  for bad, message in (("action_scale=-1", "positive number"), ("action_scale=0", "positive number"),
                       ("action_scale=inf", "expected a float"), ("action_scale=word", "expected a float")):
    with pytest.raises(ApricotError, match=message):
      apply_to_task(task, [bad])


@pytest.mark.parametrize("task_name", ["primitive_a", "primitive_d"])
def test_reward_configs_without_the_readings_load_with_their_defaults(task_name):
  """A saved reward config lacking any of the fields the paper gives no number for (READINGS)
  loads with our defaults for them, which are the tasks' own where the task leaves them be."""
  import itertools

  from apricot.kernels import reward as rw

  task = get_task(task_name)
  assert set(rw.READINGS) == {"det_to_face", "det_max_stage", "angle_term_stage", "c_release", "w_yaw", "yaw_target",
                              "yaw_min_stage", "rot_from_grasp", "pos_from_grasp", "w_load", "w_span", "span_margin",
                              "span_bonus", "mates_margin", "next_finger", "drop_distance"}, rw.READINGS
  readings = tuple(key for key in rw.READINGS if task.reward[key] == rw.READINGS[key])
  assert len(readings) >= 4, readings
  for k in range(1, len(readings) + 1):
    for lacking in itertools.combinations(readings, k):
      old = {key: v for key, v in task.reward.items() if key not in lacking}
      loaded = rw.params_to_dict(rw.make_params(**old))
      assert loaded == task.reward, lacking
      assert all(loaded[key] == rw.READINGS[key] for key in lacking), lacking


@pytest.mark.parametrize("pair, message", [
  ("algorithm.lr=1", "unknown key 'lr' in algorithm"),
  ("optimizer.lr=1", "has no section 'optimizer'"),
  ("num_steps_per_env=2.5", "expected a int"),
  ("check_for_nan=1", "expected a bool"),
  ("episode_length=-3", "positive integer"),
  ("reward.w_dir=[1]", "expected a float"),
])
def test_task_overrides_refuse_unknown_keys_and_wrong_types(pair, message):
  with pytest.raises(ApricotError, match=message.replace("(", r"\(").replace("[", r"\[")):
    apply_to_task(get_task("primitive_a"), [pair])


def test_student_overrides():
  cfg = apply_to_dataclass(StudentConfig(), ["learning_rate=1e-3", "kernels=[7, 5, 3]"], "the student config")
  assert cfg.learning_rate == 1e-3 and cfg.kernels == (7, 5, 3) and StudentConfig().kernels == (9, 5, 5)
  with pytest.raises(ApricotError, match="unknown key 'lr'"):
    apply_to_dataclass(StudentConfig(), ["lr=1"], "the student config")


def test_each_task_distils_with_its_student_defaults_under_set():
  a, c = task_student_config("primitive_a"), task_student_config("primitive_c")
  assert (a.loss, a.train_pi) == ("both", True) and (c.loss, c.train_pi) == ("latent", False)
  assert task_student_config("primitive_b").train_pi and not task_student_config("primitive_d").train_pi
  plain = task_student_config("primitive_a", ["loss=latent", "train_pi=False", "learning_rate=2e-4"])
  assert (plain.loss, plain.train_pi, plain.learning_rate) == ("latent", False, 2e-4)
  assert get_task("primitive_a").student == {"loss": "both", "train_pi": True}  # the task is not changed
  for name in tasks():
    validate_student_config(dataclasses.asdict(task_student_config(name)))


def test_primitive_b_alone_trains_without_an_entropy_bonus_and_set_restores_it():
  b = get_task("primitive_b")
  assert b.ppo_config()["algorithm"]["entropy_coef"] == 0.0
  assert get_task("primitive_a").ppo_config()["algorithm"]["entropy_coef"] == 0.005
  assert apply_to_task(b, ["algorithm.entropy_coef=0.005"]).ppo_config()["algorithm"]["entropy_coef"] == 0.005


def test_next_finger_is_none_or_a_finger():
  """`reward.next_finger` takes -1 (no finger charged) or a finger 0..3; anything else is refused in
  one line naming the field, and w_load, w_span must not be negative (validate_task, before any work starts)."""
  from apricot.rl.validate import validate_task

  task = get_task("primitive_c")
  assert task.reward["next_finger"] == 1.0 and task.reward["w_span"] > 0, task.reward
  for ok in (-1, 0, 3):
    new = apply_to_task(task, [f"reward.next_finger={ok}"])
    validate_task(new)
    assert new.reward["next_finger"] == float(ok)
  for bad in ("reward.next_finger=4", "reward.next_finger=1.5", "reward.next_finger=-2", "reward.w_load=-0.1",
              "reward.w_span=-1"):
    with pytest.raises(ApricotError) as err:
      validate_task(apply_to_task(task, [bad]))
    text = str(err.value)
    assert "\n" not in text and bad.split("=")[0] in text, text
