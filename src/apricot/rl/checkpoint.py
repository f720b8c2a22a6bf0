"""apricot checkpoints: plain dicts of tensors, numbers and strings (torch.load(weights_only=True)
reads them) carrying the format, what made them (task, config, library versions, iteration)
and the RNG streams; written atomically."""

from __future__ import annotations

import json
from importlib.metadata import version
from pathlib import Path

import mujoco
import torch
import warp

import apricot
from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.files import atomic_write
from apricot.rl.validate import validate_checkpoint

CHECKPOINT_FORMAT = "apricot-checkpoint"
CHECKPOINT_VERSION = 1


def versions() -> dict[str, str]:
  out = {"apricot": apricot.__version__, "torch": str(torch.__version__), "warp": str(warp.__version__),
         "mujoco": str(mujoco.__version__)}
  for dist in ("mujoco-warp", "rsl-rl-lib"):
    out[dist] = version(dist)
  return out


def load_checkpoint(path: str | Path) -> dict:
  """Read an apricot checkpoint without running any code from it (weights_only=True)."""
  path = Path(path)
  if not path.exists():
    raise ApricotError(f"checkpoint not found: {path}")
  if not path.is_file():
    raise ApricotError(f"checkpoint {path} is not a regular file")
  try:
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
  except Exception as exc:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    reason = next((ln for ln in lines if "Unsupported global" in ln or "WeightsUnpickler" in ln),
                  lines[0] if lines else type(exc).__name__)
    raise ApricotError(f"checkpoint {path} cannot be read safely (it is corrupt or holds code): {reason[:300]}") from None
  if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
    raise ApricotError(f"{path} is not an apricot checkpoint")
  if ckpt.get("version") != CHECKPOINT_VERSION:
    raise ApricotError(f"{path} has checkpoint version {ckpt.get('version')}; this apricot reads {CHECKPOINT_VERSION}")
  validate_checkpoint(ckpt, path)  # every field before anything uses it
  return ckpt


def save_checkpoint(path: str | Path, ckpt: dict) -> None:
  """Atomically; through a file object, so that a full disk arrives as an OSError (one line)."""

  def write(tmp):
    with open(tmp, "wb") as f:
      torch.save(ckpt, f)

  atomic_write(path, write)


INFERENCE_KEYS = {
  "teacher": ("actor_state_dict",),
  "student": ("dims", "teacher_config", "teacher_actor_state_dict", "encoder_state_dict"),
}
"""What acting needs besides what made the checkpoint: no critic, optimiser, RNG or curriculum."""
OPTIONAL_INFERENCE_KEYS = {"teacher": (), "student": ("pi_folded",)}
"""Present when the run wrote it: pi_folded, a train_pi student's own π stored in place of the
teacher's (which was only its target)."""
_IDENTITY = ("format", "version", "stage", "task", "iteration", "config", "versions")


def inference_weights(ckpt: dict) -> dict:
  """A policy checkpoint cut to what acting needs (for shipping): its identity, config and the
  actor's (or student's) weights, still an apricot checkpoint that load_policy reads."""
  stage = ckpt.get("stage")
  if stage not in INFERENCE_KEYS:
    raise ApricotError(f"not a policy checkpoint (stage {stage!r})")
  keys = (*_IDENTITY, *INFERENCE_KEYS[stage], *OPTIONAL_INFERENCE_KEYS[stage])
  out = {k: ckpt[k] for k in keys if k in ckpt}
  if "pi_state_dict" in ckpt:  # acting needs the student's π only: one π in the file, not two
    out["teacher_actor_state_dict"] = {**ckpt["teacher_actor_state_dict"],
                                       **{f"mlp.{k}": v for k, v in ckpt["pi_state_dict"].items()}}
    out["pi_folded"] = True
  return out


def run_state(stage: str, task: str, iteration: int, meta: dict, env: ApricotEnv) -> dict:
  """The checkpoint fields every runner writes: format, what made it, and the RNG streams."""
  return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "stage": stage, "task": task,
          "iteration": iteration, "config": json.dumps(meta), "versions": versions(),
          "rng_torch": torch.get_rng_state(), "env_counter": env.rng_counter}


def restore_run_state(ckpt: dict, env: ApricotEnv) -> int:
  """Put the RNG streams back; returns the iteration to continue from."""
  torch.set_rng_state(ckpt["rng_torch"])
  env.rng_counter = int(ckpt["env_counter"])
  return int(ckpt["iteration"]) + 1


def checkpoint_meta(ckpt: dict) -> dict:
  """The run's configuration as stored: task, env, PPO or student config, the run's arguments."""
  try:
    meta = json.loads(ckpt["config"])
  except (KeyError, TypeError, ValueError):
    raise ApricotError("the checkpoint's config is missing or not JSON") from None
  if not isinstance(meta, dict) or not isinstance(meta.get("env"), dict):
    raise ApricotError("the checkpoint's config lacks its env settings")
  return meta


def env_config_of(ckpt: dict, **sim_changes) -> EnvConfig:
  """The environment a checkpoint's policy was trained in, with SimConfig fields (num_envs,
  device, seed …) replaced as given: the one place an env config is rebuilt from a checkpoint."""
  return EnvConfig.from_dict(checkpoint_meta(ckpt)["env"], **sim_changes)
