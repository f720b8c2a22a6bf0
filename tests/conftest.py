"""Shared fixtures: one compiled simulator and one small bank for the whole CPU test run."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

wp.config.quiet = True
sys.path.insert(0, str(Path(__file__).parent))  # the float64 references (reference.py) for tests in sub-folders


@pytest.fixture(scope="session")
def test_seed() -> int:
  """A fresh seed per run (printed on failure), or APRICOT_TEST_SEED to reproduce one."""
  seed = int(os.environ.get("APRICOT_TEST_SEED", np.random.SeedSequence().entropy % (2**31)))
  print(f"APRICOT_TEST_SEED={seed}")
  return seed


@pytest.fixture(scope="session")
def bank_report():
  """A small bank (2 tries per training shape) shared by every test that needs held grasps."""
  from apricot.sim.bank import BankConfig, generate_bank

  return generate_bank(BankConfig(num_envs=18, device="cpu", seed=1))


@pytest.fixture(scope="session")
def bank_file(bank_report, tmp_path_factory):
  """The shared small bank as a file, for commands that read one."""
  from apricot.sim.bank import save_bank

  path = tmp_path_factory.mktemp("bank") / "bank.npz"
  save_bank(path, bank_report.bank)
  return path


@pytest.fixture(scope="session")
def sim():
  """8 worlds: two of each of four distinct shapes, the simulator most tests step."""
  from apricot.sim.worlds import Sim, SimConfig

  return Sim(SimConfig(num_envs=8, device="cpu", seed=2), world_shapes=np.array([0, 0, 4, 4, 8, 8, 20, 20]))
