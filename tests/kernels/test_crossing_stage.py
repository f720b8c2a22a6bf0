"""The crossing finger's stage now and the desired contact-state (kernels/contact_state.py) on
hand-built worlds: a finger lying across the top face, one that comes back to its start side,
one down the far side touching with one link or another, its tip's surface below the top or not,
or with another finger walked around to the far side, and one that reaches the far side without
ever going over the top. Every world is also checked against tests/reference.py, and the reward
(kernels/reward.py) is launched on the contact-state's outputs where the stage decides what it
pays.

Random shapes and poses are fresh every run: the seed is drawn per run (override with
APRICOT_TEST_SEED) and printed in every assertion message.
"""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from apricot.kernels import reward as rw
from kernel_cases import (
  E1,
  HEIGHT,
  WIDTH,
  Script,
  _arr,
  grasp_layout,
  launch_contact_state,
  launch_reward,
  msg,
  reference_reward,
  reference_state,
  rng_for,
  world_data,
)

ROWS = {"abc": rw.params_abc, "d": rw.params_d}
EVERYONE = (1, 1, 1, 1)


def _start(rng, f, nw=8):
  """Worlds in the final (clockwise) grasp layout, but with F starting mirrored on the other
  side of the mid-plane; returns the Script, the tips, F's start side, the gap g between the
  tip's centre and the surface beside it, and z0, the grasp's height (15 mm below the top)."""
  s = Script(rng, nw, f)
  tips = grasp_layout(s.a, s.tip_radius)
  tips[:, f, 0] *= -1
  s.start(tips, 0.1)
  s0 = s.start_side[:, f].astype(np.float64)
  assert np.all(s0 == np.sign(tips[:, f, 0])), msg("start side")
  return s, tips, s0, s.a[:, 0].astype(np.float64) + s.tip_radius[f], tips[:, f, 2].copy()


def _place(tips, f, x, y, z):
  tips[:, f] = np.stack(np.broadcast_arrays(x, y, z), axis=1)


def _reference(s, d, links, before, got, sdf=False):
  """reference.contact_state on the step's inputs (the stage reached `before` it), compared with
  the kernel's outputs; sdf=True also computes the (slow) distances, for dx."""
  r = reference_state(d, s.a, s.eps, s.tip_radius, links, s.start_side, before, s.f,
                      sdf=None if sdf else np.zeros((s.nw, 4)))
  for k in ("side", "touch", "all_touch", "order_ok", "desired", "stage", "stage_out"):
    np.testing.assert_array_equal(got[k], r[k], err_msg=msg("reference", k))
  for k in ("dz", "dplane", "dtop"):
    np.testing.assert_allclose(got[k], r[k], atol=2e-6, err_msg=msg("reference", k))
  return r


@pytest.mark.parametrize("f", [3, 1])
def test_finger_lying_across_the_top_face_is_stage_1_not_desired(f):
  """F past the mid-plane with its tip resting on (or pressed into) the top face, touching
  with its distal link, the others touching, in clockwise order: everything desired asks for
  but the tip below the top. Stage 1 (over the top), not desired, whatever stage it reached."""
  rng = rng_for(f"across{f}")
  s, tips, s0, g, z0 = _start(rng, f)
  a = s.a.astype(np.float64)
  r_f = s.tip_radius[f]
  theta = np.full(4, 0.1)
  theta[f] = 1.5  # lying across: about horizontal
  for name, height, before in (("resting on the face", r_f, 0), ("pressed into the face", 0.5 * r_f, 1),
                               ("back on the face after the far side", r_f, 2)):
    _place(tips, f, -s0 * 0.5 * a[:, 0], tips[:, f, 1], a[:, 2] + height)
    inside = ref.top_outline_value(tips[:, f, 0], tips[:, f, 1], a[:, 0], a[:, 1], s.eps[:, 1].astype(np.float64))
    assert np.all(inside < 0.9), msg(name, "the tip is not well inside the outline", inside)
    s.stage = _arr(np.full(s.nw, before, np.int32), int)
    d, links, got = s.step(tips, theta, EVERYONE, f_links=(0, 0, 1))
    assert np.all(got["side"][:, f] * s0 < 0) and np.all(got["dz"][:, f] < 0), msg(name, "past the mid-plane, above")
    assert np.all(got["all_touch"] == 1) and np.all(got["order_ok"] == 1), msg(name, "touching, in order")
    assert np.all(got["desired"] == 0), msg(name, "lying across the top is not the desired state", got["desired"])
    assert np.all(got["stage_out"] == 1), msg(name, "stage now", got["stage_out"])
    assert np.all(got["stage"] == max(before, 1)), msg(name, "stage reached", got["stage"])
    _reference(s, d, links, np.full(s.nw, before), got)


@pytest.mark.parametrize("f, row", [(3, "abc"), (1, "d")])
def test_back_on_the_start_side_is_stage_0_and_pays_no_crossover(f, row):
  """F goes over the top, comes back to its start side (below the top, touching), goes over
  and down the far side, and comes back again: on the start side it is at stage 0 now while
  the stage reached stays 1 or 2, and the reward, launched on the contact-state's outputs, pays
  no c_X1 (nor c_X2, nor r_att) there, but r_det again."""
  rng = rng_for(f"back{f}{row}")
  s, tips, s0, g, z0 = _start(rng, f)
  a = s.a.astype(np.float64)
  params, P = ROWS[row](), ref.table_params(row)
  without_f = np.ones(4, int)
  without_f[f] = 0
  y = tips[:, f, 1].copy()
  script = [  # (label, x, z, touch, stage now, stage reached)
    ("over the top", -s0 * 0.3 * a[:, 0], a[:, 2] + 0.01, without_f, 1, 1),
    ("back on the start side", s0 * (g + 0.002), z0, EVERYONE, 0, 1),
    ("over the top again", s0 * 0.3 * a[:, 0], a[:, 2] + 0.01, without_f, 1, 1),
    ("down the far side, attached", -s0 * g, z0, EVERYONE, 3, 2),
    ("back on the start side after the far side", s0 * g, z0, EVERYONE, 0, 2),
  ]
  before = np.zeros(s.nw, np.int32)
  for label, x, z, touch, now, reached in script:
    _place(tips, f, x, y, z)
    d, links, got = s.step(tips, 0.1, touch)
    assert np.all(got["stage_out"] == now) and np.all(got["stage"] == reached), \
      msg(label, "stage now", got["stage_out"], "reached", got["stage"])
    r = _reference(s, d, links, before, got, sdf=True)
    before = got["stage"]
    rew = launch_reward(params, f, d["xpos"], d["xmat"], s.init_pos, s.init_xmat, got["stage_out"], got["dplane"],
                        got["dtop"], got["dx"], got["theta"], got["touch"])
    want = reference_reward(P, f, d["xpos"], d["xmat"], s.init_pos, s.init_xmat, r["stage_out"], r["dplane"],
                            r["dtop"], r["dx"], r["theta"], r["touch"])
    np.testing.assert_allclose(rew["terms"], want["terms"], atol=1e-3 * P["w_att"] + 3e-6,
                               err_msg=msg(label, "terms vs the reference chain"))
    t = dict(zip(rw.TERM_NAMES, rew["terms"].T))
    want_x = {0: 0.0, 1: P["c_X1"], 3: P["c_X1"] + P["c_X2"]}[now]
    np.testing.assert_allclose(t["X"], want_x, atol=1e-7, err_msg=msg(label, "r_X"))
    if now == 0:
      assert np.all(t["att"] == 0.0), msg(label, "no r_att on the start side", t["att"])
      np.testing.assert_allclose(t["det"], -P["w_det"] * got["dplane"][:, f], atol=1e-7, err_msg=msg(label, "r_det"))
      assert np.all(got["dplane"][:, f] > 0.005), msg(label, "the tip's surface well below the top")
    np.testing.assert_array_equal(rew["success"], int(now == 3), err_msg=msg(label, "success"))


def test_down_the_far_side_is_attached_only_with_the_middle_or_distal_link_below_the_top():
  """F over the top, then down the far side beside the face with the others touching, in
  clockwise order: stage 3 when it touches with its middle or distal link and its tip's surface
  is below the top (dz_F > r_F); stage 2 (not desired) touching with its proximal link only,
  not touching, or with its tip's centre below the top but its surface above (0 < dz_F < r_F)."""
  rng = rng_for("far_side_links")
  f = 3
  s, tips, s0, g, z0 = _start(rng, f)
  a = s.a.astype(np.float64)
  r_f = s.tip_radius[f]
  y = tips[:, f, 1].copy()
  _place(tips, f, -s0 * 0.3 * a[:, 0], y, a[:, 2] + 0.01)
  assert np.all(s.step(tips, 0.1, (1, 1, 1, 0))[2]["stage_out"] == 1), msg("over the top")
  cases = [  # (label, touch, F's links, z, stage now)
    ("proximal link only", EVERYONE, (1, 0, 0), z0, 2),
    ("distal link", EVERYONE, (0, 0, 1), z0, 3),
    ("middle link", EVERYONE, (0, 1, 0), z0, 3),
    ("proximal and distal links", EVERYONE, (1, 0, 1), z0, 3),
    ("not touching", (1, 1, 1, 0), (0, 0, 0), z0, 2),
    ("tip centre below the top, its surface above", EVERYONE, (0, 0, 1), a[:, 2] - 0.5 * r_f, 2),
    ("all three links, the surface above", EVERYONE, (1, 1, 1), a[:, 2] - 0.9 * r_f, 2),
    ("the surface just below", EVERYONE, (0, 1, 1), a[:, 2] - 1.1 * r_f, 3),
  ]
  for label, touch, f_links, z, now in cases:
    _place(tips, f, -s0 * g, y, z)
    d, links, got = s.step(tips, 0.1, touch, f_links=f_links)
    np.testing.assert_array_equal(links.reshape(s.nw, 4, 3)[:, f], np.tile(f_links, (s.nw, 1)), err_msg=msg(label))
    assert np.all(got["side"][:, f] * s0 < 0) and np.all(got["dz"][:, f] > 0), msg(label, "down the far side")
    assert np.all(got["order_ok"] == 1) and np.all(np.delete(got["touch"], f, axis=1) == 1), msg(label, "the others")
    assert np.all(got["stage_out"] == now) and np.all(got["desired"] == int(now == 3)), \
      msg(label, "stage now", got["stage_out"], "desired", got["desired"])
    assert np.all(got["stage"] == 2), msg(label, "stage reached", got["stage"])
    r = _reference(s, d, links, np.full(s.nw, 2), got)
    if np.all(a[:, 2] - z < r_f):
      assert np.all(r["dz"][:, f] < r_f) and np.all(got["dplane"][:, f] == 0.0), \
        msg(label, "the tip sphere cuts the plane of the top")


@pytest.mark.parametrize("f", [3, 1])
def test_another_finger_on_the_far_side_is_not_desired(f):
  """F attached down the far side, the others touching, in clockwise order, but the thumb walked
  around the object's end to the other side of the mid-plane: the contact-state is another node
  of the graph, so stage 2, not desired; at the same end on its own side it stays desired."""
  rng = rng_for(f"thumb_around{f}")
  s, tips, s0, g, z0 = _start(rng, f)
  a = s.a.astype(np.float64)
  y = tips[:, f, 1].copy()
  _place(tips, f, -s0 * 0.3 * a[:, 0], y, a[:, 2] + 0.01)
  assert np.all(s.step(tips, 0.1, (1, 1, 1, 1))[2]["stage_out"] == 1), msg("over the top")
  _place(tips, f, -s0 * g, y, z0)
  thumb_home = np.sign(tips[:, 0, 0])
  for label, side, now in (("the thumb at the end, its own side", thumb_home, 3),
                           ("the thumb around the end, the other side", -thumb_home, 2)):
    _place(tips, 0, side * 0.3 * a[:, 0], a[:, 1] + s.tip_radius[0], z0)
    d, links, got = s.step(tips, 0.1, EVERYONE)
    assert np.all(got["all_touch"] == 1) and np.all(got["order_ok"] == 1), msg(label, "touching, in order")
    assert np.all(got["side"][:, 0] == side), msg(label, "the thumb's side", got["side"][:, 0])
    assert np.all(got["stage_out"] == now) and np.all(got["desired"] == int(now == 3)), \
      msg(label, "stage now", got["stage_out"], "desired", got["desired"])
    _reference(s, d, links, np.full(s.nw, 2), got)


def test_tip_surface_level_with_the_top_is_not_desired():
  """Identity pose, exact floats: down the far side with dz_F == r_F exactly is stage 2 (the
  tip's surface touches the plane, not below it); one float32 step lower it is stage 3."""
  a1, a2, a3 = np.float32(0.0125), np.float32(WIDTH / 2), np.float32(HEIGHT / 2)
  r_f = np.float32(2.0 ** -7)
  level = a3 - r_f
  assert a3 - level == r_f, "the test's floats are not exact"
  z = np.array([level, np.nextafter(level, np.float32(0.0))], np.float32)
  nw, f = 2, 3
  tips = np.tile(np.array([[-0.02, 0.0, 0.03], [0.02, 0.03, 0.03], [0.02, 0.0, 0.03], [0.0, -0.03, 0.0]], np.float32),
                 (nw, 1, 1))
  tips[:, f, 0], tips[:, f, 2] = -a1 - r_f, z
  data = world_data(np.random.default_rng(0), np.zeros((nw, 3)), np.tile(np.eye(3), (nw, 1, 1)), tips,
                    np.tile(np.diag([1.0, -1.0, -1.0]), (nw, 4, 1, 1)))
  a = np.tile(np.array([a1, a2, a3], np.float32), (nw, 1))
  eps = np.tile(np.array([E1, 0.5], np.float32), (nw, 1))
  radius = np.array([0.009, 0.008, 0.0085, r_f])
  links = np.ones((nw, 12), np.int32)
  links[:, 3 * f:3 * f + 2] = 0  # F: the distal link only
  start_side = np.tile(np.array([-1.0, 1.0, 1.0, 1.0], np.float32), (nw, 1))  # the others where they are; F from +x
  got = launch_contact_state(data, a, eps, radius, links, start_side, _arr(np.ones(nw, np.int32), int), f)
  assert got["dz"][0, f] == r_f and got["dz"][1, f] > r_f, msg("dz_F", got["dz"][:, f])
  np.testing.assert_array_equal(got["order_ok"], 1, err_msg=msg("order"))
  np.testing.assert_array_equal(got["desired"], [0, 1], err_msg=msg("desired at dz_F == r_F and just beyond"))
  np.testing.assert_array_equal(got["stage_out"], [2, 3], err_msg=msg("stage now"))
  np.testing.assert_array_equal(got["dplane"][:, f], [0.0, np.float32(2.0 ** -28)],
                                err_msg=msg("dplane at the plane and one float32 step (2^-28 m) beyond"))
  r = reference_state(data, a, eps, radius, links, start_side, np.ones(nw, np.int32), f, sdf=np.zeros((nw, 4)))
  np.testing.assert_array_equal(r["desired"], [0, 1], err_msg=msg("reference desired"))
  np.testing.assert_array_equal(r["stage_out"], [2, 3], err_msg=msg("reference stage now"))


@pytest.mark.parametrize("f", [3, 0])
def test_down_the_far_side_without_going_over_the_top_is_stage_0(f):
  """F reaches the far side without ever being over the face (through the object, as a bank
  state or a jump between steps could put it, and above the top's height beside the far face)
  and holds the desired contact-state there: stage 0, no crossover reward and no success; once
  it goes over the top and back down, the same state is stage 3."""
  rng = rng_for(f"never_over{f}")
  s, tips, s0, g, z0 = _start(rng, f)
  a = s.a.astype(np.float64)
  params, P = rw.params_abc(), ref.table_params("abc")
  y = tips[:, f, 1].copy()
  script = [  # (label, x, z, stage now, stage reached, desired)
    ("down the far side, in the desired state", -s0 * g, z0, 0, 0, 1),
    ("above the top's height beside the far face", -s0 * (g + 0.004), a[:, 2] + 0.01, 0, 0, 0),
    ("down the far side again", -s0 * g, z0, 0, 0, 1),
    ("over the top", -s0 * 0.3 * a[:, 0], a[:, 2] + 0.01, 1, 1, 0),
    ("down the far side after the top", -s0 * g, z0, 3, 2, 1),
  ]
  before = np.zeros(s.nw, np.int32)
  for label, x, z, now, reached, desired in script:
    _place(tips, f, x, y, z)
    d, links, got = s.step(tips, 0.1, EVERYONE, f_links=(0, 0, 1))
    assert np.all(got["side"][:, f] * s0 < 0) or now == 1, msg(label, "on the far side")
    assert np.all(got["desired"] == desired), msg(label, "desired", got["desired"])
    assert np.all(got["stage_out"] == now) and np.all(got["stage"] == reached), \
      msg(label, "stage now", got["stage_out"], "reached", got["stage"])
    paid = desired == 1  # the reward on the desired state: c_X1 + c_X2, r_att and success only at stage 3
    r = _reference(s, d, links, before, got, sdf=paid)
    before = got["stage"]
    if paid:
      rew = launch_reward(params, f, d["xpos"], d["xmat"], s.init_pos, s.init_xmat, got["stage_out"], got["dplane"],
                          got["dtop"], got["dx"], got["theta"], got["touch"])
      want = reference_reward(P, f, d["xpos"], d["xmat"], s.init_pos, s.init_xmat, r["stage_out"], r["dplane"],
                              r["dtop"], r["dx"], r["theta"], r["touch"])
      np.testing.assert_allclose(rew["terms"], want["terms"], atol=1e-3 * P["w_att"] + 3e-6,
                                 err_msg=msg(label, "terms vs the reference chain"))
      t = dict(zip(rw.TERM_NAMES, rew["terms"].T))
      want_x, want_ok = (0.0, 0) if now == 0 else (P["c_X1"] + P["c_X2"], 1)
      np.testing.assert_allclose(t["X"], want_x, atol=1e-7, err_msg=msg(label, "r_X"))
      np.testing.assert_array_equal(rew["success"], want_ok, err_msg=msg(label, "success"))
      if now == 0:
        assert np.all(t["att"] == 0.0), msg(label, "no r_att before crossing over")


@pytest.mark.parametrize("f", [3, 2])
def test_rounding_the_far_rim_after_the_top_is_still_over_the_top(f):
  """F goes over the top, then past the far rim while its tip's centre is still above the top
  (beyond the outline): stage 1 now, c_X1 still paid, so the way down the far side has no
  stage-0 gap; then down the far side, attached. Beyond the near rim above the top (its start
  side) it is at stage 0, as it is past the far rim without having been over the top."""
  rng = rng_for(f"rounding{f}")
  s, tips, s0, g, z0 = _start(rng, f)
  a = s.a.astype(np.float64)
  params, P = rw.params_abc(), ref.table_params("abc")
  y = tips[:, f, 1].copy()
  script = [  # (label, x, z, stage now, stage reached)
    ("past the far rim above the top, never over it", -s0 * (g + 0.004), a[:, 2] + 0.004, 0, 0),
    ("over the top", -s0 * 0.3 * a[:, 0], a[:, 2] + 0.01, 1, 1),
    ("beyond the near rim above the top", s0 * (g + 0.004), a[:, 2] + 0.004, 0, 1),
    ("over the top again", -s0 * 0.3 * a[:, 0], a[:, 2] + 0.01, 1, 1),
    ("rounding the far rim", -s0 * (g + 0.004), a[:, 2] + 0.004, 1, 1),
    ("down the far side, attached", -s0 * g, z0, 3, 2),
  ]
  before = np.zeros(s.nw, np.int32)
  for label, x, z, now, reached in script:
    _place(tips, f, x, y, z)
    outline = ref.top_outline_value(tips[:, f, 0], tips[:, f, 1], a[:, 0], a[:, 1], s.eps[:, 1].astype(np.float64))
    assert now == 3 or (np.all(outline > 1.0) == (abs(x[0]) > a[0, 0])), msg(label, "outline", outline)
    d, links, got = s.step(tips, 0.1, EVERYONE, f_links=(0, 0, 1))
    assert np.all(got["stage_out"] == now) and np.all(got["stage"] == reached), \
      msg(label, "stage now", got["stage_out"], "reached", got["stage"])
    _reference(s, d, links, before, got)
    before = got["stage"]
    rew = launch_reward(params, f, d["xpos"], d["xmat"], s.init_pos, s.init_xmat, got["stage_out"], got["dplane"],
                        got["dtop"], got["dx"], got["theta"], got["touch"])
    t = dict(zip(rw.TERM_NAMES, rew["terms"].T))
    want_x = {0: 0.0, 1: P["c_X1"], 3: P["c_X1"] + P["c_X2"]}[now]
    np.testing.assert_allclose(t["X"], want_x, atol=1e-7, err_msg=msg(label, "r_X"))
