"""kernels/reward.py's hand-over to the next primitive against tests/reference.py: r_rot from the
grasp's up axis, r_pos from the grasp's place, r_span and r_load, each on random worlds and hand-built cases.

Random inputs are fresh every run: the seed is drawn per run (override with
APRICOT_TEST_SEED) and printed in every assertion message.
"""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from apricot.kernels import reward as rw
from kernel_cases import (
  OBJECT_BODY,
  launch_reward,
  msg,
  random_reward_inputs,
  reference_reward,
  rng_for,
  tip_sites_around,
)

ROWS = {"abc": rw.params_abc, "d": rw.params_d}


def with_and_without(row: str, option: str, crossing_finger: int, inputs) -> tuple[dict, dict, dict, dict]:
  """The reward with option = 1 and without it, the reference's with it, and the reference's params."""
  P = {**ref.table_params(row), option: 1.0}
  got = launch_reward(ROWS[row](**{option: 1.0}), crossing_finger, *inputs)
  without = launch_reward(ROWS[row](), crossing_finger, *inputs)
  return got, without, reference_reward(P, crossing_finger, *inputs), P


def assert_only_term_changed(got: dict, without: dict, k: int, row: str) -> None:
  """Every term but term k, the termination and the success the same with the option as without."""
  np.testing.assert_array_equal(np.delete(got["terms"], k, 1), np.delete(without["terms"], k, 1),
                                err_msg=msg(row, "other terms"))
  for key in ("terminated", "cause", "success"):
    np.testing.assert_array_equal(got[key], without[key], err_msg=msg(row, key))


def test_rot_from_grasp_pays_the_tilt_from_the_grasps_up_axis():
  """With rot_from_grasp = 1, r_rot is the roll and pitch of GRASP_UP seen from the object whatever
  the start, and the roll termination still the episode's: an object at Q Rz(c) Rx(a) or Q Rz(c) Ry(a),
  Q taking the world's z to GRASP_UP, pays -w_rot |a| from any initial orientation; on random worlds
  against the reference, every other term unchanged."""
  rng = rng_for("rot_from_grasp")
  nw = 300
  k = rw.TERM_NAMES.index("rot")
  for row in ("abc", "d"):
    inputs = list(random_reward_inputs(rng, nw))
    a = rng.uniform(-0.4, 0.4, nw)
    q = ref.rotation_between(np.array([0.0, 0.0, 1.0]), np.asarray(rw.GRASP_UP, float))
    assert np.degrees(np.arccos(q[2, 2])) == pytest.approx(6.9, abs=0.1), msg("GRASP_UP's tilt")
    mat = np.stack([q @ ref.rot_z(rng.uniform(-np.pi, np.pi)) @ (ref.rot_x(x) if w % 2 else ref.rot_y(x))
                    for w, x in enumerate(a)])
    inputs[1] = inputs[1].copy()
    inputs[1][:, OBJECT_BODY] = mat
    got, without, want, P = with_and_without(row, "rot_from_grasp", 1, inputs)
    np.testing.assert_allclose(got["terms"][:, k], -P["w_rot"] * np.abs(a), atol=3e-6,
                               err_msg=msg(row, "r_rot from GRASP_UP"))
    np.testing.assert_allclose(got["terms"][:, k], want["terms"][:, k], atol=3e-6, err_msg=msg(row, "vs reference"))
    assert np.mean(np.abs(got["terms"][:, k] - without["terms"][:, k]) > 1e-3) > 0.9, msg(row, "same as from the start")
    assert_only_term_changed(got, without, k, row)


def test_pos_from_grasp_pays_the_distance_from_the_grasps_place():
  """With pos_from_grasp = 1, r_pos = -w_pos ||p - GRASP_POS|| whatever the start, the drop termination
  still the episode's; against the reference, every other term unchanged."""
  rng = rng_for("pos_from_grasp")
  nw = 300
  k = rw.TERM_NAMES.index("pos")
  for row in ("abc", "d"):
    inputs = list(random_reward_inputs(rng, nw))
    u = rng.normal(size=(nw, 3))
    dist = rng.uniform(0.0, 0.05, nw)
    inputs[0] = inputs[0].copy()
    inputs[0][:, OBJECT_BODY] = np.asarray(rw.GRASP_POS) + u / np.linalg.norm(u, axis=1, keepdims=True) * dist[:, None]
    got, without, want, P = with_and_without(row, "pos_from_grasp", 2, inputs)
    np.testing.assert_allclose(got["terms"][:, k], -P["w_pos"] * dist, atol=1e-6, err_msg=msg(row, "r_pos"))
    np.testing.assert_allclose(got["terms"][:, k], want["terms"][:, k], atol=1e-6, err_msg=msg(row, "vs reference"))
    assert np.mean(np.abs(got["terms"][:, k] - without["terms"][:, k]) > 1e-5) > 0.9, msg(row, "same as from the start")
    assert_only_term_changed(got, without, k, row)
    assert np.any(got["cause"] & 1), msg(row, "no world dropped from its own start")


def test_grasp_up_and_pos_are_the_grasp_banks():
  """GRASP_UP and GRASP_POS against fresh grasps of the training shapes (`apricot states`): the mean
  up axis within 1° and the mean position within 3 mm of them, each grasp's within 6° and 10 mm
  (of 1,400 grasps none lay beyond 5° or 7.3 mm; the mean axis within 0.2°, the mean position 0.4 mm)."""
  from apricot.sim.bank import BankConfig, generate_bank

  bank = generate_bank(BankConfig(num_envs=18, device="cpu", seed=int(rng_for("grasp").integers(1 << 16)))).bank
  assert len(bank) >= 9, msg("too few grasps held", len(bank))
  pos, quat = bank.qpos[:, -7:-4].astype(np.float64), bank.qpos[:, -4:].astype(np.float64)
  w, x, y, z = quat.T / np.linalg.norm(quat, axis=1)
  up = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)  # the body's z axis
  angle = np.degrees(np.arccos(np.clip(up @ np.asarray(rw.GRASP_UP) / np.linalg.norm(rw.GRASP_UP), -1, 1)))
  mean_up = up.mean(0) / np.linalg.norm(up.mean(0))
  assert np.degrees(np.arccos(mean_up @ np.asarray(rw.GRASP_UP) / np.linalg.norm(rw.GRASP_UP))) < 1.0, \
    msg("mean up axis", mean_up)
  assert np.all(angle < 6.0), msg("up axis", angle)
  assert np.linalg.norm(pos.mean(0) - rw.GRASP_POS) < 0.003, msg("mean position", pos.mean(0))
  assert np.all(np.linalg.norm(pos - rw.GRASP_POS, axis=1) < 0.010), msg("positions", pos)


def test_r_span_charges_the_next_fingers_side_mates_outside_the_other_sides_span():
  """Hand-built, with I next: the thumb on I's side at y = 50 mm, M and R opposite at -7 and 21 mm:
  29 mm, and 3 mm for the centre, 7 mm inside the span of T, M, R where 10 mm are wanted; the thumb
  within their span, or on their side: the 3 mm alone; M and R at 40 and 21 mm, the thumb at -30 mm:
  51 mm; at s < 3, or with next_finger = -1: nothing; a 2 cm margin adds 10 mm where the centre counts;
  mates_margin 15 mm adds how far the thumb on I's side lies beyond 15 mm of the centre (35, 0, 15 mm),
  nothing where I is alone on its side; span_bonus 4 cm pays 4 cm less each gap, never below zero.
  Random worlds (every next finger, tips anywhere, margins 0-3 cm) against the reference."""
  rng = rng_for("r_span")
  k = rw.TERM_NAMES.index("span")
  inputs = list(random_reward_inputs(rng, 5))
  inputs[4] = np.array([3, 3, 3, 3, 2])
  y = np.array([[50.0, -27.0, -7.0, 21.0], [10.0, -27.0, -7.0, 21.0], [-30.0, -27.0, 40.0, 21.0],
                [50.0, -27.0, -7.0, 21.0], [50.0, -27.0, -7.0, 21.0]]) / 1000
  x = np.array([[15.0, 20.0, -21.0, -21.0]] * 3 + [[-15.0, 20.0, -21.0, -21.0]] + [[15.0, 20.0, -21.0, -21.0]]) / 1000
  obj_pos = inputs[0][:, OBJECT_BODY].astype(np.float64)
  obj_mat = inputs[1][:, OBJECT_BODY].astype(np.float64)
  inputs[11] = tip_sites_around(rng, obj_pos, obj_mat, y, x)
  w = 2.0
  got = launch_reward(rw.params_abc(w_span=w, next_finger=1.0), 2, *inputs)["terms"][:, k]
  np.testing.assert_allclose(got, -w * np.array([0.032, 0.003, 0.051, 0.003, 0.0]), atol=2e-6,
                             err_msg=msg("hand-built r_span", got))
  off = launch_reward(rw.params_abc(w_span=w, next_finger=-1.0), 2, *inputs)["terms"][:, k]
  assert np.all(off == 0.0), msg("r_span with next_finger -1", off)
  wide = launch_reward(rw.params_abc(w_span=w, next_finger=1.0, span_margin=0.02), 2, *inputs)["terms"][:, k]
  np.testing.assert_allclose(wide, -w * np.array([0.042, 0.013, 0.051, 0.013, 0.0]), atol=2e-6,
                             err_msg=msg("hand-built r_span, 2 cm margin", wide))
  mates = launch_reward(rw.params_abc(w_span=w, next_finger=1.0, mates_margin=0.015), 2, *inputs)["terms"][:, k]
  np.testing.assert_allclose(mates, -w * np.array([0.032 + 0.035, 0.003, 0.051 + 0.015, 0.003, 0.0]),
                             atol=2e-6, err_msg=msg("hand-built r_span, the thumb within 15 mm of the centre", mates))
  bonus = launch_reward(rw.params_abc(w_span=w, next_finger=1.0, span_bonus=0.04), 2, *inputs)["terms"][:, k]
  np.testing.assert_allclose(bonus, w * np.array([0.008, 0.037, 0.0, 0.037, 0.0]), atol=2e-6,
                             err_msg=msg("hand-built r_span as a 4 cm bonus", bonus))
  nw = 300
  for nxt in (0, 1, 2, 3):
    m, c, b = rng.uniform(0.0, 0.03), rng.choice([0.0, rng.uniform(0.0, 0.03)]), rng.choice([0.0, 0.08])
    P = {**ref.table_params("abc"), "w_span": w, "span_margin": m, "mates_margin": c, "span_bonus": b,
         "next_finger": nxt}
    for f in range(4):
      inputs = random_reward_inputs(rng, nw)
      got = launch_reward(rw.params_abc(w_span=w, span_margin=m, mates_margin=c, span_bonus=b,
                                        next_finger=float(nxt)), f, *inputs)
      want = reference_reward(P, f, *inputs)
      np.testing.assert_allclose(got["terms"][:, k], want["terms"][:, k], atol=3e-6,
                                 err_msg=msg(f"next finger {nxt}, crossing finger {f}"))
      paid = -got["terms"][:, k] if b == 0.0 else got["terms"][:, k]
      assert np.sum(paid > 1e-3) > 0.05 * nw, msg(nxt, f, "too few charged (or paid) worlds")
      assert np.all(got["terms"][inputs[4] != 3, k] == 0.0), msg(nxt, f, "charged before attaching")


def test_r_span_places_the_lone_finger_opposite_the_next_fingers_side():
  """Hand-built, with M next after primitive_b (T, I and M on one side, R alone on the other): the
  lone ring finger is placed within the span of T and I, not T and I at the ring finger. R at
  -12 mm, I and T at 18 and 62 mm: 30 mm (the old reading, T and I from R: 104 mm); R at 5 mm
  between I at -15 and T at 40 mm: nothing; R at 30 mm inside I 18 and T 62 mm: the centre's
  28 mm alone; mates_margin 15 mm adds how far R lies beyond 15 mm of the centre (0, 0, 15 mm)."""
  rng = rng_for("r_span_lone")
  k = rw.TERM_NAMES.index("span")
  inputs = list(random_reward_inputs(rng, 3))
  inputs[4] = np.array([3, 3, 3])
  y = np.array([[62.0, 18.0, -20.0, -12.0], [40.0, -15.0, -20.0, 5.0], [62.0, 18.0, -20.0, 30.0]]) / 1000
  x = np.array([[15.0, 20.0, 18.0, -21.0]] * 3) / 1000
  obj_pos = inputs[0][:, OBJECT_BODY].astype(np.float64)
  obj_mat = inputs[1][:, OBJECT_BODY].astype(np.float64)
  inputs[11] = tip_sites_around(rng, obj_pos, obj_mat, y, x)
  w = 2.0
  got = launch_reward(rw.params_abc(w_span=w, next_finger=2.0), 0, *inputs)["terms"][:, k]
  np.testing.assert_allclose(got, -w * np.array([0.030, 0.0, 0.028]), atol=2e-6,
                             err_msg=msg("hand-built r_span after primitive_b", got))
  mates = launch_reward(rw.params_abc(w_span=w, next_finger=2.0, mates_margin=0.015), 0, *inputs)["terms"][:, k]
  np.testing.assert_allclose(mates, -w * np.array([0.030, 0.0, 0.028 + 0.015]), atol=2e-6,
                             err_msg=msg("hand-built r_span after primitive_b, R within 15 mm of the centre", mates))
  P = {**ref.table_params("abc"), "w_span": w, "next_finger": 2}
  np.testing.assert_allclose(reference_reward(P, 0, *inputs)["terms"][:, k], got, atol=2e-6, err_msg=msg("reference"))


def test_r_load_charges_the_next_fingers_force_once_attached():
  """w_load r_load = -w_load N_L at s = 3 for L = next_finger, nothing at s < 3 or with L = -1, every
  other term unchanged; against the reference on random worlds for every L and crossing finger."""
  rng = rng_for("r_load")
  nw = 300
  for row in ("abc", "d"):
    for load in (-1, 0, 1, 2, 3):
      w = rng.uniform(0.01, 0.2)
      base, params = ROWS[row](), ROWS[row](w_load=w, next_finger=float(load))
      P = {**ref.table_params(row), "w_load": w, "next_finger": load}
      for f in range(4):
        inputs = random_reward_inputs(rng, nw)
        stage, force = inputs[4], np.asarray(inputs[10], np.float32).astype(np.float64)
        tag = f"row {row}, load finger {load}, w_load {w:.3f}, crossing finger {f}"
        got, without = launch_reward(params, f, *inputs), launch_reward(base, f, *inputs)
        want = reference_reward(P, f, *inputs)
        k = rw.TERM_NAMES.index("load")
        np.testing.assert_allclose(got["terms"][:, k], want["terms"][:, k], atol=3e-6, err_msg=msg(tag, "vs reference"))
        expect = np.where(stage == 3, -w * force[:, load], 0.0) if load >= 0 else np.zeros(nw)
        np.testing.assert_allclose(got["terms"][:, k], expect, atol=3e-6, err_msg=msg(tag, "r_load"))
        if load >= 0:
          assert np.sum(got["terms"][:, k] < -1e-3) > 0.05 * nw, msg(tag, "too few charged worlds")
        np.testing.assert_allclose(got["reward"] - got["terms"][:, k], without["reward"], atol=1e-5,
                                   err_msg=msg(tag, "other terms changed"))
        np.testing.assert_array_equal(np.delete(got["terms"], k, 1), np.delete(without["terms"], k, 1),
                                      err_msg=msg(tag, "other terms"))
