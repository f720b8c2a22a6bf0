"""`--set KEY=VALUE` overrides: values land where the key says, typed as before; typos fail."""

from __future__ import annotations

import pytest

from apricot.env.overrides import apply_to_dataclass, apply_to_task, parse
from apricot.errors import ApricotError
from apricot.rl.student import StudentConfig
from apricot.tasks import get_task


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


@pytest.mark.parametrize("field, default, task_name, alongside", [
  ("det_to_face", 0.0, "primitive_a", ()),  # 1: r_det on the distance to the top face
  ("det_max_stage", 0.0, "primitive_a", ("reward.det_to_face=1",)),  # 1: r_det also over the top
  ("det_far_edge", 0.0, "primitive_c", ("reward.det_max_stage=1",)),  # 1: r_det on the distance to the far rim
  ("dir_all_from_stage", 2.0, "primitive_d", ()),  # 1: theta_F in r_dir from stage 1
  ("angle_all_from_stage", 0.0, "primitive_b", ()),  # 1..3: the termination's own stage for theta_F
])
def test_reward_options_are_task_settings(field, default, task_name, alongside):
  """Every primitive's reward carries the option at its Table II default; `--set reward.F=1`
  (int or float text) stores a float that reaches RewardParams and changes nothing else."""
  from apricot.kernels import reward as rw

  for name in PRIMITIVES:
    assert get_task(name).reward[field] == default, name
  task = get_task(task_name)
  changed = {field} | {text.split("=")[0].removeprefix("reward.") for text in alongside}
  for text in (f"reward.{field}=1", f"reward.{field}=1.0"):
    new = apply_to_task(task, [text, *alongside])
    assert new.reward[field] == 1.0 and isinstance(new.reward[field], float), text
    assert getattr(rw.make_params(**new.reward), field) == 1.0
    assert {k: v for k, v in new.reward.items() if k not in changed} == \
      {k: v for k, v in task.reward.items() if k not in changed}, "other fields changed"
  assert task.reward[field] == default
  with pytest.raises(ApricotError, match="expected a float"):
    apply_to_task(task, [f"reward.{field}=word"])


@pytest.mark.parametrize("pairs", [("reward.det_to_face=0.6", "reward.det_far_edge=0.5"), ("reward.det_far_edge=-0.1",),
                                   ("reward.det_to_face=1.5",)])
def test_r_det_mix_weights_out_of_range_fail(pairs):
  with pytest.raises(ApricotError, match="each must be in"):
    apply_to_task(get_task("primitive_a"), list(pairs))
  new = apply_to_task(get_task("primitive_a"), ["reward.det_to_face=0.5", "reward.det_far_edge=0.5"])
  assert (new.reward["det_to_face"], new.reward["det_far_edge"]) == (0.5, 0.5)


@pytest.mark.parametrize("task_name", ["primitive_a", "primitive_d"])
def test_reward_configs_from_before_the_options_load_with_their_defaults(task_name):
  """A saved reward config lacking any of the later fields (an older checkpoint) loads with the
  reward it was trained with."""
  import itertools

  from apricot.kernels import reward as rw

  task = get_task(task_name)
  later = tuple(rw.ADDED_LATER)
  for k in range(1, len(later) + 1):
    for lacking in itertools.combinations(later, k):
      old = {key: v for key, v in task.reward.items() if key not in lacking}
      loaded = rw.params_to_dict(rw.make_params(**old))
      assert loaded == task.reward, lacking
      assert all(loaded[key] == rw.ADDED_LATER[key] for key in lacking), lacking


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
