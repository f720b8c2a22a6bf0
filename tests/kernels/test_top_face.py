"""The contact-state's distances to the top (dtop, the distance to the top face, and dplane,
from the plane of the upper surface to the tip's surface, of kernels/contact_state.py) against
the NumPy references in tests/reference.py, on random tips around the top and on hand-checked
cases.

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
  reference_state,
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


def test_plane_distance_matches_reference_on_random_tips():
  """dplane of every finger (each with its own tip radius) against the reference on random
  shapes and poses, with tips above and below the top and their spheres cutting its plane:
  max(|dz| - r_f, 0), the same whether or not the tip is over the face."""
  rng = rng_for("dplane_random")
  nw = 256
  a, eps, a64, e2, data = tips_around_the_top(rng, nw)
  radius = rng.uniform(0.006, 0.012, 4)
  got = launch_contact_state(data, a, eps, radius, np.zeros((nw, 12)), np.ones((nw, 4)),
                             _arr(np.zeros(nw, np.int32), int), 0)
  r = reference_state(data, a, eps, radius, np.zeros((nw, 12), np.int32), np.ones((nw, 4)), np.zeros(nw, np.int32), 0,
                      sdf=np.zeros((nw, 4)))  # only dplane is compared: no need for the (slow) distances
  np.testing.assert_allclose(got["dplane"], r["dplane"], atol=2e-6, err_msg=msg("dplane vs reference"))
  radius32 = np.float32(radius).astype(np.float64)
  np.testing.assert_allclose(got["dplane"], np.maximum(np.abs(got["dz"]) - radius32[None, :], 0.0), atol=1e-7,
                             err_msg=msg("dplane from the kernel's own dz"))
  dz = r["dz"]
  cut = np.abs(dz) < radius[None, :] - 1e-6
  assert np.all(got["dplane"][cut] == 0.0), msg("a tip sphere cutting the plane has dplane == 0 exactly")
  inside = ref.top_outline_value(r["p_obj"][..., 0], r["p_obj"][..., 1], a64[:, None, 0], a64[:, None, 1],
                                 e2[:, None]) <= 1.0
  for name, sel in (("cutting the plane", cut), ("above, clear of the plane", dz < -radius[None, :] - 1e-6),
                    ("below, clear of the plane", dz > radius[None, :] + 1e-6), ("outside the outline, above",
                                                                                   ~inside & (dz < -0.015))):
    assert sel.sum() >= 20, msg("random tips did not cover", name, sel.sum())
  assert np.all(got["dplane"][~inside & (dz < -0.015)] > 0.0), msg("beside the object, high above the top")


def test_plane_distance_hand_checked():
  """Identity object pose at the origin: object-frame tips are the given floats (r = 8 mm)."""
  a1, a2, a3 = 0.0125, WIDTH / 2, HEIGHT / 2
  r = 0.008
  cases = [  # (name, tip, dplane)
    ("above the centre, clear of the plane", (0, 0, a3 + 0.02), 0.012),
    ("below the top, clear of the plane", (a1 + r, 0, a3 - 0.02), 0.012),
    ("resting on the face (sphere touching the plane)", (0.5 * a1, 0.3 * a2, a3 + r), 0.0),
    ("centre on the plane", (0, 0, a3), 0.0),
    ("sphere cutting the plane from above", (0, 0, a3 + 0.5 * r), 0.0),
    ("sphere cutting the plane from below", (-a1 - r, 0, a3 - 0.5 * r), 0.0),
    ("beside the object, below the top", (-a1 - 0.03, 0.5 * a2, a3 - 0.015), 0.007),
    ("beyond the end, above the top", (0, a2 + 0.02, a3 + 0.01), 0.002),
  ]
  nw = len(cases)
  a = np.tile(np.array([a1, a2, a3], np.float32), (nw, 1))
  eps = np.tile(np.array([E1, 0.5], np.float32), (nw, 1))
  tips = np.tile(np.array([[-0.02, 0.0, 0.04], [0.02, 0.03, 0.04], [0.02, 0.0, 0.04], [0.02, -0.03, 0.04]]),
                 (nw, 1, 1))
  tips[:, 1] = [c[1] for c in cases]
  data = world_data(np.random.default_rng(0), np.zeros((nw, 3)), np.tile(np.eye(3), (nw, 1, 1)), tips,
                    np.tile(np.eye(3), (nw, 4, 1, 1)))
  radius = np.array([0.011, r, 0.009, 0.0075])
  got = launch_contact_state(data, a, eps, radius, np.zeros((nw, 12)), np.ones((nw, 4)),
                             _arr(np.zeros(nw, np.int32), int), 0)["dplane"]
  for w, c in enumerate(cases):
    assert abs(got[w, 1] - c[2]) < 1e-6, msg(c[0], "dplane", got[w, 1], "want", c[2])
  # the other fingers 10 mm below the top: each finger's own radius (T 11 mm: cutting the plane)
  np.testing.assert_allclose(got[:, [0, 2, 3]], np.tile([0.0, 0.001, 0.0025], (nw, 1)), atol=1e-6,
                             err_msg=msg("dplane with each finger's own radius"))
  want = reference_state(data, a, eps, radius, np.zeros((nw, 12), np.int32), np.ones((nw, 4)), np.zeros(nw, np.int32),
                         0, sdf=np.zeros((nw, 4)))["dplane"][:, 1]
  np.testing.assert_allclose(want, [c[2] for c in cases], atol=1e-6, err_msg=msg("the reference's own hand check"))
