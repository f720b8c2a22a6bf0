"""The shipped grasp holds with the fingers pointing down, and files from before it are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from apricot.errors import ApricotError
from apricot.sim.bank import Bank, BankConfig, BankError, format_report, generate_bank, load_bank, save_bank
from apricot.sim.grasp import GRASP_FILE, load_grasp


@pytest.fixture(scope="module")
def upright_report():
  """4 tries per training shape of the shipped grasp (fixed seed: a regression check)."""
  return generate_bank(BankConfig(num_envs=36, device="cpu", seed=5))


def test_shipped_grasp_holds_upright(upright_report):
  """The targets of docs/design.md §7: mean Σθ of T, I, M ≤ 35°, each ≤ 30°, and it holds."""
  r = upright_report
  theta = np.degrees(r.theta)
  assert theta.shape == (len(r.bank), 4) and np.isfinite(theta).all()
  assert theta[:, :3].sum(axis=1).mean() <= 35.0
  assert np.all(theta[:, :3].mean(axis=0) <= 30.0), theta.mean(axis=0)
  assert r.kept.sum() >= 0.5 * r.tried.sum() and np.all(r.kept >= 1), r.kept
  text = format_report(r)
  assert "sum T+I+M" in text and "mean pointing angle over the bank: T " in text


def test_grasp_file_without_version_is_refused(tmp_path):
  data = json.loads(GRASP_FILE.read_text())
  assert data["version"] == 2
  old = tmp_path / "old.json"
  old.write_text(json.dumps({k: v for k, v in data.items() if k != "version"}))
  with pytest.raises(ApricotError, match="out of date") as exc:
    load_grasp(old)
  message = str(exc.value)
  assert "\n" not in message and f"apricot grasp-search --out {old}" in message
  assert np.allclose(load_grasp().ctrl, data["ctrl"])


def test_version_1_bank_is_refused(tmp_path):
  n = 2
  bank = Bank(qpos=np.zeros((n, 23)), qvel=np.zeros((n, 22)), ctrl=np.zeros((n, 13)),
              shape_id=np.zeros(n, dtype=np.int32), friction=np.ones(n, dtype=np.float32),
              contacts=np.zeros((n, 12), dtype=np.int8))
  good = tmp_path / "good.npz"
  save_bank(good, bank)
  assert len(load_bank(good, nq=23, nv=22, nu=13)) == n
  old = tmp_path / "old.npz"
  data = dict(np.load(good))
  data["version"] = np.array(1)
  np.savez(old, **data)
  with pytest.raises(BankError, match="made before the upright grasp") as exc:
    load_bank(old)
  message = str(exc.value)
  assert "\n" not in message and f"apricot states --out {old}" in message
