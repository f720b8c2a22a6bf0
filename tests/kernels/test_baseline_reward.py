"""The baselines' rotation rewards (kernels/baseline_reward.py) against a NumPy float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from apricot.kernels import baseline_reward as br
from apricot.kernels import reward as rw

NBODY, OBJ, NHAND = 3, 2, 16


def rot_z(a):
  c, s = np.cos(a), np.sin(a)
  return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_x(a):
  c, s = np.cos(a), np.sin(a)
  return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def reference(p, init_mat, mats, pos, init_pos, qs, side, start_side, all_touch, order_ok):
  """Step-by-step float64 reference over a trajectory; returns per-step reward, terms, success."""
  total, prev_yaw, prev_q = 0.0, 0.0, qs[0]
  out = []
  for t in range(1, len(mats)):
    rel = init_mat.T @ mats[t]
    heading0 = init_mat[:2, 0]
    heading = mats[t][:2, 0]
    yaw = np.arctan2(heading0[0] * heading[1] - heading0[1] * heading[0], heading0 @ heading)
    step = np.arctan2(np.sin(yaw - prev_yaw), np.cos(yaw - prev_yaw))
    before, total, prev_yaw = total, total + step, yaw
    flipped = np.all(side[t] * start_side < 0)
    ok_now = abs(np.pi - abs(total)) < p["yaw_tolerance"] and flipped and all_touch[t] and order_ok[t]
    change = np.sum((qs[t] - prev_q) ** 2)
    prev_q = qs[t]
    dropped = np.linalg.norm(pos[t] - init_pos) > p["drop_distance"]
    if p["kind"] == 0:
      terms = [p["w_rot"] * (abs(np.pi - abs(before)) - abs(np.pi - abs(total))), p["bonus"] * ok_now, 0.0]
    else:
      rate = np.clip(p["direction"] * step / p["control_dt"], -p["rate_clip"], p["rate_clip"])
      terms = [p["w_rot"] * rate, 0.0, -p["w_joint"] * change]
    terms.append(-p["c_drop"] * dropped)
    out.append((np.array(terms), bool(ok_now and not dropped), bool(dropped), rel))
  return out


@pytest.mark.parametrize("kind", [0, 1])
def test_rotation_rewards_match_reference(kind, test_seed):
  rng = np.random.default_rng(test_seed + kind)
  nw, steps = 24, 12
  p = dict(kind=kind, w_rot=rng.uniform(0.5, 2), bonus=rng.uniform(0.5, 2), c_drop=rng.uniform(1, 5),
           w_joint=rng.uniform(0.1, 1), rate_clip=rng.uniform(0.3, 3), direction=rng.choice([-1.0, 1.0]),
           yaw_tolerance=np.radians(15), drop_distance=0.04, control_dt=0.05)
  params = br.make_rotation_params(**p)
  # per world: a yaw trajectory that ends near a half turn for some, with small tilts
  init_mats = [rot_z(rng.uniform(-np.pi, np.pi)) @ rot_x(rng.uniform(-0.1, 0.1)) for _ in range(nw)]
  goal = rng.choice([np.pi, -np.pi, 0.5 * np.pi], nw) + rng.uniform(-0.3, 0.3, nw)
  yaws = np.linspace(0, 1, steps)[None] * goal[:, None] + rng.normal(0, 0.02, (nw, steps))
  yaws[:, 0] = 0.0
  init_pos = rng.uniform(-0.05, 0.05, (nw, 3))
  drift = rng.uniform(0, 0.06, nw)
  pos = init_pos[:, None] + np.linspace(0, 1, steps)[None, :, None] * (drift[:, None, None] * np.array([0, 0, -1.0]))
  qs = rng.normal(0, 0.3, (nw, steps, NHAND))
  start_side = rng.choice([-1.0, 1.0], (nw, 4))
  side = np.where(rng.random((nw, steps, 4)) < 0.85, -start_side[:, None], start_side[:, None])
  all_touch = rng.random((nw, steps)) < 0.8
  order_ok = rng.random((nw, steps)) < 0.8

  dev = "cpu"
  total, prev_yaw = wp.zeros(nw, dtype=float, device=dev), wp.zeros(nw, dtype=float, device=dev)
  prev_q = wp.array(qs[:, 0].astype(np.float32), dtype=float, device=dev)
  init_p = wp.array(init_pos.astype(np.float32), dtype=wp.vec3, device=dev)
  init_m = wp.array(np.stack(init_mats).astype(np.float32), dtype=wp.mat33, device=dev)
  start = wp.array(start_side.astype(np.float32), dtype=float, device=dev)
  reward, terms = wp.zeros(nw, dtype=float, device=dev), wp.zeros((nw, 4), dtype=float, device=dev)
  terminated, cause, success = (wp.zeros(nw, dtype=int, device=dev) for _ in range(3))
  refs = [reference(p, init_mats[w], [init_mats[w] @ rot_z(yaws[w, t]) for t in range(steps)], pos[w], init_pos[w],
                    qs[w], side[w], start_side[w], all_touch[w], order_ok[w]) for w in range(nw)]
  for t in range(1, steps):
    xmat = np.tile(np.eye(3), (nw, NBODY, 1, 1))
    xmat[:, OBJ] = [init_mats[w] @ rot_z(yaws[w, t]) for w in range(nw)]
    xpos = np.zeros((nw, NBODY, 3))
    xpos[:, OBJ] = pos[:, t]
    qpos = np.zeros((nw, NHAND + 7))
    qpos[:, :NHAND] = qs[:, t]
    br.rotation_reward(params=params, object_body=OBJ, nhand=NHAND,
                       xpos=wp.array(xpos.astype(np.float32), dtype=wp.vec3, device=dev),
                       xmat=wp.array(xmat.astype(np.float32), dtype=wp.mat33, device=dev),
                       qpos=wp.array(qpos.astype(np.float32), dtype=float, device=dev), init_pos=init_p,
                       init_xmat=init_m, side=wp.array(side[:, t].astype(np.float32), dtype=float, device=dev),
                       start_side=start, all_touch=wp.array(all_touch[:, t].astype(np.int32), dtype=int, device=dev),
                       order_ok=wp.array(order_ok[:, t].astype(np.int32), dtype=int, device=dev), total_yaw=total,
                       prev_yaw=prev_yaw, prev_q=prev_q, reward=reward, terms=terms, terminated=terminated,
                       cause=cause, success=success, device=dev)
    got_terms, got_success, got_term = terms.numpy(), success.numpy(), terminated.numpy()
    got_cause = cause.numpy()
    for w in range(nw):
      want_terms, want_ok, want_drop, _ = refs[w][t - 1]
      tag = f"APRICOT_TEST_SEED={test_seed} kind={kind} world={w} step={t}"
      np.testing.assert_allclose(got_terms[w], want_terms, atol=2e-4, err_msg=tag)
      assert reward.numpy()[w] == pytest.approx(got_terms[w].sum(), abs=1e-5), tag
      assert got_term[w] == int(want_drop), tag
      assert got_cause[w] == rw.CAUSE_DROPPED * int(want_drop), tag  # the primitive reward's drop bit
      # success sits on a yaw-tolerance boundary only for worlds that end right at it
      if abs(abs(np.pi - abs(np.sum(np.diff(yaws[w, : t + 1])))) - np.radians(15)) > 1e-3:
        assert got_success[w] == int(want_ok), tag


def test_half_turn_with_flipped_grasp_succeeds():
  """Scripted: a clean 180° yaw in 10 steps, every finger on the opposite face, grasp intact."""
  p = dict(kind=0, w_rot=1.0, bonus=1.0, c_drop=5.0, w_joint=0.0, rate_clip=0.5, direction=1.0,
           yaw_tolerance=np.radians(15), drop_distance=0.04, control_dt=0.05)
  params = br.make_rotation_params(**p)
  dev = "cpu"
  total, prev_yaw = wp.zeros(1, dtype=float, device=dev), wp.zeros(1, dtype=float, device=dev)
  prev_q = wp.zeros((1, NHAND), dtype=float, device=dev)
  outs = dict(reward=wp.zeros(1, dtype=float, device=dev), terms=wp.zeros((1, 4), dtype=float, device=dev),
              terminated=wp.zeros(1, dtype=int, device=dev), cause=wp.zeros(1, dtype=int, device=dev),
              success=wp.zeros(1, dtype=int, device=dev))
  got = []
  for k, yaw in enumerate(np.linspace(0, np.pi, 11)[1:]):
    xmat = np.tile(np.eye(3), (1, NBODY, 1, 1))
    xmat[0, OBJ] = rot_z(yaw)
    br.rotation_reward(params=params, object_body=OBJ, nhand=NHAND,
                       xpos=wp.zeros((1, NBODY), dtype=wp.vec3, device=dev),
                       xmat=wp.array(xmat.astype(np.float32), dtype=wp.mat33, device=dev),
                       qpos=wp.zeros((1, NHAND + 7), dtype=float, device=dev),
                       init_pos=wp.zeros(1, dtype=wp.vec3, device=dev),
                       init_xmat=wp.array(np.eye(3)[None].astype(np.float32), dtype=wp.mat33, device=dev),
                       side=wp.array(np.array([[1.0, -1, -1, -1]], np.float32), dtype=float, device=dev),
                       start_side=wp.array(np.array([[-1.0, 1, 1, 1]], np.float32), dtype=float, device=dev),
                       all_touch=wp.ones(1, dtype=int, device=dev), order_ok=wp.ones(1, dtype=int, device=dev),
                       total_yaw=total, prev_yaw=prev_yaw, prev_q=prev_q, **outs, device=dev)
    got.append((float(outs["terms"].numpy()[0, 0]), int(outs["success"].numpy()[0])))
  assert all(r == pytest.approx(np.pi / 10, abs=1e-4) for r, _ in got)
  assert [s for _, s in got] == [0] * 9 + [1]  # only the last step is within 15° of a half turn
  assert float(total.numpy()[0]) == pytest.approx(np.pi, abs=1e-4)


def test_rotation_start_resets_only_restarted_worlds(test_seed):
  """A restarting world's half turn starts from zero yaw and its current hand joints; the
  others keep their tracking."""
  rng = np.random.default_rng(test_seed + 2)
  nw, dev = 16, "cpu"
  restart = (rng.random(nw) < 0.5).astype(np.int32)
  restart[:2] = [1, 0]
  qpos = rng.normal(size=(nw, NHAND + 7)).astype(np.float32)
  before = [rng.normal(size=nw).astype(np.float32), rng.normal(size=nw).astype(np.float32),
            rng.normal(size=(nw, NHAND)).astype(np.float32)]
  total, prev_yaw, prev_q = (wp.array(v, dtype=float, device=dev) for v in before)
  br.rotation_start(restart=wp.array(restart * rng.integers(1, 4, nw), dtype=int, device=dev),
                    qpos=wp.array(qpos, dtype=float, device=dev), nhand=NHAND, total_yaw=total, prev_yaw=prev_yaw,
                    prev_q=prev_q, device=dev)
  r = restart.astype(bool)
  tag = f"APRICOT_TEST_SEED={test_seed}"
  np.testing.assert_array_equal(total.numpy(), np.where(r, 0.0, before[0]), err_msg=tag)
  np.testing.assert_array_equal(prev_yaw.numpy(), np.where(r, 0.0, before[1]), err_msg=tag)
  np.testing.assert_array_equal(prev_q.numpy(), np.where(r[:, None], qpos[:, :NHAND], before[2]), err_msg=tag)
