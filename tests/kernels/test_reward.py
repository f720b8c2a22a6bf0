"""kernels/reward.py against tests/reference.py, the termination boundaries, and the
step-wise reward along a scripted detach → crossover → attach trajectory.

Random inputs are fresh every run: the seed is drawn per run (override with
APRICOT_TEST_SEED) and printed in every assertion message.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import reference as ref
from apricot.kernels import reward as rw
from kernel_cases import (
  DEVICE,
  NBODY,
  OBJECT_BODY,
  Script,
  _arr,
  bodies,
  grasp_layout,
  launch_reward,
  msg,
  random_reward_inputs,
  reference_reward,
  reference_state,
  rng_for,
)


ROWS = {"abc": rw.params_abc, "d": rw.params_d}
REMOVED = ("det_far_edge", "det_potential", "dir_all_from_stage", "angle_all_from_stage")
"""RewardParams fields that are gone: a config that still sets one is refused."""


# ----------------------------------------------------------------------------- parameters

def test_table_ii_rows_and_overrides():
  for row, make in (("abc", rw.params_abc), ("d", rw.params_d)):
    got = rw.params_to_dict(make())
    want = ref.table_params(row)
    assert set(got) == set(want), msg(row, sorted(got))
    for k in want:
      assert got[k] == pytest.approx(want[k], rel=1e-6), msg(row, k, got[k], want[k])
  assert set(rw.RewardParams.vars) == set(rw.PARAM_NAMES) == set(ref.table_params("abc")), \
    msg("the struct's fields", list(rw.RewardParams.vars))
  p = rw.params_abc(theta2=0.3, drop_distance=0.05)
  got = rw.params_to_dict(p)
  assert got["theta2"] == pytest.approx(0.3) and got["drop_distance"] == pytest.approx(0.05), msg(got)
  assert got["c_att"] == pytest.approx(1.0) and got["theta1"] == pytest.approx(np.deg2rad(120)), msg(got)
  assert rw.params_to_dict(rw.params_abc())["theta2"] == pytest.approx(np.deg2rad(15)), msg("override leaked")
  with pytest.raises(TypeError, match="theta_2"):
    rw.params_d(theta_2=0.1)
  assert rw.params_to_dict(rw.params_d(det_to_face=1.0))["det_to_face"] == 1.0, msg("det_to_face override")
  assert rw.params_to_dict(rw.params_d(det_max_stage=0.0))["det_max_stage"] == 0.0, msg("det_max_stage override")
  for name, row in (("a", "abc"), ("B", "abc"), ("primitive_c", "abc"), ("d", "d")):
    expect = rw.params_abc() if row == "abc" else rw.params_d()
    assert rw.params_to_dict(rw.params_for(name)) == rw.params_to_dict(expect), msg("params_for", name)
  with pytest.raises(ValueError):
    rw.params_for("e")
  assert rw.TERM_NAMES == ref.TERM_NAMES, msg(rw.TERM_NAMES)


def test_make_params_fills_in_the_readings_and_refuses_removed_fields():
  """The fields the paper gives no number for (READINGS) may be left out of a config and take
  our defaults; the fields that are gone, and unknown or missing ones, raise a TypeError that
  lists the fields."""
  import itertools
  import re

  assert rw.READINGS == {"det_to_face": ref.DET_TO_FACE, "det_max_stage": ref.DET_MAX_STAGE,
                         "angle_term_stage": ref.ANGLE_TERM_STAGE, "c_release": ref.C_RELEASE,
                         "w_yaw": ref.W_YAW, "yaw_target": ref.YAW_TARGET, "yaw_min_stage": ref.YAW_MIN_STAGE,
                         "rot_from_grasp": ref.ROT_FROM_GRASP,
                         "pos_from_grasp": ref.POS_FROM_GRASP, "w_load": ref.W_LOAD, "w_span": ref.W_SPAN,
                         "span_margin": ref.SPAN_MARGIN, "span_bonus": ref.SPAN_BONUS, "mates_margin": ref.MATES_MARGIN,
                         "next_finger": ref.NEXT_FINGER,
                         "drop_distance": ref.DROP_DISTANCE}, \
    msg(rw.READINGS)
  for row, make in (("abc", rw.params_abc), ("d", rw.params_d)):
    full = rw.params_to_dict(make())
    assert set(rw.TABLE_II[row]) == set(rw.PARAM_NAMES) - set(rw.READINGS), msg(row, sorted(rw.TABLE_II[row]))
    for k in range(len(rw.READINGS) + 1):
      for lacking in itertools.combinations(rw.READINGS, k):
        cfg = {key: v for key, v in full.items() if key not in lacking}
        assert rw.params_to_dict(rw.make_params(**cfg)) == full, msg(row, "lacking", lacking)
    # given ones win over the defaults
    other = dict(det_to_face=0.25, det_max_stage=0.0, angle_term_stage=3.0, c_release=0.05, w_yaw=0.5,
                 yaw_target=0.75, yaw_min_stage=3.0, rot_from_grasp=1.0, pos_from_grasp=1.0, w_load=0.05, w_span=2.0,
                 span_margin=0.02, span_bonus=0.03, mates_margin=0.015, next_finger=1.0, drop_distance=0.03)
    assert rw.params_to_dict(rw.make_params(**{**rw.TABLE_II[row], **other})) == {**full, **other}, msg(row)
  fields = re.escape("fields are " + ", ".join(rw.PARAM_NAMES))
  full = rw.params_to_dict(rw.params_abc())
  for name in REMOVED:
    for make in (lambda **kw: rw.make_params(**full, **kw), rw.params_abc, rw.params_d):
      with pytest.raises(TypeError, match=fields) as err:
        make(**{name: 0.0})
      assert name in str(err.value), msg(name, str(err.value))
  with pytest.raises(TypeError, match=r"missing \['w_det'\].*" + fields):
    rw.make_params(**{k: v for k, v in rw.TABLE_II["abc"].items() if k != "w_det"})
  assert not hasattr(rw, "restart_potential") and not hasattr(rw, "ADDED_LATER"), msg("removed API still there")


# ----------------------------------------------------------------------------- random worlds

def test_reward_matches_reference_on_random_worlds():
  rng = rng_for("reward_random")
  nw = 300
  rows = [("abc", rw.params_abc(), ref.table_params("abc")), ("d", rw.params_d(), ref.table_params("d"))]
  custom = dict(c_X1=rng.uniform(0, 1), c_X2=rng.uniform(0, 1), c_att=rng.uniform(0, 2), c_term=rng.uniform(0, 1),
                theta1=rng.uniform(1.4, 2.4), theta2=rng.uniform(0.15, 0.3), w_det=rng.uniform(0, 3),
                det_to_face=rng.uniform(0, 1), det_max_stage=float(rng.integers(0, 2)),
                angle_term_stage=float(rng.integers(2, 4)), c_release=rng.uniform(0, 0.5), w_att=rng.uniform(0, 3),
                w_dir=rng.uniform(0, 1), w_rot=rng.uniform(0, 1), w_pos=rng.uniform(0, 1),
                w_yaw=rng.uniform(0.1, 1), yaw_target=rng.uniform(-np.pi, np.pi),
                yaw_min_stage=float(rng.integers(2, 4)), w_load=rng.uniform(0.01, 0.2),
                next_finger=float(rng.integers(-1, 4)), w_span=rng.uniform(0.5, 5.0),
                span_margin=rng.uniform(0.0, 0.03), mates_margin=rng.uniform(0.005, 0.03),
                span_bonus=rng.uniform(0.01, 0.05), rot_from_grasp=float(rng.integers(0, 2)),
                pos_from_grasp=float(rng.integers(0, 2)),
                drop_distance=rng.uniform(0.02, 0.045))
  rows.append(("custom", rw.params_abc(**custom), custom))
  for row in ("abc", "d"):
    for face, max_stage in ((1.0, 1.0), (rng.uniform(0, 1), 0.0), (0.0, 0.0)):
      keys = dict(det_to_face=face, det_max_stage=max_stage)
      rows.append((f"{row}, {keys}", ROWS[row](**keys), {**ref.table_params(row), **keys}))
  causes = np.zeros(3, int)
  alive = success = ambiguous = 0
  for name, params, ref_params in rows:
    for f in range(4):
      inputs = random_reward_inputs(rng, nw)
      got = launch_reward(params, f, *inputs)
      want = reference_reward(ref_params, f, *inputs)
      tag = f"params {name}, crossing finger {f}"
      np.testing.assert_allclose(got["reward"], got["terms"].sum(axis=1), atol=1e-6, err_msg=msg(tag, "reward != sum"))
      clear = ((np.abs(want["theta_held"] - ref_params["theta1"]) > 1e-5)
               & (np.abs(np.abs(want["roll"]) - ref_params["theta2"]) > 1e-5)
               & (np.abs(want["disp"] - ref_params["drop_distance"]) > 1e-6))
      # the heading of an x axis within 3° of the vertical is float32 noise: r_yaw is not judged there
      steep = (np.hypot(inputs[1][:, OBJECT_BODY, 0, 0], inputs[1][:, OBJECT_BODY, 1, 0]) < 0.05) | \
        (np.hypot(inputs[3][:, 0, 0], inputs[3][:, 1, 0]) < 0.05)
      clear &= ~steep
      ambiguous += int((~clear).sum())
      for k in ("terminated", "cause", "success"):
        np.testing.assert_array_equal(got[k][clear], want[k][clear], err_msg=msg(tag, k))
      for i, term in enumerate(rw.TERM_NAMES):
        np.testing.assert_allclose(got["terms"][clear, i], want["terms"][clear, i], atol=3e-6, err_msg=msg(tag, term))
      np.testing.assert_allclose(got["reward"][clear], want["reward"][clear], atol=1e-5, err_msg=msg(tag, "reward"))
      causes += [np.sum(got["cause"] & b > 0) for b in (1, 2, 4)]
      alive += int(np.sum(got["terminated"] == 0))
      success += int(np.sum(got["success"]))
  total = len(rows) * 4 * nw
  assert ambiguous < 0.01 * total, msg(f"{ambiguous} worlds at a termination threshold")
  assert np.all(causes >= 10) and 0.2 * total < alive < 0.95 * total and success >= 10, \
    msg("random worlds did not cover the termination causes / success:", causes, alive, success)


@pytest.mark.parametrize("det_max_stage", [0.0, 1.0])
def test_det_max_stage_sets_the_stages_that_pay_r_det(det_max_stage):
  """r_det at s <= det_max_stage: stage 0 always, stage 1 only with det_max_stage = 1, stage
  >= 2 never; on random worlds at every stage, for d^z_F (dplane), the face distance and a
  random mix of the two."""
  rng = rng_for(f"det_max_stage{det_max_stage}")
  nw = 400
  d32 = lambda v: np.asarray(v, np.float32).astype(np.float64)
  for row in ("abc", "d"):
    for face in (0.0, 1.0, rng.uniform(0.1, 0.9)):
      params = ROWS[row](det_to_face=face, det_max_stage=det_max_stage)
      P = {**ref.table_params(row), "det_to_face": face, "det_max_stage": det_max_stage}
      for f in range(4):
        inputs = random_reward_inputs(rng, nw)
        stage, dplane, dtop = inputs[4], inputs[5], inputs[6]
        assert set(np.unique(stage)) == {0, 1, 2, 3}, msg("not every stage drawn", np.unique(stage))
        tag = f"row {row}, det_to_face {face:.3f}, det_max_stage {det_max_stage}, crossing finger {f}"
        got = launch_reward(params, f, *inputs)["terms"][:, 0]
        want = reference_reward(P, f, *inputs)["terms"][:, 0]
        np.testing.assert_allclose(got, want, atol=3e-6, err_msg=msg(tag, "r_det vs the reference"))
        det = -P["w_det"] * ((1.0 - face) * d32(dplane[:, f]) + face * d32(dtop[:, f]))
        for s in range(4):
          at = stage == s
          if s <= det_max_stage:
            np.testing.assert_allclose(got[at], det[at], atol=3e-6, err_msg=msg(tag, f"r_det at stage {s}"))
            assert np.all(got[at][det[at] < -1e-5] != 0.0), msg(tag, f"r_det missing at stage {s}")
            assert np.sum(got[at] != 0.0) > 0.3 * np.sum(at), msg(tag, f"too few worlds with r_det at stage {s}")
          else:
            assert np.all(got[at] == 0.0), msg(tag, f"r_det at stage {s}", got[at][got[at] != 0.0])
        if face == 0.0:  # d^z_F alone: nothing while the tip sphere cuts the plane of the top
          cut = dplane[:, f] == 0.0
          assert np.all(got[cut] == 0.0) and np.sum(cut & (stage <= det_max_stage)) >= 10, \
            msg(tag, "r_det with dplane == 0")


def test_c_release_pays_each_step_the_crossing_finger_is_off_the_object_while_r_det_is_paid():
  """The det term plus c_release exactly where F does not touch at s <= det_max_stage, and
  nothing else changed; against the reference on random worlds, for both det_max_stage values."""
  rng = rng_for("c_release")
  nw = 400
  for row in ("abc", "d"):
    for max_stage in (0.0, 1.0):
      c = rng.uniform(0.05, 0.5)
      base = ROWS[row](det_max_stage=max_stage)
      params = ROWS[row](det_max_stage=max_stage, c_release=c)
      P = {**ref.table_params(row), "det_max_stage": max_stage, "c_release": c}
      for f in range(4):
        inputs = random_reward_inputs(rng, nw)
        stage, touch = inputs[4], inputs[9]
        tag = f"row {row}, det_max_stage {max_stage}, c_release {c:.3f}, crossing finger {f}"
        got = launch_reward(params, f, *inputs)
        without = launch_reward(base, f, *inputs)
        want = reference_reward(P, f, *inputs)
        np.testing.assert_allclose(got["terms"][:, 0], want["terms"][:, 0], atol=3e-6,
                                   err_msg=msg(tag, "vs the reference"))
        paid_now = (stage <= max_stage) & (touch[:, f] == 0)
        assert paid_now.sum() > 0.05 * nw and (~paid_now).sum() > 0.5 * nw, \
          msg(tag, "cases not covered", paid_now.sum())
        diff = got["terms"][:, 0] - without["terms"][:, 0]
        np.testing.assert_allclose(diff[paid_now], c, atol=3e-6, err_msg=msg(tag, "paid worlds"))
        assert np.all(diff[~paid_now] == 0.0), msg(tag, "paid where F touches or r_det is not paid")
        np.testing.assert_array_equal(got["terms"][:, 1:], without["terms"][:, 1:], err_msg=msg(tag, "other terms"))
        for k in ("terminated", "cause", "success"):
          np.testing.assert_array_equal(got[k], without[k], err_msg=msg(tag, k))


@pytest.mark.parametrize("angle_term_stage", [2.0, 3.0])
def test_r_dir_counts_theta_F_from_stage_2(angle_term_stage):
  """r_dir sums the three fingers other than F at s < 2 and all four at s >= 2; the
  finger-angle termination likewise, with theta_F from stage angle_term_stage on; on random
  worlds at every stage, some crossing fingers pointing straight down (theta_F = 0), some
  curled into the palm, pointing up (they end the episode at once from that stage on, but not
  before)."""
  rng = rng_for(f"r_dir_stages{angle_term_stage}")
  nw = 400
  d32 = lambda v: np.asarray(v, np.float32).astype(np.float64)
  for row in ("abc", "d"):
    params = ROWS[row](angle_term_stage=angle_term_stage)
    P = {**ref.table_params(row), "angle_term_stage": angle_term_stage}
    t1 = P["theta1"]
    for f in range(4):
      inputs = list(random_reward_inputs(rng, nw))
      stage = inputs[4]
      assert set(np.unique(stage)) == {0, 1, 2, 3}, msg("not every stage drawn", np.unique(stage))
      theta = rng.uniform(0.0, 1.2, (nw, 4))  # three of these pass theta1 = 120 deg in ~30 % of worlds
      kind = rng.random(nw)
      theta[kind < 0.2, f] = 0.0  # pointing straight down
      curled = kind > 0.8
      theta[curled, f] = rng.uniform(2.5, 2.9, curled.sum())  # curled into the palm, pointing up
      inputs[8] = theta
      tag = f"row {row}, crossing finger {f}"
      got = launch_reward(params, f, *inputs)
      want = reference_reward(P, f, *inputs)
      th = d32(theta)
      all_sum, others_sum = th.sum(axis=1), th.sum(axis=1) - th[:, f]
      expect_sum = np.where(stage >= 2, all_sum, others_sum)
      expect_held = np.where(stage >= angle_term_stage, all_sum, others_sum)
      np.testing.assert_allclose(want["theta_sum"], expect_sum, atol=1e-12, err_msg=msg(tag, "reference sum"))
      np.testing.assert_allclose(want["theta_held"], expect_held, atol=1e-12, err_msg=msg(tag, "reference held sum"))
      np.testing.assert_allclose(got["terms"][:, 3], -P["w_dir"] * expect_sum, atol=3e-6, err_msg=msg(tag, "r_dir"))
      np.testing.assert_allclose(got["terms"][:, 3], want["terms"][:, 3], atol=3e-6,
                                 err_msg=msg(tag, "r_dir vs the reference"))
      bit, bit_want = ((c & 2) > 0 for c in (got["cause"], want["cause"]))
      clear = (np.abs(all_sum - t1) > 1e-5) & (np.abs(others_sum - t1) > 1e-5)
      assert np.sum(~clear) < 0.01 * nw, msg(tag, "worlds at theta1", np.sum(~clear))
      np.testing.assert_array_equal(bit[clear], (expect_held > t1)[clear], err_msg=msg(tag, "finger-angle cause"))
      np.testing.assert_array_equal(bit[clear], bit_want[clear], err_msg=msg(tag, "cause vs the reference"))
      for s in range(4):
        at = stage == s
        by_f = at & clear & (all_sum > t1) & (others_sum <= t1)  # theta_F alone takes the sum across theta1
        assert np.sum(by_f) >= 3 and np.sum(at & clear & (others_sum > t1)) >= 3, msg(tag, f"stage {s} coverage")
        assert np.all(bit[by_f] == (s >= angle_term_stage)), msg(tag, f"theta_F in the termination at stage {s}")
        down = at & (th[:, f] == 0.0)
        moved = at & (th[:, f] > 0.0)
        assert down.sum() >= 3 and moved.sum() >= 3, msg(tag, f"stage {s} coverage of theta_F")
        shift = got["terms"][:, 3] + P["w_dir"] * others_sum  # theta_F's share of w_dir r_dir
        np.testing.assert_allclose(shift[moved], -P["w_dir"] * th[moved, f] if s >= 2 else 0.0, atol=3e-6,
                                   err_msg=msg(tag, f"theta_F in r_dir at stage {s}"))


# ----------------------------------------------------------------------------- roll / pitch

@wp.kernel
def _roll_pitch_kernel(obj_mat: wp.array(dtype=wp.mat33), init_mat: wp.array(dtype=wp.mat33),
                       out: wp.array(dtype=wp.vec2)):
  i = wp.tid()
  out[i] = rw.roll_pitch(obj_mat[i], init_mat[i])


def _roll_pitch(obj_mat, init_mat):
  out = wp.zeros(len(obj_mat), dtype=wp.vec2, device=DEVICE)
  wp.launch(_roll_pitch_kernel, dim=len(obj_mat), inputs=[_arr(np.asarray(obj_mat, np.float32), wp.mat33),
                                                         _arr(np.asarray(init_mat, np.float32), wp.mat33)],
            outputs=[out], device=DEVICE)
  return out.numpy()


def test_roll_pitch_convention():
  rng = rng_for("roll_pitch")
  n = 64
  r0 = ref.random_rotations(rng, n)
  upright = np.stack([ref.rot_z(v) for v in rng.uniform(-np.pi, np.pi, n)])
  phi, psi, gam = (rng.uniform(-1.2, 1.2, n) for _ in range(3))
  cases = {
    "R0 Rx(phi): roll = phi": (np.stack([r0[i] @ ref.rot_x(phi[i]) for i in range(n)]), r0, phi, 0 * phi),
    "R0 Ry(psi): pitch = psi": (np.stack([r0[i] @ ref.rot_y(psi[i]) for i in range(n)]), r0, 0 * psi, psi),
    "R0 Rz(yaw): nothing": (np.stack([r0[i] @ ref.rot_z(gam[i]) for i in range(n)]), r0, 0 * gam, 0 * gam),
    "world yaw of an upright object: nothing": (np.stack([ref.rot_z(gam[i]) @ upright[i] for i in range(n)]), upright,
                                                0 * gam, 0 * gam),
    "yaw, then roll about the new depth axis": (np.stack([r0[i] @ ref.rot_z(gam[i]) @ ref.rot_x(phi[i])
                                                           for i in range(n)]), r0, phi, 0 * phi),
  }
  for name, (m, m0, roll, pitch) in cases.items():
    got = _roll_pitch(m, m0)
    np.testing.assert_allclose(got[:, 0], roll, atol=2e-6, err_msg=msg(name, "roll"))
    np.testing.assert_allclose(got[:, 1], pitch, atol=2e-6, err_msg=msg(name, "pitch"))
    want_roll, want_pitch = ref.roll_pitch(m, m0)
    np.testing.assert_allclose(got, np.stack([want_roll, want_pitch], 1), atol=2e-6, err_msg=msg(name, "reference"))
  # Random orientations include ill-conditioned ones: atan2(a, b) moves by |d(a, b)| / |(a, b)|,
  # and the kernel's float32 matrices perturb u = (R_init^T R)[2, :] by up to ~1e-6, so the
  # tolerance grows where the pair (a, b) is short.
  m = ref.random_rotations(rng, n)
  u = np.einsum("...ji,...jk->...ik", r0, m)[:, 2, :]
  short = np.stack([np.hypot(u[:, 1], u[:, 2]), np.hypot(u[:, 0], u[:, 2])], 1)
  err = np.abs(_roll_pitch(m, r0) - np.stack(ref.roll_pitch(m, r0), 1))
  err = np.minimum(err, 2 * np.pi - err)  # a wrap at ±pi is no error
  assert np.all(err <= 2e-6 + 1e-6 / short), msg("random orientations", f"max error {err.max():.3g}")


def test_r_yaw_pays_the_heading_nearing_its_target():
  """r_yaw = |e(start)| - |e(now)| from stage yaw_min_stage on (0 before: stage 2 by default, 3 once
  attached) for the heading of the object's x axis about the world vertical, e wrapped to [-π, π]:
  scripted upright objects turned about the vertical by known angles, a tilt that leaves the
  heading, and the wrap at ±π (a target at 170° from a start at -170° is 20° away)."""
  rng = rng_for("r_yaw")
  n = 200
  start, target = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
  turn = rng.uniform(-np.pi, np.pi, n)
  tilt = rng.uniform(-0.2, 0.2, n)
  init_mat = np.stack([ref.rot_z(a) for a in start])
  # a tilt about the object's own x axis moves the vertical, not the heading of x
  obj_mat = np.stack([ref.rot_z(a + t) @ ref.rot_x(b) for a, t, b in zip(start, turn, tilt)])
  wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi
  stage = rng.integers(0, 4, n)
  zeros = np.zeros((n, 4))
  pos = np.zeros((n, 3))
  for w_yaw, min_stage in ((0.0, None), (0.7, None), (0.7, 3.0), (0.4, 2.0)):
    paid = stage >= (2 if min_stage is None else min_stage)
    want = np.where(paid, np.abs(wrap(start - target)) - np.abs(wrap(start + turn - target)), 0.0)
    extra = {} if min_stage is None else {"yaw_min_stage": min_stage}
    params = rw.params_abc(w_yaw=w_yaw, yaw_target=0.0, **extra)
    got = [launch_reward(rw.params_abc(w_yaw=w_yaw, yaw_target=float(t), **extra), 0,
                         *bodies(rng, pos[i:i + 1], obj_mat[i:i + 1]), pos[i:i + 1], init_mat[i:i + 1],
                         stage[i:i + 1], zeros[:1], zeros[:1], zeros[:1], zeros[:1])
           for i, t in enumerate(target)]
    t_yaw = np.array([g["terms"][0, rw.TERM_NAMES.index("yaw")] for g in got])
    np.testing.assert_allclose(t_yaw, w_yaw * want, atol=2e-5, err_msg=msg("w_yaw", w_yaw, "min stage", min_stage))
    assert params.w_yaw == pytest.approx(w_yaw)
    if w_yaw > 0:
      assert np.all(t_yaw[~paid] == 0.0) and np.sum(np.abs(t_yaw[paid]) > 1e-3) > 20, msg(min_stage)
  t = np.deg2rad
  cases = [("nearer by 30°", 0.0, 30.0, 45.0, t(30.0)), ("past the target", 0.0, 60.0, 45.0, t(30.0)),
           ("turned away", 0.0, -10.0, 45.0, -t(10.0)), ("across ±180°", -170.0, 175.0, 170.0, t(15.0)),
           ("still", 20.0, 20.0, 128.0, 0.0)]
  for name, a0, a1, target_deg, r in cases:
    got = launch_reward(rw.params_d(w_yaw=1.0, yaw_target=t(target_deg)), 1,
                        *bodies(rng, pos[:1], ref.rot_z(t(a1))[None]), pos[:1], ref.rot_z(t(a0))[None], [3],
                        zeros[:1], zeros[:1], zeros[:1], zeros[:1])
    assert got["terms"][0, rw.TERM_NAMES.index("yaw")] == pytest.approx(r, abs=2e-5), msg(name)


# ----------------------------------------------------------------------------- termination

def test_termination_boundaries():
  rng = rng_for("termination")
  for name, params, P in (("abc", rw.params_abc(), ref.table_params("abc")),
                          ("custom", rw.params_d(theta1=1.5, theta2=0.1, drop_distance=0.02),
                           {**ref.table_params("d"), "theta1": 1.5, "theta2": 0.1, "drop_distance": 0.02})):
    t1, t2, drop = P["theta1"], P["theta2"], P["drop_distance"]
    d_ang, d_pos = 1e-4, 1e-5
    cases = []  # (label, theta [4], relative rotation, displacement, stage, expected cause)
    quiet = np.full(4, 0.1)
    cases.append(("all quiet, stage 3", quiet, np.eye(3), np.zeros(3), 3, 0))
    cases.append(("sum theta just below", np.full(4, (t1 - d_ang) / 4), np.eye(3), np.zeros(3), 3, 0))
    cases.append(("sum theta just above", np.full(4, (t1 + d_ang) / 4), np.eye(3), np.zeros(3), 3, 2))
    cases.append(("one finger carries the sum", "holder", np.eye(3), np.zeros(3), 1, 2))
    cases.append(("the crossing finger turning away is no termination", "crosser", np.eye(3), np.zeros(3), 1, 0))
    cases.append(("the crossing finger counts down the far side", "crosser", np.eye(3), np.zeros(3), 2, 2))
    cases.append(("roll just below", quiet, ref.rot_x(t2 - d_ang), np.zeros(3), 2, 0))
    cases.append(("roll just above", quiet, ref.rot_x(t2 + d_ang), np.zeros(3), 3, 4))
    cases.append(("negative roll just above", quiet, ref.rot_x(-t2 - d_ang), np.zeros(3), 0, 4))
    cases.append(("pitch far beyond theta2 does not terminate", quiet, ref.rot_y(t2 + 0.2), np.zeros(3), 3, 0))
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    cases.append(("displacement just below drop", quiet, np.eye(3), (drop - d_pos) * u, 3, 0))
    cases.append(("displacement just above drop", quiet, np.eye(3), (drop + d_pos) * u, 3, 1))
    cases.append(("everything at once", np.full(4, t1), ref.rot_x(t2 + 0.1), 2 * drop * u, 3, 7))
    nw = len(cases)
    init_pos = rng.uniform(-0.1, 0.1, (nw, 3))
    init_mat = ref.random_rotations(rng, nw)
    obj_mat = np.einsum("wij,wjk->wik", init_mat, np.stack([c[2] for c in cases]))
    xpos, xmat = bodies(rng, init_pos + np.stack([c[3] for c in cases]), obj_mat)
    stage = np.array([c[4] for c in cases])
    f = int(rng.integers(0, 4))
    holder = (f + 1) % 4
    special = {"holder": np.where(np.arange(4) == holder, t1 + d_ang, 0.0),
               "crosser": np.where(np.arange(4) == f, t1 + d_ang, 0.0)}
    theta = np.stack([special[c[1]] if isinstance(c[1], str) else c[1] for c in cases])
    dplane, dx = rng.uniform(0.0, 0.02, (nw, 4)), rng.uniform(-0.005, 0.02, (nw, 4))
    dtop = dplane + 0.01
    got = launch_reward(params, f, xpos, xmat, init_pos, init_mat, stage, dplane, dtop, dx, theta)
    want = reference_reward(P, f, xpos, xmat, init_pos, init_mat, stage, dplane, dtop, dx, theta)
    for w, c in enumerate(cases):
      tag = f"params {name}: {c[0]}"
      assert got["cause"][w] == c[5] and want["cause"][w] == c[5], msg(tag, "cause", got["cause"][w], want["cause"][w])
      assert got["terminated"][w] == int(c[5] != 0), msg(tag, "terminated")
      assert got["terms"][w, rw.TERM_NAMES.index("term")] == pytest.approx(-P["c_term"] if c[5] else P["c_term"]), msg(tag, "r_term")
      assert got["success"][w] == int(c[4] == 3 and c[5] == 0), msg(tag, "success")
    np.testing.assert_allclose(got["terms"], want["terms"], atol=3e-6, err_msg=msg(name, "terms"))
    w = [c[0] for c in cases].index("pitch far beyond theta2 does not terminate")
    assert got["terms"][w, 4] == pytest.approx(-P["w_rot"] * (t2 + 0.2), abs=1e-5), msg("pitch costs reward")


def test_drop_distance_is_strict():
  """A displacement of exactly drop_distance (exact in float32 along an axis) is alive."""
  params = rw.params_abc()
  drop = np.float32(ref.DROP_DISTANCE)
  disp = np.array([[drop, 0, 0], [0, -drop, 0], [0, 0, np.nextafter(drop, np.float32(1))]], np.float32)
  nw = len(disp)
  xpos = np.zeros((nw, NBODY, 3), np.float32)
  xpos[:, OBJECT_BODY] = disp
  xmat = np.tile(np.eye(3, dtype=np.float32), (nw, NBODY, 1, 1))
  got = launch_reward(params, 0, xpos, xmat, np.zeros((nw, 3)), np.tile(np.eye(3), (nw, 1, 1)), np.full(nw, 3),
                      np.zeros((nw, 4)), np.zeros((nw, 4)), np.zeros((nw, 4)), np.full((nw, 4), 0.1))
  np.testing.assert_array_equal(got["cause"], [0, 0, 1], err_msg=msg("exactly at / one ulp above drop_distance"))


# ----------------------------------------------------------------------------- scripted crossing

@pytest.mark.parametrize("crossing_finger,row,face,max_stage",
                         [(3, "abc", 0.0, 1.0), (1, "d", 0.0, 1.0), (3, "abc", 1.0, 1.0), (1, "d", 1.0, 1.0),
                          (3, "abc", 0.0, 0.0), (1, "d", 1.0, 0.0), (0, "d", 0.0, 1.0), (2, "abc", 1.0, 0.0)])
def test_crossing_trajectory_gives_the_step_wise_reward(crossing_finger, row, face, max_stage):
  """F lifts off its start side, rises above the top, moves in towards the footprint,
  crosses it, passes the far rim above the top's height (still over the top), comes down on the far side and
  attaches, loses and regains contact, goes back over the top and back to its start side; the
  object stays put. Every step is paid on the stage F is in now. face = det_to_face: r_det on
  d^z_F (the plane of the top to the tip's surface) or on the distance to the top face;
  max_stage = det_max_stage: r_det at stage 0 only, or also over the top (stage 1)."""
  rng = rng_for(f"trajectory{crossing_finger}{row}{face}{max_stage}")
  f = crossing_finger
  params = ROWS[row](det_to_face=face, det_max_stage=max_stage)
  P = {**ref.table_params(row), "det_to_face": face, "det_max_stage": max_stage}
  nw = 6
  s = Script(rng, nw, f)
  a = s.a.astype(np.float64)
  a1, a3 = a[:, 0], a[:, 2]
  r_f = s.tip_radius[f]
  g = a1 + r_f
  tips = grasp_layout(s.a, s.tip_radius)  # the final (clockwise) layout; F starts mirrored
  s0 = -np.sign(tips[0, f, 0])
  tips[:, f, 0] *= -1
  z0 = tips[:, f, 2].copy()
  theta = np.array([0.1, 0.15, 0.2, 0.25])
  theta_moving = theta.copy()
  theta_moving[f] = 0.4
  s.start(tips, theta)
  assert np.all(s.start_side[:, f] == s0), msg("start side")

  everyone = np.ones(4, int)
  without_f = everyone.copy()
  without_f[f] = 0
  hover = a3 + 0.012  # the tip's surface 3-4.5 mm above the top
  lift = [a3 - 0.010, a3 - 0.006, a3 - 0.002, a3 + 0.004, hover]
  script = [("touch at the start", s0 * g, z0, theta, everyone, 0)]
  script.append(("detach", s0 * (g + 0.004), z0, theta_moving, without_f, 0))
  script += [("lift", s0 * (g + 0.004), z, theta_moving, without_f, 0) for z in lift]
  script += [("move in above the top", s0 * x, hover, theta_moving, without_f, 0)
             for x in (g + 0.001, a1 + 0.001)]  # still outside the outline: |x| > a1
  script += [("over the top", x, hover, theta_moving, without_f, 1)
             for x in (s0 * 0.5 * a1, 0.0 * a1, -s0 * 0.5 * a1)]
  script.append(("beyond the far rim, above the top", -s0 * (g + 0.004), hover, theta_moving, without_f, 1))
  script += [("down the far side", -s0 * (g + 0.004), z, theta_moving, without_f, 2) for z in (a3 - 0.003, z0)]
  script.append(("approach", -s0 * (g + 0.002), z0, theta_moving, without_f, 2))
  script.append(("attach", -s0 * g, z0, theta, everyone, 3))
  script.append(("contact lost", -s0 * g, z0, theta, without_f, 2))
  script.append(("contact regained", -s0 * g, z0, theta, everyone, 3))
  script.append(("back over the top", -s0 * 0.5 * a1, hover, theta_moving, without_f, 1))
  script.append(("back on the start side", s0 * g, z0, theta, everyone, 0))

  rows = []
  prev = np.zeros(nw, np.int32)  # the stage reached before the step (record_start reset it)
  for label, x, z, th, touch, expect in script:
    tips[:, f, 0], tips[:, f, 2] = x, z
    d, links, got = s.step(tips, th, touch)
    tag = f"step {len(rows)} ({label})"
    reached = np.maximum(prev, min(expect, 2))
    assert np.all(got["stage_out"] == expect), msg(tag, "stage now", got["stage_out"])
    np.testing.assert_array_equal(got["stage"], reached, err_msg=msg(tag, "stage reached"))
    rew = launch_reward(params, f, d["xpos"], d["xmat"], s.init_pos, s.init_xmat, got["stage_out"], got["dplane"],
                        got["dtop"], got["dx"], got["theta"], got["touch"])
    rs = reference_state(d, s.a, s.eps, s.tip_radius, links, s.start_side, prev, f)
    np.testing.assert_array_equal(rs["stage_out"], expect, err_msg=msg(tag, "reference stage"))
    prev = got["stage"]
    want = reference_reward(P, f, d["xpos"], d["xmat"], s.init_pos, s.init_xmat, rs["stage_out"], rs["dplane"],
                            rs["dtop"], rs["dx"], rs["theta"], rs["touch"])
    np.testing.assert_allclose(rew["terms"], want["terms"], atol=1e-3 * max(P["w_att"], 1e-3) + 3e-6,
                               err_msg=msg(tag, "terms vs the reference chain"))
    np.testing.assert_allclose(rew["reward"], rew["terms"].sum(axis=1), atol=1e-6, err_msg=msg(tag, "reward != sum"))
    t = dict(zip(rw.TERM_NAMES, rew["terms"].T))
    dz_f = a3 - z
    if expect <= max_stage:
      # beside the long face at the tip's y: the gap to the outline along x
      gap = np.maximum(np.abs(x) - ref.top_outline_x_edge(tips[:, f, 1], a1, a[:, 1], s.eps[:, 1].astype(np.float64)),
                       0.0)
      want_det = np.hypot(dz_f, gap) if face else np.maximum(np.abs(dz_f) - r_f, 0.0)
      what = "r_det = -dtop_F" if face else "r_det = -max(|dz_F| - r_F, 0)"
      np.testing.assert_allclose(t["det"], -P["w_det"] * want_det, atol=3e-6, err_msg=msg(tag, what))
    else:
      assert np.all(t["det"] == 0.0), msg(tag, "r_det after crossing")
    want_x = (0.0, P["c_X1"], P["c_X1"] + P["c_X2"], P["c_X1"] + P["c_X2"])[expect]
    np.testing.assert_allclose(t["X"], want_x, atol=1e-7, err_msg=msg(tag, "r_X"))
    want_att = 0.0 if expect < 2 else -P["w_att"] * (got["dx"][:, f] - (P["c_att"] if expect == 3 else 0.0))
    np.testing.assert_allclose(t["att"], want_att, atol=1e-6, err_msg=msg(tag, "r_att"))
    if expect >= 2:
      np.testing.assert_allclose(got["dx"][:, f], rs["dx"][:, f], atol=1e-3, err_msg=msg(tag, "dx_F"))
    crossing = th[f] if expect >= 2 else 0.0
    np.testing.assert_allclose(t["dir"], -P["w_dir"] * (th.sum() - th[f] + crossing), atol=2e-5,
                               err_msg=msg(tag, "r_dir"))
    assert np.all(np.abs(t["rot"]) < 1e-5) and np.all(np.abs(t["pos"]) < 1e-6), msg(tag, "object moved")
    assert np.all(rew["terminated"] == 0) and np.allclose(t["term"], P["c_term"]), msg(tag, "terminated")
    np.testing.assert_array_equal(rew["success"], int(expect == 3), err_msg=msg(tag, "success"))
    rows.append((label, expect, rew["terms"], got["dx"][:, f].copy()))

  labels = [r[0] for r in rows]
  det = np.array([r[2][:, 0] for r in rows])
  lifting = [i for i, l in enumerate(labels) if l in ("detach", "lift")]
  up_to_top = lifting[:4]  # detach and the lift heights below the top
  assert np.all(np.diff(det[up_to_top], axis=0) >= 0) and np.all(det[up_to_top[0]] < det[up_to_top[1]]), \
    msg("r_det must increase while lifting up to the top", det[up_to_top].T)
  if face:
    assert np.all(np.diff(det[up_to_top], axis=0) > 0), msg("dtop_F falls all the way up", det[up_to_top].T)
  else:  # d^z_F is 0 while the tip sphere cuts the plane of the top: 6, 2 mm below and 4 mm above it
    assert np.all(det[lifting[2:5]] == 0.0), msg("no r_det while the tip sphere cuts the plane", det[lifting].T)
  assert np.all(det[lifting[-1]] < det[lifting[-2]]), msg("lifting far above the top must cost", det[lifting].T)
  moving_in = [lifting[-1]] + [i for i, l in enumerate(labels) if l == "move in above the top"]
  if face:
    assert np.all(np.diff(det[moving_in], axis=0) > 0), msg("r_det must increase moving in", det[moving_in].T)
  else:
    np.testing.assert_allclose(det[moving_in], np.broadcast_to(det[moving_in[0]], det[moving_in].shape), atol=1e-7,
                               err_msg=msg("d^z_F alone: nothing for moving in at the same height"))
  over = [i for i, l in enumerate(labels) if "over the top" in l]
  if max_stage >= 1:  # hovering over the face still costs r_det
    assert np.all(det[over] < -0.5 * P["w_det"] * (0.012 - r_f)), msg("r_det over the top", det[over].T)
  else:
    assert np.all(det[over] == 0.0), msg("no r_det over the top", det[over].T)
  approach = [labels.index("down the far side") + 1, labels.index("approach"), labels.index("attach")]
  dx_f = np.array([rows[i][3] for i in approach])
  assert np.all(np.diff(dx_f, axis=0) < 0), msg("d^x must shrink while attaching", dx_f.T)
  transition = np.array([r[2][:, 0] + r[2][:, 1] + r[2][:, 2] for r in rows])
  stages = np.array([r[1] for r in rows])
  for lo, hi in ((0, 1), (1, 2), (2, 3)):
    assert np.all(transition[stages == lo].max(axis=0) < transition[stages == hi].min(axis=0)), \
      msg(f"r_transition of stage {lo} must stay below stage {hi}", transition.T)
