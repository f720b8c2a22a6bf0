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


def _one_line_error(capsys) -> str:
  err = capsys.readouterr().err.strip()
  assert len(err.splitlines()) == 1, err
  return err


def test_a_missing_or_broken_shipped_policy_is_named_with_the_command_that_retrains_it(monkeypatch, tmp_path, capsys):
  from apricot.rl import shipped

  monkeypatch.setattr(shipped, "policies_folder", lambda: tmp_path)
  out = tmp_path / "out" / "a.onnx"
  out.parent.mkdir()
  assert main(["eval", "--chain"]) == 2
  err = _one_line_error(capsys)
  assert "primitive_a_student.pt" in err and "missing" in err
  assert "apricot train --task primitive_a --stage student --teacher policies/primitive_a_teacher.pt" in err
  (tmp_path / "primitive_a_student.pt").write_bytes(b"not a checkpoint")
  assert main(["export", "--onnx", str(out)]) == 2
  err = _one_line_error(capsys)
  assert "cannot be used" in err and "primitive_a_student.pt" in err and "retrain it with" in err
  assert not out.exists()
  if SHIPPED:  # a readable policy under the wrong name is refused too
    (tmp_path / "primitive_a_student.pt").write_bytes((POLICIES / "primitive_a_teacher.pt").read_bytes())
    assert main(["export", "--onnx", str(out)]) == 2
    assert "holds the teacher of primitive_a, not the student" in _one_line_error(capsys)
  assert main(["train", "--task", "primitive_c", "--device", "cpu", "--num-envs", "4", "--log-dir",
               str(tmp_path / "run")]) == 2
  assert "the shipped teacher of primitive_a is missing" in _one_line_error(capsys)
  assert not (tmp_path / "run").exists()


@pytest.mark.skipif(not SHIPPED, reason="no policy shipped yet")
def test_export_defaults_to_a_shipped_student(tmp_path, capsys):
  from apricot.rl.shipped import shipped_prefix

  students = shipped_prefix("student")
  assert [p.path.name for p in students] == [f"{p.task}_student.pt" for p in students]
  assert main(["export", "--onnx", str(tmp_path / "a.onnx")]) == 0
  assert "the shipped student of primitive_a" in capsys.readouterr().out and (tmp_path / "a.onnx").stat().st_size
  assert main(["export", "--onnx", str(tmp_path / "b.onnx"), "--task", "primitive_a", "--checkpoint",
               str(students[0].path)]) == 2
  assert main(["export", "--policy", str(tmp_path / "c.pt")]) == 2


@pytest.mark.slow
@pytest.mark.skipif(not SHIPPED, reason="no policy shipped yet")
def test_primitive_b_without_a_bank_starts_where_the_shipped_teacher_leaves_the_grasps(tmp_path, capsys):
  from apricot.sim.bank import load_bank

  run = tmp_path / "run"
  assert main(["train", "--task", "primitive_b", "--device", "cpu", "--num-envs", "16", "--max-iterations", "1",
               "--crossing-seeds", "0", "--set", "num_steps_per_env=4", "--log-dir", str(run)]) == 0
  out = capsys.readouterr().out
  assert "primitive_b starts where the shipped primitive_a teacher (policies/) leaves 64 generated grasps" in out
  bank = load_bank(run / "bank_primitive_b.npz")
  assert 0 < len(bank) <= 64 and bank.source.startswith("primitive_a@primitive_a_teacher.pt")
  assert f"{len(bank)} starts for primitive_b, saved as" in out and (run / "model_final.pt").exists()
