"""Multi-process training on the CPU (gloo): two ranks step their own worlds and end with
identical policy weights; rank 0 alone writes the checkpoint, which resumes on one process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from apricot.rl.checkpoint import load_checkpoint
from apricot.sim.bank import save_bank

pytestmark = pytest.mark.slow  # every test here trains a teacher or runs a CLI process


def test_two_ranks_train_in_step(tmp_path, bank_report):
  bank = tmp_path / "bank.npz"
  save_bank(bank, bank_report.bank)
  cmd = [sys.executable, "-m", "apricot.cli", "train", "--task", "primitive_a", "--num-envs", "4",
         "--max-iterations", "2", "--device", "cpu", "--bank", str(bank), "--log-dir", str(tmp_path / "run"),
         "--gpus", "2"]
  out = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
  text = out.stdout + out.stderr
  assert out.returncode == 0, text[-3000:]
  assert "rank 0/2: 4 worlds on cpu, seed 0 (8 worlds in all)" in text
  assert "rank 1/2: 4 worlds on cpu, seed 1 (8 worlds in all)" in text
  assert "all 2 ranks hold the same policy weights: True" in text
  assert text.count("wrote ") == 1
  ckpt = load_checkpoint(tmp_path / "run" / "model_final.pt")
  assert ckpt["iteration"] == 1
  resumed = subprocess.run([*cmd[:9], "3", *cmd[10:14], "--log-dir", str(tmp_path / "one"), "--resume",
                            str(tmp_path / "run" / "model_final.pt")], capture_output=True, text=True, timeout=900)
  assert resumed.returncode == 0, resumed.stderr[-3000:]
  assert load_checkpoint(tmp_path / "one" / "model_final.pt")["iteration"] == 2


def test_stop_at_stops_every_rank_after_the_same_iteration(tmp_path, bank_report):
  """Rank 0 alone judges --stop-at (tests/rl/scripted_stop_at.py scripts its evaluations); its
  answer is broadcast, so that rank 1 stops after the same iteration instead of waiting in the
  next update's all-reduce."""
  bank = tmp_path / "bank.npz"
  save_bank(bank, bank_report.bank)
  script = Path(__file__).with_name("scripted_stop_at.py")
  cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node=2", "--standalone", str(script), str(bank),
         str(tmp_path / "run")]
  proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
  try:
    text = proc.communicate(timeout=600)[0]
  except subprocess.TimeoutExpired:
    os.killpg(proc.pid, signal.SIGKILL)  # the ranks too, not only torchrun
    pytest.fail("the ranks did not stop together: " + proc.communicate()[0][-3000:])
  assert proc.returncode == 0, text[-3000:]
  assert "--stop-at 60 % reached after iteration 1" in text, text[-3000:]
  assert "all 2 ranks hold the same policy weights: True" in text, text[-3000:]
  assert load_checkpoint(tmp_path / "run" / "model_final.pt")["iteration"] == 1
