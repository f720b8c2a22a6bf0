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
