"""`--set KEY=VALUE`: change one hyperparameter of a task (PPO config, reward coefficients,
episode length) or of the student from the command line, checked against what exists so
that a typo fails before any work starts."""

from __future__ import annotations

import ast
import dataclasses

from apricot.errors import ApricotError
from apricot.env.task import TaskSpec


def parse(text: str) -> tuple[str, object]:
  """'algorithm.learning_rate=3e-4' → ('algorithm.learning_rate', 0.0003). Values are Python
  literals (numbers, True/False, None, lists); anything else is taken as a string."""
  key, sep, raw = text.partition("=")
  key = key.strip()
  if not sep or not key:
    raise ApricotError(f"--set expects KEY=VALUE, got {text!r}")
  try:
    value = ast.literal_eval(raw.strip())
  except (ValueError, SyntaxError):
    value = raw.strip()
  return key, value


def _checked(key: str, old, new):
  """`new` in the type of `old` (an int where a float was, a list for a tuple)."""
  if old is None:
    return new
  if isinstance(old, bool):
    ok = isinstance(new, bool)
  elif isinstance(old, int):
    ok = isinstance(new, int) and not isinstance(new, bool)
  elif isinstance(old, float):
    ok = isinstance(new, (int, float)) and not isinstance(new, bool)
    new = float(new) if ok else new
  elif isinstance(old, (list, tuple)):
    ok = isinstance(new, (list, tuple))
    new = type(old)(new) if ok else new
  else:
    ok = isinstance(new, type(old))
  if not ok:
    raise ApricotError(f"--set {key}: expected a {type(old).__name__} (now {old!r}), got {new!r}")
  return new


def set_in(tree: dict, key: str, value, what: str) -> None:
  """Set tree[a][b]… for key 'a.b…'; every part must already exist."""
  *path, last = key.split(".")
  node = tree
  for i, part in enumerate(path):
    child = node.get(part) if isinstance(node, dict) else None
    if not isinstance(child, dict):
      where = ".".join(path[:i]) or what
      raise ApricotError(f"--set {key}: {where} has no section {part!r}; sections: "
                         f"{', '.join(k for k, v in node.items() if isinstance(v, dict)) or 'none'}")
    node = child
  if last not in node:
    raise ApricotError(f"--set {key}: unknown key {last!r} in {'.'.join(path) or what}; valid: {', '.join(node)}")
  node[last] = _checked(key, node[last], value)


def apply_to_task(task: TaskSpec, pairs) -> TaskSpec:
  """The task with its overrides: 'reward.X' (a RewardParams field), 'episode_length',
  'action_scale', or a path into the rsl-rl runner config ('algorithm.learning_rate',
  'num_steps_per_env', …)."""
  ppo, reward = task.ppo_config(), dict(task.reward)
  episode_length, action_scale = task.episode_length, task.action_scale
  for text in pairs:
    key, value = parse(text)
    if key == "episode_length":
      episode_length = _checked(key, episode_length, value)
      if episode_length <= 0:
        raise ApricotError(f"--set episode_length: expected a positive integer, got {episode_length}")
    elif key == "action_scale":
      action_scale = _checked(key, action_scale, value)
      if not 0.0 < action_scale < float("inf"):
        raise ApricotError(f"--set action_scale: expected a positive number (rad per step), got {action_scale}")
    elif key.startswith("reward."):
      set_in({"reward": reward}, key, value, task.name)
    else:
      set_in(ppo, key, value, f"{task.name}'s PPO config")
  face = reward.get("det_to_face", 0.0)
  if not 0.0 <= face <= 1.0:  # the weight of r_det's mix of two distances
    raise ApricotError(f"--set reward.det_to_face={face:g}: must be in [0, 1]")
  return dataclasses.replace(task, ppo=ppo, reward=reward, episode_length=episode_length, action_scale=action_scale)


def apply_to_dataclass(cfg, pairs, what: str):
  """A frozen config dataclass with fields replaced ('learning_rate=1e-3')."""
  fields = dataclasses.asdict(cfg)
  for text in pairs:
    key, value = parse(text)
    set_in(fields, key, value, what)
  return dataclasses.replace(cfg, **fields)
