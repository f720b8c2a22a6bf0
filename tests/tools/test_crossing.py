"""`apricot crossing-starts`: bank states part-way through a crossing, and envs that start from them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import reference as ref
from apricot.cli import main
from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.eval.starts import bank_worlds
from apricot.sim.bank import BANK_VERSION, BankError, load_bank, save_bank
from apricot.sim.worlds import SimConfig
from apricot.tools.crossing import crossing_stage, crossing_starts, policy_states, with_crossing_starts

R = 3  # the ring finger, primitive_a's crossing finger


@pytest.fixture(scope="module")
def crossing(bank_report):
  return crossing_starts(bank_report.bank, [0, 1, 2, 3, 4, 5], "R", points=7, settle_steps=3, device="cpu")


def test_crossing_stage_matches_the_reference(test_seed):
  """The stage of a tip from scratch: over the top (from 0) is 1, down the far side (from 1) is 2."""
  rng = np.random.default_rng(test_seed)
  n = 400
  a = np.stack([rng.uniform(0.005, 0.02, n), rng.uniform(0.03, 0.06, n), rng.uniform(0.02, 0.04, n)], axis=1)
  e2 = rng.uniform(0.1, 1.0, n)
  tips = rng.uniform(-1.3, 1.3, (n, 3)) * a
  start = rng.choice([-1.0, 1.0], n)
  over = (tips[:, 2] > a[:, 2]) & (ref.top_outline_value(tips[:, 0], tips[:, 1], a[:, 0], a[:, 1], e2) <= 1.0)
  far = (ref.side(tips[:, 0]) * start < 0) & (tips[:, 2] < a[:, 2])
  want = np.where(over, 1, np.where(far, 2, 0))
  got = np.array([crossing_stage(tips[i], start[i], a[i], e2[i]) for i in range(n)])
  np.testing.assert_array_equal(got, want, err_msg=f"APRICOT_TEST_SEED={test_seed}")
  assert {0, 1, 2} <= set(got.tolist())
  # once over the top, a tip above the top past the mid-plane is still over the top (the far rim)
  rounding = (tips[:, 2] > a[:, 2]) & (ref.side(tips[:, 0]) * start < 0)
  want = np.where(over | rounding, 1, np.where(far, 2, 0))
  got = np.array([crossing_stage(tips[i], start[i], a[i], e2[i], been_over=True) for i in range(n)])
  np.testing.assert_array_equal(got, want, err_msg=f"APRICOT_TEST_SEED={test_seed}")
  assert (rounding & ~over).any()


@pytest.mark.slow
def test_crossing_states_extend_the_bank(crossing, bank_report):
  old, states = bank_report.bank, crossing.states
  bank = with_crossing_starts(old, states)
  n = len(old)
  new = slice(n, None)
  assert len(states) == crossing.kept[1] + crossing.kept[2] > 0, crossing
  assert len(bank) == n + len(states) and crossing.posed["over_top"] > 0 and crossing.tried == 6
  for k in ("qpos", "qvel", "ctrl", "shape_id", "contacts"):
    np.testing.assert_array_equal(getattr(bank, k)[:n], getattr(old, k), err_msg=k)
  assert np.all(bank.stage[:n] == 0) and np.all(bank.start_side[:n] == 0)
  assert set(bank.stage[new].tolist()) <= {1, 2}
  assert np.all(np.abs(bank.start_side[new, R]) == 1) and np.all(np.delete(bank.start_side[new], R, axis=1) == 0)
  assert np.isfinite(bank.qpos[new]).all() and bank.source.endswith("+crossing")


@pytest.mark.slow
def test_an_env_starts_the_crossing_where_the_bank_has_it(crossing, bank_report, tmp_path):
  path = tmp_path / "cross.npz"
  built = with_crossing_starts(bank_report.bank, crossing.states)
  save_bank(path, built)
  bank = load_bank(path)
  np.testing.assert_array_equal(bank.stage, built.stage)
  np.testing.assert_array_equal(bank.start_side, built.start_side)
  rows = np.arange(len(bank))[-4:]  # crossing states; the first world a fresh grasp
  rows[0] = 0
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=4, device="cpu"), crossing_finger=R), bank, start_rows=rows)
  stage, side = env.start_stage.numpy(), env.start_side.numpy()
  np.testing.assert_array_equal(stage, bank.stage[rows])
  np.testing.assert_array_equal(side[1:, R], bank.start_side[rows[1:], R])
  assert side[0, R] in (-1.0, 1.0)
  env.step(torch.zeros(4, env.num_actions))
  assert np.all(env.stage.numpy()[1:] >= bank.stage[rows[1:]])  # progress only moves forward


def test_banks_without_crossing_fields_load_and_bad_ones_do_not(bank_report, tmp_path):
  b = bank_report.bank
  old = tmp_path / "old.npz"
  np.savez(old, format=np.array("apricot-bank"), version=np.array(BANK_VERSION), source=np.array("sim"),
           **{k: getattr(b, k) for k in ("qpos", "qvel", "ctrl", "shape_id", "friction", "contacts")})
  loaded = load_bank(old)
  assert loaded.stage.shape == (len(b),) and not loaded.stage.any() and not loaded.start_side.any()
  bad = tmp_path / "bad.npz"
  np.savez(bad, format=np.array("apricot-bank"), version=np.array(BANK_VERSION), source=np.array("sim"),
           stage=np.full(len(b), 3), **{k: getattr(b, k) for k in ("qpos", "qvel", "ctrl", "shape_id", "friction",
                                                                   "contacts")})
  with pytest.raises(BankError, match="stage must be"):
    load_bank(bad)


@pytest.mark.slow
def test_crossing_starts_cli(bank_file, tmp_path, capsys):
  out = tmp_path / "cross.npz"
  assert main(["crossing-starts", "--bank", str(bank_file), "--out", str(out), "--states", "2", "--points", "6",
               "--settle-steps", "2", "--device", "cpu"]) == 0
  assert "2 bank states gridded" in capsys.readouterr().out and out.is_file()
  assert main(["crossing-starts", "--bank", str(out), "--out", str(tmp_path / "again.npz")]) == 2
  assert "already holds crossing starts" in capsys.readouterr().err
  with pytest.raises(ApricotError, match="for training; evaluate on a bank of grasps"):
    bank_worlds(str(out), 4, 0)
  with pytest.raises(ApricotError, match="out of range"):
    crossing_starts(load_bank(bank_file), [10_000])


@pytest.mark.slow
def test_crossing_starts_from_a_policy_carry_its_start_sides(bank_file, bank_report, tmp_path):
  from apricot.rl.run import RunConfig
  from apricot.rl.train import train

  ckpt = train(RunConfig(task="primitive_a", num_envs=4, device="cpu", max_iterations=1, log_dir=str(tmp_path / "t"),
                         bank=str(bank_file)), log=lambda s: None)
  states = policy_states(ckpt, bank_report.bank, 6, 3, "cpu")
  assert 0 < len(states) <= 6 and not states.stage.any() and set(np.unique(states.start_side)) <= {-1.0, 1.0}
  flipped = states.select(np.arange(len(states)))
  flipped.start_side = -flipped.start_side  # the carried side wins over where the tip is
  report = crossing_starts(flipped, range(len(flipped)), "R", points=6, settle_steps=2, device="cpu")
  if len(report.states):
    assert set(np.unique(report.states.start_side[:, R])) <= set(np.unique(flipped.start_side[:, R]))
  again = crossing_starts(flipped, range(len(flipped)), "R", points=6, settle_steps=2, device="cpu", workers=2)
  assert again.posed == report.posed and again.kept == report.kept
  np.testing.assert_array_equal(again.states.qpos, report.states.qpos)  # the same poses on 2 processes
  with pytest.raises(ApricotError, match="policy-steps"):
    policy_states(ckpt, bank_report.bank, 2, 100, "cpu")
  assert main(["crossing-starts", "--bank", str(bank_file), "--out", str(tmp_path / "x.npz"), "--finger", "M",
               "--from-checkpoint", str(ckpt)]) == 2


@pytest.mark.slow
def test_over_the_top_poses_past_the_mid_plane(crossing, bank_report, bank_file, tmp_path):
  from apricot.tools.reach import finger_grid
  from apricot.sim.scene import compile_scene

  _, m = compile_scene()  # shape 0's scene
  row = int(np.nonzero(bank_report.bank.shape_id == 0)[0][0])
  grid = finger_grid(m, bank_report.bank.qpos[row], 0, "rf", 7, 1e-3)
  across = np.array([g.across for g in grid.found if g.kind == "over_top"])
  assert len(across) and np.all(np.abs(across) <= 1.0) and (across > 0).any() and (across < 0).any()
  assert all(np.isnan(g.across) for g in grid.found if g.kind == "far_side")
  past = crossing_starts(bank_report.bank, [0, 1, 2, 3, 4, 5], "R", points=7, settle_steps=3, device="cpu",
                         min_across=0.0)
  assert past.posed["over_top"] <= crossing.posed["over_top"] and past.posed["far_side"] == crossing.posed["far_side"]
  assert main(["crossing-starts", "--bank", str(bank_file), "--out", str(tmp_path / "y.npz"), "--min-across", "1"]) == 2


@pytest.mark.slow
def test_the_seeder_poses_crossing_starts_past_the_mid_plane(bank_report):
  """train's pose_crossings (crossing_seeder): crossing starts only, over the top past the
  mid-plane or down the far side, from at most `count` rows, each carrying its start side."""
  from apricot.tools.crossing import crossing_seeder

  b = bank_report.bank
  seeds = crossing_seeder(3, seed=1, device="cpu")(b, 6)
  assert len(seeds) and np.all(seeds.stage > 0) and len(seeds) <= 2 * 6
  assert np.all(np.abs(seeds.start_side[:, 3]) == 1.0)
  assert set(np.unique(seeds.shape_id)) <= set(np.unique(b.shape_id))
