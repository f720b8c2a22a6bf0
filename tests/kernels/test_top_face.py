"""The contact-state's top-face and far-rim distances (dtop, dfar of kernels/contact_state.py)
against the NumPy references in tests/reference.py, on random tips around the top and on
hand-checked cases.

Random inputs are fresh every run: the seed is drawn per run (override with
APRICOT_TEST_SEED) and printed in every assertion message.
"""

from __future__ import annotations

import numpy as np

import reference as ref
from kernel_cases import (
  E1,
  HEIGHT,
  OBJECT_BODY,
  TIP_SITES,
  WIDTH,
  _arr,
  away_from_the_ends,
  launch_contact_state,
  msg,
  rng_for,
  tips_around_the_top,
  world_data,
)


def test_top_face_distance_matches_reference_on_random_tips():
  """dtop of every finger against the reference on random shapes (half of them with e2
  drawn from [0.1, 1]) and poses, with tips inside and outside the outline, above and below
  the top and beyond the ends; and never below the nearest-point distance to the face."""
  rng = rng_for("dtop_random")
  nw = 256
  a, eps, a64, e2, data = tips_around_the_top(rng, nw)
  got = launch_contact_state(data, a, eps, np.full(4, 0.008), np.zeros((nw, 12)), np.ones((nw, 4)),
                             _arr(np.zeros(nw, np.int32), int), 0)["dtop"]
  p = ref.to_object_frame(data["site_xpos"][:, TIP_SITES].astype(np.float64),
                          data["xpos"][:, None, OBJECT_BODY].astype(np.float64),
                          data["xmat"][:, None, OBJECT_BODY].astype(np.float64))
  want = ref.top_face_distance(p, a64[:, None], e2[:, None])
  clear = away_from_the_ends(p, a)
  assert (~clear).sum() < 0.02 * 4 * nw, msg(f"{(~clear).sum()} tips at an end of the outline")
  np.testing.assert_allclose(got[clear], want[clear], atol=3e-6, err_msg=msg("dtop vs reference"))

  inside = ref.top_outline_value(p[..., 0], p[..., 1], a64[:, None, 0], a64[:, None, 1], e2[:, None]) <= 1.0
  above = p[..., 2] > a64[:, None, 2]
  beyond = np.abs(p[..., 1]) > a64[:, None, 1]
  small = e2[:, None] < 0.3
  for name, sel in (("inside, above", inside & above), ("inside, below", inside & ~above),
                    ("outside, above", ~inside & above), ("outside, below", ~inside & ~above),
                    ("beyond an end", beyond), ("outside, e2 < 0.3", ~inside & small)):
    assert sel.sum() >= 20, msg("random tips did not cover", name, sel.sum())

  near = ref.top_face_nearest_distance(p.reshape(-1, 3), np.repeat(a64, 4, axis=0), np.repeat(e2, 4)).reshape(nw, 4)
  assert np.all(got[clear] >= near[clear] - 3e-6), msg("dtop below the nearest-point distance",
                                                       np.min(got[clear] - near[clear]))
  np.testing.assert_allclose(got[inside], np.abs(p[..., 2] - a64[:, None, 2])[inside], atol=3e-6,
                             err_msg=msg("over or under the face dtop is the height difference"))
  box_side = (e2[:, None] == np.float32(0.1)) & (np.abs(p[..., 1]) <= 0.8 * a64[:, None, 1])
  assert box_side.sum() >= 20, msg("random tips did not cover the box-like long sides", box_side.sum())
  np.testing.assert_allclose(got[box_side], near[box_side], atol=3e-6,
                             err_msg=msg("box-like outline beside its long faces: the nearest-point distance"))


def test_top_face_distance_hand_checked():
  """Identity object pose at the origin: object-frame tips are the given floats."""
  a1, a2, a3 = 0.0125, WIDTH / 2, HEIGHT / 2
  h, d = 0.007, 0.004
  x_e1 = a1 * 0.8  # e2 = 1 (an ellipse): at y = 0.6 a2 the outline is at x = 0.8 a1
  cases = [  # (name, e2, tip, dtop)
    ("over the centre at height h", 0.5, (0, 0, a3 + h), h),
    ("under the centre at depth h", 0.5, (0, 0, a3 - h), h),
    ("over the centre of a box-like top", 0.1, (0, 0, a3 + h), h),
    ("on the face", 0.5, (0.5 * a1, 0.3 * a2, a3), 0.0),
    ("beside a box-like shape at the top height (+x)", 0.1, (a1 + d, 0, a3), d),
    ("beside a box-like shape at the top height (-x)", 0.1, (-a1 - d, 0, a3), d),
    ("beside a box-like shape, off-centre", 0.1, (a1 + d, -0.5 * a2, a3), d),
    ("beside a box-like shape, above the top", 0.1, (-a1 - d, 0.5 * a2, a3 + h), np.hypot(d, h)),
    ("beside an ellipse", 1.0, (a1, 0.6 * a2, a3), a1 - x_e1),
    ("beside an ellipse, below the top", 1.0, (-a1, -0.6 * a2, a3 - h), np.hypot(a1 - x_e1, h)),
    ("beyond the end, on the axis", 0.1, (0, a2 + d, a3 + h), np.hypot(d, h)),
    ("beyond the end, off the axis", 0.5, (-d, -a2 - d, a3), np.hypot(d, d)),
  ]
  nw = len(cases)
  a = np.tile(np.array([a1, a2, a3], np.float32), (nw, 1))
  eps = np.array([[E1, c[1]] for c in cases], np.float32)
  tips = np.tile(np.array([[-0.02, 0.0, 0.04], [0.02, 0.03, 0.04], [0.02, 0.0, 0.04], [0.02, -0.03, 0.04]]),
                 (nw, 1, 1))
  tips[:, 2] = [c[2] for c in cases]
  data = world_data(np.random.default_rng(0), np.zeros((nw, 3)), np.tile(np.eye(3), (nw, 1, 1)), tips,
                    np.tile(np.eye(3), (nw, 4, 1, 1)))
  got = launch_contact_state(data, a, eps, np.full(4, 0.008), np.zeros((nw, 12)), np.ones((nw, 4)),
                             _arr(np.zeros(nw, np.int32), int), 0)["dtop"]
  for w, c in enumerate(cases):
    assert abs(got[w, 2] - c[3]) < 1e-6, msg(c[0], "dtop", got[w, 2], "want", c[3])
  want = ref.top_face_distance(data["site_xpos"][:, TIP_SITES[2]].astype(np.float64), a.astype(np.float64),
                               eps[:, 1].astype(np.float64))
  np.testing.assert_allclose(want, [c[3] for c in cases], atol=1e-6, err_msg=msg("the reference's own hand check"))


def test_far_edge_distance_matches_reference_on_random_tips():
  """dfar of every finger against the reference on random shapes (half with e2 in [0.1, 1])
  and poses, for both start sides, with tips on either side, above and below the top and
  beyond the ends; it is never below the distance to the far rim's nearest outline point."""
  rng = rng_for("dfar_random")
  nw = 256
  a, eps, a64, e2, data = tips_around_the_top(rng, nw)
  start_side = rng.choice([-1.0, 1.0], (nw, 4)).astype(np.float32)
  got = launch_contact_state(data, a, eps, np.full(4, 0.008), np.zeros((nw, 12)), start_side,
                             _arr(np.zeros(nw, np.int32), int), 0)["dfar"]
  p = ref.to_object_frame(data["site_xpos"][:, TIP_SITES].astype(np.float64),
                          data["xpos"][:, None, OBJECT_BODY].astype(np.float64),
                          data["xmat"][:, None, OBJECT_BODY].astype(np.float64))
  want = ref.far_edge_distance(p, a64[:, None], e2[:, None], start_side)
  clear = away_from_the_ends(p, a)
  np.testing.assert_allclose(got[clear], want[clear], atol=3e-6, err_msg=msg("dfar vs reference"))
  near_side = np.sign(p[..., 0]) == start_side
  beyond = np.abs(p[..., 1]) > a64[:, None, 1]
  for name, sel in (("on the start side", near_side), ("on the far side", ~near_side), ("beyond an end", beyond),
                    ("start side -1", start_side < 0), ("start side +1", start_side > 0)):
    assert sel.sum() >= 20, msg("random tips did not cover", name, sel.sum())
  # the far rim as a dense polyline of outline points on the far side: dfar uses the point at
  # the tip's own width, so it bounds the nearest rim distance from above
  u = np.linspace(0.0, 1.0, 4000)  # denser towards t = 0 and π/2, where small e2 turns the corners
  t = 0.5 * np.pi * np.unique(np.concatenate([u, u ** 8, 1.0 - u ** 8]))
  for w in rng.choice(nw, 32, replace=False):
    ox = a64[w, 0] * np.cos(t) ** e2[w]
    oy = a64[w, 1] * np.sin(t) ** e2[w]
    ends = [[0.0, a64[w, 1]], [0.0, -a64[w, 1]]]  # exact: cos(π/2)^e2 is not 0 in floats
    rim = np.concatenate([np.stack([ox, oy], 1), np.stack([ox, -oy], 1), ends])
    for f in np.flatnonzero(clear[w]):
      far_x = -start_side[w, f] * rim[:, 0]
      nearest = np.sqrt((p[w, f, 0] - far_x) ** 2 + (p[w, f, 1] - rim[:, 1]) ** 2
                        + (p[w, f, 2] - a64[w, 2]) ** 2).min()
      assert got[w, f] >= nearest - 1e-5, msg("dfar below the nearest far-rim distance", w, f, got[w, f], nearest)


def test_far_edge_distance_hand_checked_and_falls_along_a_crossing():
  """Identity pose, start side +1 (the crossing goes from +x to -x): hand-checked values, and
  dfar falls at every step up the near side to the top's height, across the top (at a
  clearance h) and down onto the far rim; rising by h to clear the rim costs only ~h²/(2·2a1)."""
  a1, a2, a3 = 0.0125, WIDTH / 2, HEIGHT / 2
  h, d = 0.007, 0.004
  x_e1 = a1 * 0.8  # e2 = 1: at y = 0.6 a2 the outline is at x = 0.8 a1
  cases = [  # (name, e2, tip, dfar)
    ("on the far rim of a box-like top", 0.1, (-a1, 0, a3), 0.0),
    ("over the centre at height h", 0.5, (0, 0, a3 + h), np.hypot(a1, h)),
    ("beside the near long face at the top height", 0.1, (a1 + d, 0, a3), 2 * a1 + d),
    ("below the top beside the near face", 0.1, (a1 + d, 0.5 * a2, a3 - h), np.hypot(2 * a1 + d, h)),
    ("down the far side", 0.1, (-a1 - d, 0, a3 - h), np.hypot(d, h)),
    ("beside an ellipse on the far side", 1.0, (-a1, 0.6 * a2, a3), a1 - x_e1),
    ("over an ellipse, near side", 1.0, (x_e1, -0.6 * a2, a3 + h), np.hypot(2 * x_e1, h)),
    ("beyond the end, on the axis", 0.5, (0, a2 + d, a3 + h), np.hypot(d, h)),
  ]
  path = [(a1 + d, 0.0, z) for z in np.linspace(a3 - 0.02, a3, 6)]  # up the near side
  path += [(a1 + d, 0.0, a3 + h)]  # clearing the rim
  path += [(x, 0.0, a3 + h) for x in np.linspace(a1, -a1, 7)]  # across the top
  path += [(-a1, 0.0, z) for z in np.linspace(a3 + 0.6 * h, a3, 4)]  # down onto the far rim
  tips_f = [c[2] for c in cases] + path
  nw = len(tips_f)
  a = np.tile(np.array([a1, a2, a3], np.float32), (nw, 1))
  eps = np.array([[E1, c[1]] for c in cases] + [[E1, 0.1]] * len(path), np.float32)
  tips = np.tile(np.array([[-0.02, 0.0, 0.04], [0.02, 0.03, 0.04], [0.02, 0.0, 0.04], [0.02, -0.03, 0.04]]),
                 (nw, 1, 1))
  tips[:, 3] = tips_f
  data = world_data(np.random.default_rng(0), np.zeros((nw, 3)), np.tile(np.eye(3), (nw, 1, 1)), tips,
                    np.tile(np.eye(3), (nw, 4, 1, 1)))
  got = launch_contact_state(data, a, eps, np.full(4, 0.008), np.zeros((nw, 12)), np.ones((nw, 4)),
                             _arr(np.zeros(nw, np.int32), int), 3)["dfar"][:, 3]
  for w, c in enumerate(cases):
    assert abs(got[w] - c[3]) < 1e-6, msg(c[0], "dfar", got[w], "want", c[3])
  along = got[len(cases):]
  up, across = along[:6], along[6:14]
  assert np.all(np.diff(up) < 0) and np.all(np.diff(along[6:]) < 0), msg("dfar must fall along the crossing", along)
  bump = across[0] - up[-1]
  assert 0 < bump < h * h / (2 * (2 * a1 + d)) + 1e-6, msg("rising to clear the rim", bump)
  assert along[-1] < 1e-6, msg("dfar on the far rim", along[-1])
  want = ref.far_edge_distance(np.array(tips_f), a.astype(np.float64), eps[:, 1].astype(np.float64), np.ones(nw))
  np.testing.assert_allclose(want[: len(cases)], [c[3] for c in cases], atol=1e-6,
                             err_msg=msg("the reference's own hand check"))
