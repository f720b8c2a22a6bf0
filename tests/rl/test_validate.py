"""Fuzzing the validators: random `--set` values, random checkpoint fields and torch.distributed's
environment either pass or end in one ApricotError (one line, exit 2), never a traceback, and
leave every file as it was."""

from __future__ import annotations

import json
import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

from apricot.cli import main
from apricot.env.overrides import apply_to_task
from apricot.errors import ApricotError
from apricot.rl.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, load_checkpoint, save_checkpoint
from apricot.rl.validate import validate_distributed_env, validate_task
from apricot.sim.worlds import SimConfig
from apricot.tasks import get_task

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

SET_KEYS = ["algorithm.learning_rate", "algorithm.gamma", "algorithm.lam", "algorithm.clip_param",
            "algorithm.entropy_coef", "algorithm.desired_kl", "algorithm.max_grad_norm", "algorithm.num_mini_batches",
            "algorithm.num_learning_epochs", "algorithm.schedule", "num_steps_per_env", "save_interval",
            "actor.distribution_cfg.init_std", "actor.holding_init_std", "actor.output_init_gain",
            "actor.distribution_cfg.std_type", "actor.hidden_privileged", "actor.hidden_dims", "actor.activation",
            "critic.class_name",
            "obs_groups.actor", "reward.theta1", "reward.c_term", "reward.drop_distance", "episode_length",
            "action_scale"]
VALUES = st.one_of(
  st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12), st.booleans(), st.none(),
  st.text(max_size=8), st.lists(st.one_of(st.integers(-5, 600), st.text(max_size=3)), max_size=4),
  st.sampled_from(["nan", "inf", "-inf", "1e400", "0", "-0.0", "[]", "{}", "os:system"]))


def _set_text(key, value) -> str:
  return f"{key}={value!r}" if not isinstance(value, str) else f"{key}={value}"


@FUZZ
@given(key=st.sampled_from(SET_KEYS), value=VALUES)
def test_random_set_values_pass_or_are_one_apricot_error(key, value):
  try:
    validate_task(apply_to_task(get_task("primitive_a"), [_set_text(key, value)]), num_envs=64)
  except ApricotError as exc:
    assert "\n" not in str(exc) and str(exc)


@pytest.mark.parametrize("setting, message", [
  ("actor.distribution_cfg.init_std=-0.5", "init_std: -0.5 is outside"),
  ("actor.holding_init_std=0", "actor.holding_init_std: 0 is outside (0, 1000]"),
  ("actor.output_init_gain=-1", "actor.output_init_gain: -1 is outside [0, 1000]"),
  ("actor.holding_init_std=fast", "actor.holding_init_std: expected a finite number, got 'fast'"),
  ("algorithm.learning_rate=0", "learning_rate: 0.0 is outside"),
  ("algorithm.learning_rate=nan", "expected a float"),
  ("algorithm.learning_rate=1e400", "expected a finite number"),
  ("algorithm.gamma=1.5", "gamma: 1.5 is outside"),
  ("algorithm.lam=0", "lam: 0.0 is outside"),
  ("algorithm.num_mini_batches=0", "num_mini_batches: expected an integer >= 1"),
  ("algorithm.num_mini_batches=100000", "more minibatches than the"),
  ("algorithm.max_grad_norm=-1", "max_grad_norm"),
  ("algorithm.desired_kl=0", "desired_kl"),
  ("algorithm.entropy_coef=-0.1", "entropy_coef"),
  ("algorithm.schedule=sometimes", "schedule: 'sometimes' is not one of adaptive, fixed"),
  ("num_steps_per_env=0", "num_steps_per_env: expected an integer in 1..65536, got 0"),
  ("save_interval=0", "save_interval"),
  ("actor.hidden_dims=[512, 0]", "actor.hidden_dims[1]"),
  ("actor.activation=softmax", "actor.activation"),
  ("actor.hidden_privileged=['pose']", "actor.hidden_privileged: a list of h_t's terms (position, orientation,"),
  ("actor.hidden_privileged=position", "actor.hidden_privileged: expected a list"),
  ("critic.class_name=os:system", "critic.class_name: 'os:system' is not one of MLPModel"),
  ("obs_groups.actor=['secret']", "obs_groups.actor"),
  ("reward.theta1=0", "reward.theta1"),
  ("reward.theta2=100", "reward.theta2"),
  ("reward.c_term=1e400", "reward.c_term: expected a finite number"),
])
def test_values_ppo_and_torch_cannot_take_are_one_line_exit_2(tmp_path, capsys, setting, message):
  capsys.readouterr()
  assert main(["train", "--task", "primitive_a", "--device", "cpu", "--num-envs", "4", "--log-dir",
               str(tmp_path / "run"), "--set", setting]) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], lines
  assert not (tmp_path / "run").exists()


def test_student_settings_are_checked(tmp_path, capsys):
  pi_needs_action = "train_pi: the student's π learns from the action loss"
  for task, setting, message in (("primitive_a", "learning_rate=-1.0", "learning_rate"),
                                 ("primitive_a", "kernels=[40, 5, 5]", "used up"),
                                 ("primitive_a", "strides=[2, 1]", "one stride per kernel"),
                                 ("primitive_a", "max_grad_norm=0.0", "max_grad_norm"),
                                 ("primitive_a", "loss=actions", "loss: 'actions' is not one of latent, action, both"),
                                 ("primitive_c", "train_pi=True", pi_needs_action),  # c: latent matching
                                 ("primitive_a", "loss=latent", pi_needs_action),  # a: train_pi by default
                                 ("primitive_a", "train_pi=1", "--set train_pi: expected a bool")):
    capsys.readouterr()
    assert main(["train", "--task", task, "--stage", "student", "--teacher", __file__, "--device", "cpu",
                 "--log-dir", str(tmp_path / "s"), "--set", setting]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines


@FUZZ
@given(env=st.dictionaries(st.sampled_from(["WORLD_SIZE", "RANK", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "MASTER_PORT"]),
                           st.one_of(st.integers(-3, 70000).map(str), st.text(max_size=4)), max_size=5))
def test_torch_distributed_variables_pass_or_are_one_error(env):
  try:
    validate_distributed_env(env)
  except ApricotError as exc:
    assert "environment variable" in str(exc)
  else:
    world = int(env.get("WORLD_SIZE", 1))
    assert world >= 1 and 0 <= int(env.get("RANK", 0)) < world


def test_a_bad_rank_variable_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
  monkeypatch.setenv("WORLD_SIZE", "2")
  monkeypatch.setenv("RANK", "abc")
  assert main(["train", "--task", "primitive_a", "--device", "cpu", "--log-dir", str(tmp_path / "r")]) == 2
  assert "RANK='abc': expected an integer" in capsys.readouterr().err


# -- checkpoints ---------------------------------------------------------------------------------

def _checkpoint() -> dict:
  """A small teacher checkpoint of the layout train() writes (weights of a toy size)."""
  task = get_task("primitive_a")
  env = task.env_config(SimConfig(num_envs=4, device="cpu"))
  meta = {"task": task.name, "train": task.ppo_config(), "env": env.to_dict(),
          "args": {"task": task.name, "overrides": []}}
  weights = {"mlp.0.weight": torch.zeros(2, 3), "mlp.0.bias": torch.zeros(2), "distribution.std_param": torch.ones(2)}
  return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "stage": "teacher", "task": task.name,
          "iteration": 3, "config": json.dumps(meta), "versions": {"torch": str(torch.__version__)},
          "rng_torch": torch.get_rng_state(), "env_counter": 7, "actor_state_dict": weights,
          "critic_state_dict": dict(weights), "optimizer_state_dict": {"state": {}, "param_groups": []}}


CONFIG_FIELDS = ["train.algorithm.learning_rate", "train.num_steps_per_env", "train.actor.hidden_dims",
                 "train.actor.distribution_cfg.init_std", "env.episode_length", "env.history", "env.reward.theta1",
                 "env.sim.num_envs", "env.sim.friction_range", "env.sim.shape_set", "env.crossing_finger",
                 "env.max_speed", "env.reward_kind", "args.overrides", "env", "train"]
JUNK = st.one_of(st.floats(allow_nan=True), st.integers(-10**20, 10**20), st.booleans(), st.none(), st.text(max_size=5),
                 st.lists(st.integers(-3, 3), max_size=3), st.dictionaries(st.text(max_size=2), st.integers(), max_size=2))


def _set_path(tree: dict, path: str, value) -> None:
  *parents, last = path.split(".")
  for p in parents:
    tree = tree[p]
  tree[last] = value


def test_a_checkpoint_of_trains_layout_loads(tmp_path):
  path = tmp_path / "ok.pt"
  save_checkpoint(path, _checkpoint())
  assert load_checkpoint(path)["iteration"] == 3


@FUZZ
@given(field=st.sampled_from(["stage", "task", "iteration", "env_counter", "rng_torch", "versions", "config",
                              "actor_state_dict", "critic_state_dict"]), value=JUNK)
def test_random_checkpoint_fields_are_refused_in_one_line(tmp_path, field, value):
  ckpt = _checkpoint()
  ckpt[field] = value
  path = tmp_path / "fuzz.pt"
  save_checkpoint(path, ckpt)
  before = path.read_bytes()
  try:
    load_checkpoint(path)
  except ApricotError as exc:
    assert "\n" not in str(exc)
  assert path.read_bytes() == before


@FUZZ
@given(field=st.sampled_from(CONFIG_FIELDS), value=JUNK)
def test_random_config_fields_are_refused_in_one_line(tmp_path, field, value):
  ckpt = _checkpoint()
  meta = json.loads(ckpt["config"])
  _set_path(meta, field, value)
  ckpt["config"] = json.dumps(meta)
  path = tmp_path / "fuzz.pt"
  save_checkpoint(path, ckpt)
  try:
    load_checkpoint(path)
  except ApricotError as exc:
    assert "\n" not in str(exc)


@pytest.mark.parametrize("edit, message", [
  (lambda c: c.update(iteration=-4), "iteration"),
  (lambda c: c.update(iteration="7"), "iteration: expected an integer"),
  (lambda c: c.update(rng_torch=torch.zeros(3)), "rng_torch"),
  (lambda c: c["critic_state_dict"].update({"mlp.0.bias": torch.tensor([math.nan, 0.0])}), "non-finite"),
  (lambda c: c.update(config="{not json"), "config: missing or not JSON"),
  (lambda c: c.update(stage="oracle"), "stage: 'oracle' is not one of"),
])
def test_edited_checkpoints_are_one_line_exit_2(tmp_path, capsys, edit, message):
  ckpt = _checkpoint()
  edit(ckpt)
  path = tmp_path / "edited.pt"
  save_checkpoint(path, ckpt)
  capsys.readouterr()
  assert main(["export", "--checkpoint", str(path), "--onnx", str(tmp_path / "out.onnx")]) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], lines
  assert sorted(p.name for p in tmp_path.iterdir()) == ["edited.pt"]


@pytest.mark.parametrize("finger", [-1, 4, 1.5, "T"])
def test_a_stored_lifted_finger_that_is_no_finger_is_refused(finger):
  from apricot.env.config import EnvConfig
  from apricot.rl.validate import validate_env_config
  from apricot.sim.scene import SceneConfig
  validate_env_config(EnvConfig(sim=SimConfig(scene=SceneConfig(lifted_finger=3))))
  with pytest.raises(ApricotError, match="lifted_finger"):
    validate_env_config(EnvConfig(sim=SimConfig(scene=SceneConfig(lifted_finger=finger))))


@pytest.mark.parametrize("condim, torsion", [(5, 0.01), (2, 0.01), (4, -0.01), (4, float("nan"))])
def test_a_stored_contact_model_outside_mujocos_is_refused(condim, torsion):
  from apricot.env.config import EnvConfig
  from apricot.rl.validate import validate_env_config
  from apricot.sim.scene import SceneConfig
  scene = SceneConfig(object_condim=condim, object_torsional_friction=torsion)
  with pytest.raises(ApricotError, match="object_condim|object_torsional_friction"):
    validate_env_config(EnvConfig(sim=SimConfig(scene=scene)))
