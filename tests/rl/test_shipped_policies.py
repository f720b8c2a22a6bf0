"""The policies that ship in policies/ (inference weights only) and the export that makes them:
each file reads with torch.load(weights_only=True), names its task, holds no critic, optimiser or
RNG state, and acts like the checkpoint it was cut from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from apricot.cli import main
from apricot.env.vec_env import ApricotEnv
from apricot.rl.checkpoint import INFERENCE_KEYS, load_checkpoint
from apricot.rl.policy import Actor, load_policy
from apricot.tasks import get_task

POLICIES = Path(__file__).resolve().parents[2] / "policies"
SHIPPED = sorted(POLICIES.glob("*.pt"))
LEFT_OUT = ("critic_state_dict", "optimizer_state_dict", "rng_torch", "env_counter", "curriculum")


def _act(policy, bank, seed=0):
  env = ApricotEnv(policy.env_config(4, "cpu", seed), bank, start_rows=np.arange(4))
  with torch.inference_mode():
    return Actor(policy, env).act(env.get_observations())


@pytest.mark.slow
def test_export_keeps_what_acting_needs_and_acts_the_same(bank_file, bank_report, tmp_path, capsys):
  from apricot.rl.run import RunConfig
  from apricot.rl.train import train

  full = train(RunConfig(task="primitive_a", num_envs=4, device="cpu", bank=str(bank_file), max_iterations=1,
                         log_dir=str(tmp_path / "run"), overrides=("num_steps_per_env=8",)), log=lambda s: None)
  out = tmp_path / "a.pt"
  assert main(["export", "--checkpoint", str(full), "--policy", str(out)]) == 0
  assert "inference weights only" in capsys.readouterr().out
  cut = torch.load(out, weights_only=True)
  assert not set(LEFT_OUT) & set(cut) and set(INFERENCE_KEYS["teacher"]) <= set(cut)
  assert out.stat().st_size < 0.5 * Path(full).stat().st_size
  bank = bank_report.bank.select(np.arange(4))
  torch.testing.assert_close(_act(load_policy(out), bank), _act(load_policy(full), bank))
  assert main(["export", "--checkpoint", str(full)]) == 2
  assert main(["export", "--checkpoint", str(full), "--policy", str(full)]) == 2


@pytest.mark.skipif(not SHIPPED, reason="no policy shipped yet")
def test_shipped_policies_load_name_their_task_and_act(bank_report):
  assert sum(p.stat().st_size for p in SHIPPED) <= 10e6, "policies/ holds more than 10 MB"
  readme = (POLICIES / "README.md").read_text()
  for path in SHIPPED:
    raw = torch.load(path, weights_only=True)
    assert not set(LEFT_OUT) & set(raw), (path.name, sorted(raw))
    policy = load_policy(path)
    assert path.name.startswith(policy.task) and policy.stage in path.name, path.name
    assert path.name in readme, f"{path.name} has no provenance in policies/README.md"
    ckpt = load_checkpoint(path)
    assert set(INFERENCE_KEYS[policy.stage]) <= set(ckpt)
    actions = _act(policy, bank_report.bank.select(np.arange(4)))
    task = get_task(policy.task)
    assert actions.shape == (4, 13) and torch.isfinite(actions).all() and task.crossing_finger is not None
