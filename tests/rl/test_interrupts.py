"""Signals during a run: later signals wait for the final save, an interrupted run exits with
128 + the signal (130 for SIGINT, 143 for SIGTERM) after saving and says where its checkpoint is."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from apricot.errors import Interrupted
from apricot.rl import interrupts
from apricot.rl.checkpoint import load_checkpoint
from apricot.rl.run import RunConfig


def test_signals_during_the_save_wait_for_it():
  with interrupts.catching():
    done = []
    with interrupts.held():
      os.kill(os.getpid(), signal.SIGINT)
      time.sleep(0.01)
      os.kill(os.getpid(), signal.SIGTERM)
      time.sleep(0.01)
      done.append("saved")
    assert done == ["saved"] and interrupts.received() == signal.SIGINT


def test_the_first_signal_interrupts_and_later_ones_are_held():
  with interrupts.catching():
    with pytest.raises(Interrupted) as info:
      os.kill(os.getpid(), signal.SIGTERM)
      time.sleep(1)
    os.kill(os.getpid(), signal.SIGINT)  # a second one, while the first is handled: recorded only
    time.sleep(0.01)
  assert info.value.exit_code == 143 and interrupts.received() == signal.SIGTERM


@pytest.mark.slow
def test_a_double_sigint_during_the_final_save_leaves_model_final(tmp_path, bank_file, monkeypatch):
  """Two SIGINTs a few milliseconds apart arrive while model_final.pt is written (injected into
  the save): the save completes, then the run ends as interrupted (exit 130)."""
  import apricot.rl.run as run_module
  import apricot.rl.train as train_module

  real = run_module.save_checkpoint

  def save_under_fire(path, ckpt):
    if Path(path).name == "model_final.pt":
      os.kill(os.getpid(), signal.SIGINT)
      time.sleep(0.005)
      os.kill(os.getpid(), signal.SIGINT)
    real(path, ckpt)

  monkeypatch.setattr(run_module, "save_checkpoint", save_under_fire)  # the final save (save_final)
  with pytest.raises(Interrupted) as info:
    train_module.train(RunConfig(task="primitive_c", num_envs=8, device="cpu", max_iterations=1, log_dir=str(tmp_path),
                                 bank=str(bank_file), overrides=("num_steps_per_env=4",)), log=lambda s: None)
  assert info.value.exit_code == 130 and "model_final.pt" in info.value.note
  assert load_checkpoint(tmp_path / "model_final.pt")["iteration"] == 0
  assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.slow
def test_repeated_ctrl_c_from_outside_saves_and_exits_130(tmp_path, bank_file):
  cmd = [sys.executable, "-u", "-m", "apricot.cli", "train", "--task", "primitive_c", "--num-envs", "8",
         "--max-iterations", "10000", "--device", "cpu", "--log-dir", str(tmp_path), "--bank", str(bank_file),
         "--set", "num_steps_per_env=4"]
  proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
  seen = []
  try:
    for line in proc.stdout:
      seen.append(line)
      if "Learning iteration 1/" in line:
        for _ in range(6):  # the first stops training, the rest land on the save
          proc.send_signal(signal.SIGINT)
          time.sleep(0.004)
        break
    rest, _ = proc.communicate(timeout=300)
  finally:
    if proc.poll() is None:
      proc.kill()
  out = "".join(seen) + rest
  assert proc.returncode == 130, out[-2000:]
  assert "interrupted (SIGINT): the last finished iteration" in out and "model_final.pt" in out
  assert load_checkpoint(tmp_path / "model_final.pt")["iteration"] >= 0
