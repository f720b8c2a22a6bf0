"""Fault tolerance: NaN worlds, buffer overflow, interrupted saves, hostile files, determinism."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import time

import pytest
import torch

from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.rl.checkpoint import load_checkpoint, save_checkpoint
from apricot.rl.run import RunConfig
from apricot.rl.train import train
from apricot.sim.bank import save_bank
from apricot.sim.worlds import SimConfig


def test_nan_worlds_are_reset_and_counted(bank_report):
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=8, device="cpu", seed=3)), bank_report.bank)
  zeros = torch.zeros(8, env.num_actions)
  for _ in range(3):
    env.step(zeros)
  bad = [1, 4, 6]
  env.sim.qpos[bad, 2] = float("nan")
  env.sim.qvel[bad[0], 0] = float("inf")
  obs, rew, done, extras = env.step(zeros)
  assert torch.equal((env.broken & 1).nonzero().flatten(), torch.tensor(bad))
  assert bool(done[bad].all())
  assert torch.isfinite(rew).all() and all(torch.isfinite(v).all() for v in obs.values())
  assert torch.isfinite(env.sim.qpos).all() and torch.isfinite(env.sim.qvel).all()
  assert extras["log"]["Faults/nan_or_blowup_resets"] == 3
  assert int(env.episode_stats.faults_total[0]) == 3


@pytest.mark.slow
def test_training_survives_nan_worlds(bank_report, tmp_path, monkeypatch):
  """NaN written into k of N worlds mid-rollout: PPO keeps going, the counter reads k."""
  from apricot.rl import train as train_module

  real_init = ApricotEnv.__init__
  injected = {}

  def init_and_arm(self, *args, **kwargs):
    real_init(self, *args, **kwargs)
    real_step, calls = self.step, {"n": 0}

    def step(actions):
      calls["n"] += 1
      if calls["n"] == 10:
        self.sim.qpos[[0, 2], 0] = float("nan")
        injected["env"] = self
      return real_step(actions)

    self.step = step

  monkeypatch.setattr(train_module.ApricotEnv, "__init__", init_and_arm)
  bank = tmp_path / "bank.npz"
  save_bank(bank, bank_report.bank)
  out = train(RunConfig(task="primitive_a", num_envs=8, device="cpu", max_iterations=2, log_dir=str(tmp_path / "r"),
                        bank=str(bank)), log=lambda s: None)
  assert load_checkpoint(out)["iteration"] == 1
  assert int(injected["env"].episode_stats.faults_total[0]) == 2


@pytest.mark.slow
def test_overflowing_worlds_are_reset_and_a_persistent_overflow_stops_the_run(bank_report, tmp_path):
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=4, device="cpu", nconmax=1, njmax=6)), bank_report.bank)
  _, rewards, dones, _ = env.step(torch.zeros(4, env.num_actions))
  over = (env.broken & 2) != 0
  assert int(over.sum()) > 0
  assert bool(dones[over].all()) and not bool(env.time_outs[over].any())  # terminal for the learner
  c_term = env.cfg.reward["c_term"]
  assert torch.allclose(rewards[over], torch.full_like(rewards[over], -c_term))  # no cheaper than a termination
  term = env.term_names.index("term")
  assert torch.allclose(env.terms[over].sum(dim=1), rewards[over]) and bool((env.terms[over, term] == -c_term).all())
  bank = tmp_path / "bank.npz"
  save_bank(bank, bank_report.bank)
  with pytest.raises(ApricotError, match="raise --nconmax / --njmax"):
    train(RunConfig(task="primitive_a", num_envs=4, device="cpu", max_iterations=20, log_dir=str(tmp_path / "r"),
                    bank=str(bank), nconmax=1, njmax=6), log=lambda s: None)
  assert load_checkpoint(tmp_path / "r" / "model_final.pt")["iteration"] >= 2  # work is saved


_SAVER = """
import sys, torch
from apricot.rl.checkpoint import save_checkpoint
big = torch.zeros(40_000_000)
print("ready", flush=True)
i = 0
while True:
  i += 1
  save_checkpoint(sys.argv[1], {"format": "apricot-checkpoint", "version": 1, "iteration": i, "w": big})
"""


@pytest.mark.slow
def test_sigkill_during_save_leaves_the_previous_checkpoint_loadable(tmp_path):
  path = tmp_path / "ckpt.pt"
  save_checkpoint(path, {"format": "apricot-checkpoint", "version": 1, "iteration": 0, "w": torch.ones(3)})
  proc = subprocess.Popen([sys.executable, "-c", _SAVER, str(path)], stdout=subprocess.PIPE, text=True)
  assert proc.stdout.readline().strip() == "ready"
  time.sleep(1.5)  # several 160 MB saves are under way by now
  os.kill(proc.pid, signal.SIGKILL)
  proc.wait()
  ckpt = torch.load(path, weights_only=True)  # whole and readable (a stand-in dict, not a run's checkpoint)
  assert ckpt["iteration"] >= 0 and ckpt["w"].numel() in (3, 40_000_000)
  leftovers = [p.name for p in tmp_path.iterdir() if p.name != "ckpt.pt"]
  assert all(name.endswith(".tmp") for name in leftovers)


class _Exploit:
  def __reduce__(self):
    return (os.system, (f"touch {_Exploit.marker}",))


def test_a_pickle_that_runs_code_is_rejected(tmp_path):
  marker = tmp_path / "pwned"
  _Exploit.marker = str(marker)
  evil = tmp_path / "evil.pt"
  torch.save({"format": "apricot-checkpoint", "version": 1, "payload": _Exploit()}, evil)
  with pytest.raises(ApricotError, match="cannot be read safely"):
    load_checkpoint(evil)
  assert not marker.exists()
  evil_bank = tmp_path / "evil.npz"
  with open(evil_bank, "wb") as f:
    pickle.dump(_Exploit(), f)
  from apricot.sim.bank import BankError, load_bank

  with pytest.raises(BankError):
    load_bank(evil_bank)
  assert not marker.exists()


def test_same_seed_same_rollout_bitwise(bank_report):
  def rollout():
    env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=6, device="cpu", seed=11)), bank_report.bank)
    gen = torch.Generator().manual_seed(5)
    out = []
    for _ in range(15):
      obs, rew, done, _ = env.step(torch.randn(6, env.num_actions, generator=gen))
      out.append((obs["policy"].clone(), obs["privileged"].clone(), rew.clone(), done.clone()))
    return out

  a, b = rollout(), rollout()
  for x, y in zip(a, b):
    for u, v in zip(x, y):
      assert torch.equal(u, v)


@pytest.mark.slow
def test_same_seed_same_training_within_tolerance(bank_report, tmp_path):
  bank = tmp_path / "bank.npz"
  save_bank(bank, bank_report.bank)
  weights = []
  for run in ("a", "b"):
    out = train(RunConfig(task="primitive_a", num_envs=8, device="cpu", max_iterations=1, seed=7,
                          log_dir=str(tmp_path / run), bank=str(bank)), log=lambda s: None)
    weights.append(load_checkpoint(out)["actor_state_dict"])
  for k in weights[0]:
    torch.testing.assert_close(weights[0][k], weights[1][k], rtol=1e-4, atol=1e-5)
