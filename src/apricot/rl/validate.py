"""Values PPO, torch and the kernels cannot take, refused before any work starts: the task's
PPO config, reward and episode settings after `--set`, the student's config, the environment
variables torch.distributed reads, and a checkpoint's fields. Each failure is one ApricotError
naming the field."""

from __future__ import annotations

import json
import math
import os

import torch

from apricot.env.config import EnvConfig
from apricot.env.task import TaskSpec
from apricot.errors import ApricotError
from apricot.kernels.observation import PRIV_TERMS
from apricot.rl.models import ACTOR_CLASSES, DISTRIBUTIONS
from apricot.sim.shapes import SHAPE_SETS

ACTIVATIONS = ("elu", "selu", "relu", "crelu", "lrelu", "tanh", "sigmoid", "softplus", "gelu", "swish", "mish",
               "identity")
"""rsl-rl's resolve_nn_activation names."""
OBS_GROUPS = ("policy", "privileged")
"""The observation groups ApricotEnv provides."""
CRITIC_CLASSES = ("MLPModel",)
ALGORITHMS = ("PPO",)
SCHEDULES = ("adaptive", "fixed")
STD_TYPES = ("scalar", "log")
LOGGERS = ("tensorboard",)
"""What apricot's runs log to (rsl-rl's other writers need accounts and network)."""
MAX_ANGLE = 4 * math.pi
"""Termination angles beyond 4π can never be reached: a typo, not a setting."""


class ConfigError(ApricotError):
  """A configuration value PPO, torch or the kernels cannot take."""


# -- single values ----------------------------------------------------------------------------

def _is_number(v) -> bool:
  return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_int(v) -> bool:
  return isinstance(v, int) and not isinstance(v, bool)


def number(where: str, v, low: float = -math.inf, high: float = math.inf, low_open: bool = False,
           high_open: bool = False) -> float:
  """A finite number in [low, high] (an open end with low_open / high_open)."""
  if not _is_number(v) or not math.isfinite(v):
    raise ConfigError(f"{where}: expected a finite number, got {v!r}")
  if v < low or v > high or (low_open and v == low) or (high_open and v == high):
    lo, hi = "(" if low_open else "[", ")" if high_open else "]"
    raise ConfigError(f"{where}: {v!r} is outside {lo}{low:g}, {high:g}{hi}")
  return float(v)


def positive(where: str, v) -> float:
  return number(where, v, 0.0, low_open=True)


def integer(where: str, v, low: int = 1, high: int | None = None) -> int:
  if not _is_int(v):
    raise ConfigError(f"{where}: expected an integer, got {v!r}")
  if v < low or (high is not None and v > high):
    raise ConfigError(f"{where}: expected an integer {'in ' + str(low) + '..' + str(high) if high is not None else '>= ' + str(low)}, got {v}")
  return v


def choice(where: str, v, options) -> str:
  if v not in options:
    raise ConfigError(f"{where}: {v!r} is not one of {', '.join(map(str, options))}")
  return v


def flag(where: str, v) -> bool:
  if not isinstance(v, bool):
    raise ConfigError(f"{where}: expected True or False, got {v!r}")
  return v


def dims(where: str, v, allow_empty: bool = False) -> list[int]:
  """Layer widths: a list of positive integers."""
  if not isinstance(v, (list, tuple)) or (not v and not allow_empty):
    raise ConfigError(f"{where}: expected a list of layer sizes (positive integers), got {v!r}")
  for i, d in enumerate(v):
    integer(f"{where}[{i}]", d, 1, 1 << 16)
  return list(v)


def section(where: str, v) -> dict:
  if not isinstance(v, dict):
    raise ConfigError(f"{where}: expected a section (a dict), got {v!r}")
  return v


# -- the teacher's PPO config, the task's reward and episode ----------------------------------

def validate_ppo_config(cfg: dict, num_envs: int | None = None, where: str = "the PPO config") -> None:
  """rsl-rl's runner config as apricot builds it (apricot.env.task.default_ppo)."""
  section(where, cfg)
  steps = integer("num_steps_per_env", cfg.get("num_steps_per_env"), 1, 1 << 16)
  flag("check_for_nan", cfg.get("check_for_nan", False))
  integer("save_interval", cfg.get("save_interval"), 1)
  choice("logger", cfg.get("logger", "tensorboard"), LOGGERS)
  groups = section("obs_groups", cfg.get("obs_groups"))
  for side in ("actor", "critic"):
    names = groups.get(side)
    if not isinstance(names, (list, tuple)) or not names:
      raise ConfigError(f"obs_groups.{side}: expected a list of observation groups, got {names!r}")
    for n in names:
      choice(f"obs_groups.{side}", n, OBS_GROUPS)
  actor = section("actor", cfg.get("actor"))
  choice("actor.class_name", actor.get("class_name"), tuple(ACTOR_CLASSES))
  dims("actor.hidden_dims", actor.get("hidden_dims"))
  choice("actor.activation", actor.get("activation"), ACTIVATIONS)
  if "encoder_dims" in actor:
    dims("actor.encoder_dims", actor["encoder_dims"], allow_empty=True)
  if "latent_dim" in actor:
    integer("actor.latent_dim", actor["latent_dim"], 1, 1 << 12)
  dist = section("actor.distribution_cfg", actor.get("distribution_cfg"))
  choice("actor.distribution_cfg.class_name", dist.get("class_name"), tuple(DISTRIBUTIONS))
  if "init_std" in dist:
    number("actor.distribution_cfg.init_std", dist["init_std"], 0.0, 1e3, low_open=True)
  if "std_type" in dist:
    choice("actor.distribution_cfg.std_type", dist["std_type"], STD_TYPES)
  if actor.get("output_init_gain") is not None:
    number("actor.output_init_gain", actor["output_init_gain"], 0.0, 1e3)
  if actor.get("holding_init_std") is not None:
    number("actor.holding_init_std", actor["holding_init_std"], 0.0, 1e3, low_open=True)
    if dist.get("class_name") != "GaussianDistribution":
      raise ConfigError("actor.holding_init_std: needs actor.distribution_cfg.class_name GaussianDistribution")
  hidden = actor.get("hidden_privileged")
  if hidden is not None:
    if not isinstance(hidden, (list, tuple)) or any(name not in PRIV_TERMS for name in hidden):
      raise ConfigError(f"actor.hidden_privileged: a list of h_t's terms ({', '.join(PRIV_TERMS)}), got {hidden!r}")
  critic = section("critic", cfg.get("critic"))
  choice("critic.class_name", critic.get("class_name"), CRITIC_CLASSES)
  dims("critic.hidden_dims", critic.get("hidden_dims"))
  choice("critic.activation", critic.get("activation"), ACTIVATIONS)
  flag("critic.obs_normalization", critic.get("obs_normalization", False))
  alg = section("algorithm", cfg.get("algorithm"))
  choice("algorithm.class_name", alg.get("class_name"), ALGORITHMS)
  integer("algorithm.num_learning_epochs", alg.get("num_learning_epochs"), 1, 1 << 12)
  batches = integer("algorithm.num_mini_batches", alg.get("num_mini_batches"), 1)
  if num_envs is not None and batches > num_envs * steps:
    raise ConfigError(f"algorithm.num_mini_batches={batches}: more minibatches than the {num_envs * steps} samples "
                      f"of an iteration ({num_envs} worlds x num_steps_per_env={steps})")
  positive("algorithm.clip_param", alg.get("clip_param"))
  number("algorithm.gamma", alg.get("gamma"), 0.0, 1.0, low_open=True)
  number("algorithm.lam", alg.get("lam"), 0.0, 1.0, low_open=True)
  number("algorithm.value_loss_coef", alg.get("value_loss_coef"), 0.0)
  flag("algorithm.use_clipped_value_loss", alg.get("use_clipped_value_loss", True))
  number("algorithm.entropy_coef", alg.get("entropy_coef"), 0.0)
  number("algorithm.learning_rate", alg.get("learning_rate"), 0.0, 1.0, low_open=True)
  positive("algorithm.max_grad_norm", alg.get("max_grad_norm"))
  choice("algorithm.schedule", alg.get("schedule"), SCHEDULES)
  if alg.get("desired_kl") is not None or alg.get("schedule") == "adaptive":
    positive("algorithm.desired_kl", alg.get("desired_kl"))


APRICOT_REWARD_RANGES = {
  "theta1": (0.0, MAX_ANGLE, True), "theta2": (0.0, MAX_ANGLE, True), "det_to_face": (0.0, 1.0, False),
  "det_max_stage": (0.0, 2.0, False), "angle_term_stage": (2.0, 3.0, False),
  "yaw_min_stage": (0.0, 3.0, False), "drop_distance": (0.0, 1.0, True),
  "c_release": (0.0, 10.0, False), "w_load": (0.0, 10.0, False), "w_span": (0.0, 1e3, False),
  "span_margin": (0.0, 0.1, False), "mates_margin": (0.0, 0.1, False),
  "span_bonus": (0.0, 0.2, False),
  "rot_from_grasp": (0.0, 1.0, False), "pos_from_grasp": (0.0, 1.0, False),
}
"""(low, high, low open) of the reward fields with a range; every other field: finite (next_finger:
-1 or a finger, validate_reward)."""
ROTATION_REWARD_RANGES = {
  "kind": (0, 1, False), "rate_clip": (0.0, 1e3, True), "yaw_tolerance": (0.0, math.pi, True),
  "drop_distance": (0.0, 1.0, True), "control_dt": (0.0, 10.0, True),
}


def validate_reward(reward: dict, kind: str, where: str = "reward") -> None:
  section(where, reward)
  ranges = APRICOT_REWARD_RANGES if kind == "apricot" else ROTATION_REWARD_RANGES
  for key, value in reward.items():
    name = f"{where}.{key}"
    if key in ranges:
      low, high, low_open = ranges[key]
      number(name, value, low, high, low_open=low_open)
    else:
      number(name, value)
  if kind == "apricot" and "next_finger" in reward and float(reward["next_finger"]) not in (-1.0, 0.0, 1.0, 2.0, 3.0):
    raise ConfigError(f"{where}.next_finger: expected -1 (none) or a finger 0..3 (T, I, M, R), "
                      f"got {reward['next_finger']}")
  if kind != "apricot":
    integer(f"{where}.kind", reward.get("kind"), 0, 1)
    if reward.get("direction") not in (-1, 1, -1.0, 1.0):
      raise ConfigError(f"{where}.direction: expected +1 or -1, got {reward.get('direction')!r}")


def validate_task(task: TaskSpec, num_envs: int | None = None) -> None:
  """A task as `--set` left it: its PPO config, reward, episode length and action scale."""
  validate_ppo_config(task.ppo, num_envs)
  validate_reward(task.reward, task.reward_kind)
  integer("episode_length", task.episode_length, 1, 1 << 20)
  number("action_scale", task.action_scale, 0.0, 10.0, low_open=True)


def validate_env_config(env: EnvConfig, where: str = "env") -> None:
  """An EnvConfig as a checkpoint stored it: every field of the type and range the env takes."""
  if env.crossing_finger is not None:
    integer(f"{where}.crossing_finger", env.crossing_finger, 0, 3)
  choice(f"{where}.reward_kind", env.reward_kind, ("apricot", "rotation"))
  validate_reward(env.reward, env.reward_kind, f"{where}.reward")
  integer(f"{where}.episode_length", env.episode_length, 1, 1 << 20)
  number(f"{where}.action_scale", env.action_scale, 0.0, 10.0, low_open=True)
  number(f"{where}.joint_noise", env.joint_noise, 0.0, 1.0)
  integer(f"{where}.history", env.history, 1, 1 << 12)
  integer(f"{where}.teacher_frames", env.teacher_frames, 1, 1 << 12)
  positive(f"{where}.max_speed", env.max_speed)
  sim = env.sim
  integer(f"{where}.sim.num_envs", sim.num_envs, 1)
  if sim.device is not None and not isinstance(sim.device, str):
    raise ConfigError(f"{where}.sim.device: expected a device name, got {sim.device!r}")
  choice(f"{where}.sim.shape_set", sim.shape_set, tuple(SHAPE_SETS))
  fr = sim.friction_range
  if not isinstance(fr, tuple) or len(fr) != 2:
    raise ConfigError(f"{where}.sim.friction_range: expected (low, high), got {fr!r}")
  low = number(f"{where}.sim.friction_range[0]", fr[0], 0.0, 10.0, low_open=True)
  if number(f"{where}.sim.friction_range[1]", fr[1], 0.0, 10.0, low_open=True) < low:
    raise ConfigError(f"{where}.sim.friction_range: low above high in {fr!r}")
  integer(f"{where}.sim.decimation", sim.decimation, 1, 1000)
  integer(f"{where}.sim.nconmax", sim.nconmax, 1, 1 << 16)
  integer(f"{where}.sim.njmax", sim.njmax, 1, 1 << 16)
  integer(f"{where}.sim.seed", sim.seed, 0, 2**63 - 1)
  scene = sim.scene
  if scene.hand_xml is not None and not isinstance(scene.hand_xml, str):
    raise ConfigError(f"{where}.sim.scene.hand_xml: expected a path, got {scene.hand_xml!r}")
  pos = scene.object_pos
  if not isinstance(pos, tuple) or len(pos) != 3:
    raise ConfigError(f"{where}.sim.scene.object_pos: expected (x, y, z), got {pos!r}")
  for i, v in enumerate(pos):
    number(f"{where}.sim.scene.object_pos[{i}]", v, -1.0, 1.0)
  positive(f"{where}.sim.scene.object_density", scene.object_density)
  condim = f"{where}.sim.scene.object_condim"
  choice(condim, integer(condim, scene.object_condim, 3, 6), (3, 4, 6))
  number(f"{where}.sim.scene.object_torsional_friction", scene.object_torsional_friction, 0.0, 1.0)
  if scene.lifted_finger is not None:
    integer(f"{where}.sim.scene.lifted_finger", scene.lifted_finger, 0, 3)


# -- the student -------------------------------------------------------------------------------

def validate_student_config(cfg: dict, where: str = "the student config") -> None:
  """StudentConfig's fields (as a dict): the temporal conv net must be buildable over the history."""
  section(where, cfg)
  history = integer("history", cfg.get("history"), 1, 1 << 12)
  dims("frame_dims", cfg.get("frame_dims"), allow_empty=True)
  integer("channels", cfg.get("channels"), 1, 1 << 12)
  kernels, strides = cfg.get("kernels"), cfg.get("strides")
  dims("kernels", kernels)
  dims("strides", strides)
  if len(kernels) != len(strides):
    raise ConfigError(f"kernels and strides: one stride per kernel, got {len(kernels)} kernels, {len(strides)} strides")
  length = history
  for i, (k, s) in enumerate(zip(kernels, strides)):
    length = (length - k) // s + 1
    if length < 1:
      raise ConfigError(f"kernels/strides: the history of {history} frames is used up by convolution {i} "
                        f"(kernel {k}, stride {s}); raise history or shrink the kernels")
  choice("activation", cfg.get("activation"), ACTIVATIONS)
  loss = choice("loss", cfg.get("loss", "latent"), ("latent", "action", "both"))  # absent in older checkpoints
  if flag("train_pi", cfg.get("train_pi", False)) and loss == "latent":
    raise ConfigError("train_pi: the student's π learns from the action loss; set loss=action or loss=both")
  integer("num_steps_per_env", cfg.get("num_steps_per_env"), 1, 1 << 16)
  integer("num_learning_epochs", cfg.get("num_learning_epochs"), 1, 1 << 12)
  integer("num_mini_batches", cfg.get("num_mini_batches"), 1)
  number("learning_rate", cfg.get("learning_rate"), 0.0, 1.0, low_open=True)
  positive("max_grad_norm", cfg.get("max_grad_norm"))
  integer("eval_interval", cfg.get("eval_interval"), 0)
  integer("save_interval", cfg.get("save_interval"), 0)


# -- torch.distributed's environment ------------------------------------------------------------

def validate_distributed_env(environ=os.environ) -> None:
  """RANK, LOCAL_RANK, WORLD_SIZE (and LOCAL_WORLD_SIZE, MASTER_PORT) as torchrun sets them:
  integers, ranks below the world size."""
  values = {}
  for name in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "MASTER_PORT"):
    text = environ.get(name)
    if text is None:
      continue
    try:
      values[name] = int(text)
    except ValueError:
      raise ConfigError(f"environment variable {name}={text!r}: expected an integer") from None
  world = values.get("WORLD_SIZE", 1)
  if world < 1:
    raise ConfigError(f"environment variable WORLD_SIZE={world}: expected at least 1")
  for name in ("RANK", "LOCAL_RANK"):
    if name in values and not 0 <= values[name] < world:
      raise ConfigError(f"environment variable {name}={values[name]}: expected 0..{world - 1} (WORLD_SIZE={world})")
  if "LOCAL_WORLD_SIZE" in values and not 1 <= values["LOCAL_WORLD_SIZE"] <= world:
    raise ConfigError(f"environment variable LOCAL_WORLD_SIZE={values['LOCAL_WORLD_SIZE']}: expected 1..{world}")
  if "MASTER_PORT" in values and not 1 <= values["MASTER_PORT"] <= 65535:
    raise ConfigError(f"environment variable MASTER_PORT={values['MASTER_PORT']}: expected 1..65535")
  if world > 1 and "RANK" not in values:
    raise ConfigError(f"environment variable WORLD_SIZE={world} without RANK: start ranks with `apricot train --gpus N`")


# -- checkpoints -------------------------------------------------------------------------------

TEACHER_STATE = ("actor_state_dict", "critic_state_dict", "optimizer_state_dict")
STUDENT_STATE = ("encoder_state_dict", "pi_state_dict", "teacher_actor_state_dict", "optimizer_state_dict")


def _tensors(where: str, tree, finite: bool = True) -> None:
  """Every leaf of a state dict is a tensor, a number, a string or None; floating tensors finite."""
  if isinstance(tree, dict):
    for k, v in tree.items():
      _tensors(f"{where}.{k}", v, finite)
  elif isinstance(tree, (list, tuple)):
    for i, v in enumerate(tree):
      _tensors(f"{where}[{i}]", v, finite)
  elif isinstance(tree, torch.Tensor):
    if finite and tree.is_floating_point() and not bool(torch.isfinite(tree).all()):
      raise ConfigError(f"{where} holds non-finite values (NaN or inf)")
  elif not (tree is None or isinstance(tree, (bool, int, float, str))):
    raise ConfigError(f"{where}: unexpected {type(tree).__name__}")


def validate_checkpoint(ckpt: dict, path) -> None:
  """An apricot checkpoint's fields one by one, before anything uses them: what a resumed run,
  an evaluation or an export reads must be of the type and range it was written with."""
  try:
    _validate_checkpoint(ckpt)
  except ConfigError as exc:
    raise ConfigError(f"checkpoint {path}: {exc}") from None


def _validate_checkpoint(ckpt: dict) -> None:
  stage = choice("stage", ckpt.get("stage"), ("teacher", "student"))
  task = ckpt.get("task")
  if not isinstance(task, str) or not task:
    raise ConfigError(f"task: expected a task name, got {task!r}")
  integer("iteration", ckpt.get("iteration"), 0)
  if "env_counter" in ckpt:
    integer("env_counter", ckpt["env_counter"], 0, 2**63 - 1)
  rng = ckpt.get("rng_torch")
  if rng is not None and (not isinstance(rng, torch.Tensor) or rng.dtype != torch.uint8 or rng.dim() != 1):
    raise ConfigError("rng_torch: expected torch's RNG state (a 1-D uint8 tensor)")
  if "versions" in ckpt and not (isinstance(ckpt["versions"], dict)
                                 and all(isinstance(v, str) for v in ckpt["versions"].values())):
    raise ConfigError("versions: expected a dict of version strings")
  config = ckpt.get("config")
  try:
    meta = json.loads(config)
  except (TypeError, ValueError):
    raise ConfigError("config: missing or not JSON") from None
  section("config", meta)
  env = section("config.env", meta.get("env"))
  try:
    validate_env_config(EnvConfig.from_dict(env), "config.env")
  except ConfigError:
    raise
  except ApricotError as exc:
    raise ConfigError(f"config.env: {exc}") from None
  except (TypeError, ValueError, KeyError, AttributeError) as exc:
    raise ConfigError(f"config.env is malformed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") \
      from None
  args = meta.get("args", {})
  section("config.args", args)
  overrides = args.get("overrides", ())
  if not isinstance(overrides, (list, tuple)) or not all(isinstance(o, str) for o in overrides):
    raise ConfigError(f"config.args.overrides: expected a list of KEY=VALUE strings, got {overrides!r}")
  if stage == "teacher":
    if "train" in meta:
      validate_ppo_config(meta["train"], where="config.train")
    names = TEACHER_STATE
  else:
    validate_student_config(section("config.student", meta.get("student")))
    names = STUDENT_STATE
    stored_dims = section("dims", ckpt.get("dims"))
    for k, v in stored_dims.items():
      integer(f"dims.{k}", v, 1, 1 << 20)
    if not isinstance(ckpt.get("teacher_config"), str):
      raise ConfigError("teacher_config: expected the teacher's config as JSON text")
    if "pi_folded" in ckpt:
      flag("pi_folded", ckpt["pi_folded"])
    if "best_student_success" in ckpt:
      number("best_student_success", ckpt["best_student_success"], -1.0, 1.0)
  for name in names:
    if name in ckpt:
      state = section(name, ckpt[name])
      _tensors(name, state)


def nonfinite_state(ckpt: dict) -> str | None:
  """Where a checkpoint's weights or optimiser state hold NaN or inf (a diverged run), or None."""
  for name in dict.fromkeys(TEACHER_STATE + STUDENT_STATE):
    if name in ckpt:
      try:
        _tensors(name, ckpt[name])
      except ConfigError as exc:
        return str(exc)
  return None
