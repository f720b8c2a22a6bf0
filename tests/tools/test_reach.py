"""`apricot reach`: the kinematic check of where a crossing finger's tip can go from a grasp."""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from apricot.cli import main
from apricot.errors import ApricotError
from apricot.tools.reach import finger_reach, outline_x_edge


def test_outline_x_edge_matches_the_parametrised_outline(test_seed):
  """|x| of the top outline against the reference's (from x = a1 cos^e2 t, y = a2 sin^e2 t)."""
  rng = np.random.default_rng(test_seed)
  for _ in range(200):
    a1, a2, e2 = rng.uniform(0.005, 0.02), rng.uniform(0.03, 0.06), rng.uniform(0.1, 1.0)
    y = rng.uniform(-1.2, 1.2) * a2
    assert outline_x_edge(y, a1, a2, e2) == pytest.approx(ref.top_outline_x_edge(y, a1, a2, e2), abs=1e-9), \
      f"APRICOT_TEST_SEED={test_seed}: a1={a1} a2={a2} e2={e2} y={y}"


def test_ring_finger_reach_from_a_held_grasp(bank_report):
  """From a held grasp the ring finger can lift its tip over the top without entering the
  object, and every count is consistent; a collision-free far-side tip is outside the object."""
  rows = [0, len(bank_report.bank.qpos) - 1]
  results = finger_reach(bank_report.bank, rows, "R", points=5)
  for r in results:
    assert r.poses == 5 ** 4
    assert 0 < r.over_top_free <= r.over_top <= r.poses, r
    assert 0 <= r.far_side_free <= r.far_side <= r.poses - r.over_top, r
    assert r.start_side in (-1.0, 1.0)
    if r.far_side_free:
      assert r.far_gap_min > -2e-3, r  # at most the allowed penetration (1 mm) plus the mesh's facets
    else:
      assert np.isnan(r.far_gap_min)
    if r.far_side:
      assert 0.0 <= r.far_flexion_min <= 1.5708 + 1e-6, r
  again = finger_reach(bank_report.bank, rows[:1], "R", points=5)
  assert [repr(r) for r in again] == [repr(r) for r in results[:1]], "not deterministic"  # repr: nan == nan


def test_thumb_grid_moves_its_four_joints_over_the_top(bank_report):
  """The thumb grids THJ5, THJ4, THJ2, THJ1 (its J3 is welded on the Lite); every pose it finds
  over the top has, by forward kinematics recomputed here from the grasp with only those joints
  set, the tip above the top face inside the outline."""
  import mujoco

  from apricot.tools.reach import finger_grid, shape_model
  from apricot.sim.shapes import shape_params

  bank = bank_report.bank
  row = 0
  shape = int(bank.shape_id[row])
  m = shape_model(shape)
  grid = finger_grid(m, bank.qpos[row], shape, "th", 4, 1e-3)
  assert grid.joint_adr == [int(m.joint(f"THJ{k}").qposadr[0]) for k in (5, 4, 2, 1)]
  assert grid.poses == 4 ** 4
  over = [g for g in grid.found if g.kind == "over_top"]
  assert over and any(g.free for g in over), "the thumb lifts over the top from a grasp"
  a1, a2, a3, _, e2 = shape_params([shape])[0]
  d = mujoco.MjData(m)
  for g in over:
    d.qpos[:] = bank.qpos[row]
    d.qpos[grid.joint_adr] = g.q
    mujoco.mj_kinematics(m, d)
    obj = m.body("object").id
    tip = d.xmat[obj].reshape(3, 3).T @ (d.site_xpos[m.site("thtip").id] - d.xpos[obj])
    assert tip[2] > a3 and abs(tip[0]) < ref.top_outline_x_edge(tip[1], a1, a2, e2) + 1e-9, (g, tip)
    assert -1.0 <= g.across <= 1.0
  counts = finger_reach(bank, [row], "T", points=4)[0]
  assert counts.over_top == len(over) and counts.over_top_free == sum(g.free for g in over)


def test_reach_bad_input(bank_report, bank_file, capsys):
  with pytest.raises(ApricotError, match="one of T, I, M, R"):
    finger_reach(bank_report.bank, [0], "X")
  with pytest.raises(ApricotError, match="out of range"):
    finger_reach(bank_report.bank, [len(bank_report.bank.qpos)], "R")
  assert main(["reach", "--bank", str(bank_file), "--states", "1", "--points", "3"]) == 0
  out = capsys.readouterr().out
  assert "finger R, 3^4 poses" in out and len(out.strip().splitlines()) == 3, out
  assert main(["reach", "--bank", str(bank_file) + ".missing"]) == 2
  assert "bank file not found" in capsys.readouterr().err


def test_grid_poses_know_whether_the_tips_stay_in_clockwise_order(bank_report):
  """Each gridded pose's order_ok is the reference's sorted-angle order test of the four tips,
  recomputed here by forward kinematics with the finger at that pose. From a grasp the middle
  finger has poses in order (over the top) and out of it (on the thumb's face, where it would sit
  between T and I): the reach counts only collision-free far-side poses in order."""
  import mujoco

  from apricot.tools.reach import finger_grid, shape_model

  bank = bank_report.bank
  row = 0
  shape = int(bank.shape_id[row])
  m = shape_model(shape)
  grid = finger_grid(m, bank.qpos[row], shape, "mf", 5, 1e-3)
  d = mujoco.MjData(m)
  obj = m.body("object").id
  flags = []
  for g in grid.found:
    d.qpos[:] = bank.qpos[row]
    d.qpos[grid.joint_adr] = g.q
    mujoco.mj_kinematics(m, d)
    rot = d.xmat[obj].reshape(3, 3)
    tips = np.array([rot.T @ (d.site_xpos[m.site(f"{f}tip").id] - d.xpos[obj]) for f in ("th", "ff", "mf", "rf")])
    assert g.order_ok == bool(ref.order_ok(tips)), (g, tips)
    flags.append(g.order_ok)
  assert True in flags and False in flags, "the grid should hold poses in and out of order"
  counts = finger_reach(bank, [row], "M", points=5)[0]
  assert counts.far_side_in_order == sum(g.free and g.order_ok for g in grid.found if g.kind == "far_side")
  assert counts.far_side_in_order <= counts.far_side_free
