"""`--set KEY=VALUE` overrides: values land where the key says, typed as before; typos fail."""

from __future__ import annotations

import pytest

from apricot.errors import ApricotError
from apricot.overrides import apply_to_dataclass, apply_to_task, parse
from apricot.student import StudentConfig
from apricot.task import get_task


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


def test_reward_det_to_face_is_a_task_setting():
  """Every primitive's reward carries det_to_face (0: Table II's r_det on the height below the
  top), and `--set reward.det_to_face=1` switches r_det to the distance to the top face."""
  from apricot.kernels import reward as rw

  for name in ("primitive_a", "primitive_b", "primitive_c", "primitive_d"):
    assert get_task(name).reward["det_to_face"] == 0.0, name
  task = get_task("primitive_a")
  for text in ("reward.det_to_face=1", "reward.det_to_face=1.0"):
    new = apply_to_task(task, [text])
    assert new.reward["det_to_face"] == 1.0 and isinstance(new.reward["det_to_face"], float), text
    assert rw.make_params(**new.reward).det_to_face == 1.0
    assert {k: v for k, v in new.reward.items() if k != "det_to_face"} == \
      {k: v for k, v in task.reward.items() if k != "det_to_face"}, "other fields changed"
  assert task.reward["det_to_face"] == 0.0
  with pytest.raises(ApricotError, match="expected a float"):
    apply_to_task(task, ["reward.det_to_face=face"])


def test_reward_det_max_stage_is_a_task_setting():
  """Every primitive's reward carries det_max_stage (0: r_det at stage 0 only), `--set
  reward.det_max_stage=1` keeps r_det over the top, and a saved reward config from before the
  field (an older checkpoint) still loads, with the reward it was trained with."""
  from apricot.kernels import reward as rw

  for name in ("primitive_a", "primitive_b", "primitive_c", "primitive_d"):
    assert get_task(name).reward["det_max_stage"] == 0.0, name
  task = get_task("primitive_a")
  for text in ("reward.det_max_stage=1", "reward.det_max_stage=1.0"):
    new = apply_to_task(task, [text, "reward.det_to_face=1"])
    assert new.reward["det_max_stage"] == 1.0 and isinstance(new.reward["det_max_stage"], float), text
    assert rw.make_params(**new.reward).det_max_stage == 1.0
    assert {k: v for k, v in new.reward.items() if k not in ("det_max_stage", "det_to_face")} == \
      {k: v for k, v in task.reward.items() if k not in ("det_max_stage", "det_to_face")}, "other fields changed"
  assert task.reward["det_max_stage"] == 0.0
  with pytest.raises(ApricotError, match="expected a float"):
    apply_to_task(task, ["reward.det_max_stage=over"])
  for lacking in (("det_max_stage",), ("det_to_face", "det_max_stage")):
    old = {k: v for k, v in task.reward.items() if k not in lacking}
    assert rw.params_to_dict(rw.make_params(**old)) == task.reward, lacking


def test_reward_dir_all_from_stage_is_a_task_setting():
  """Every primitive's reward carries dir_all_from_stage (2: theta_F joins r_dir and the
  finger-angle termination down the far side), `--set reward.dir_all_from_stage=1` counts it
  over the top already, and a saved reward config from before the field loads with 2."""
  from apricot.kernels import reward as rw

  for name in ("primitive_a", "primitive_b", "primitive_c", "primitive_d"):
    assert get_task(name).reward["dir_all_from_stage"] == 2.0, name
  task = get_task("primitive_d")
  for text in ("reward.dir_all_from_stage=1", "reward.dir_all_from_stage=1.0"):
    new = apply_to_task(task, [text])
    assert new.reward["dir_all_from_stage"] == 1.0 and isinstance(new.reward["dir_all_from_stage"], float), text
    assert rw.make_params(**new.reward).dir_all_from_stage == 1.0
    assert {k: v for k, v in new.reward.items() if k != "dir_all_from_stage"} == \
      {k: v for k, v in task.reward.items() if k != "dir_all_from_stage"}, "other fields changed"
  assert task.reward["dir_all_from_stage"] == 2.0
  with pytest.raises(ApricotError, match="expected a float"):
    apply_to_task(task, ["reward.dir_all_from_stage=top"])
  for lacking in (("dir_all_from_stage",), ("det_to_face", "det_max_stage", "dir_all_from_stage")):
    old = {k: v for k, v in task.reward.items() if k not in lacking}
    loaded = rw.params_to_dict(rw.make_params(**old))
    assert loaded == task.reward and loaded["dir_all_from_stage"] == 2.0, lacking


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
