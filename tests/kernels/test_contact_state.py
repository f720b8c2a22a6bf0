"""kernels/contact_state.py against the NumPy references in tests/reference.py: contact
flags, start records, the contact-state on random worlds, stage boundaries, pointing angles,
the clockwise order and scripted trajectories (the top-face and plane distances are in
test_top_face.py, hand-built crossing stages and desired states in test_crossing_stage.py).

Random inputs are fresh every run: the seed is drawn per run (override with
APRICOT_TEST_SEED) and printed in every assertion message.
"""

from __future__ import annotations

import numpy as np
import warp as wp

import reference as ref
from apricot.kernels import contact_state as cs
from apricot.kernels.superquadric import sq_signed_distance
from kernel_cases import (
  DEVICE,
  E1,
  HEIGHT,
  OBJECT_BODY,
  TIP_SITES,
  WIDTH,
  Script,
  _arr,
  away_from_the_ends,
  frames_with_angle,
  grasp_layout,
  launch_contact_state,
  launch_record_start,
  msg,
  random_poses,
  random_shapes,
  random_state_inputs,
  reference_state,
  rng_for,
  world_data,
)


# ----------------------------------------------------------------------------- contact flags

def _flags(nacon, geoms, worldid, dist, geom_link, object_geom, touch_dist, nworld):
  out = wp.zeros((nworld, 12), dtype=int, device=DEVICE)
  cs.contact_flags(geom_link=_arr(np.asarray(geom_link, np.int32), int), object_geom=int(object_geom),
                   touch_dist=float(touch_dist), nacon=_arr(np.array([nacon], np.int32), int),
                   contact_geom=_arr(np.asarray(geoms, np.int32), wp.vec2i),
                   contact_worldid=_arr(np.asarray(worldid, np.int32), int),
                   contact_dist=_arr(np.asarray(dist, np.float32), float), link_contact=out, device=DEVICE)
  return out.numpy()


def test_contact_flags_hand_built_buffer():
  # geoms: 0 floor, 1 palm (no link), 2 object, 3..14 links in a shuffled order.
  link_of_geom = np.array([-1, -1, -1, 7, 0, 11, 3, 9, 1, 5, 10, 2, 8, 4, 6], np.int32)
  geom_of_link = {int(l): g for g, l in enumerate(link_of_geom) if l >= 0}
  obj = 2
  rows = [  # (geom0, geom1, world, dist)
    (obj, geom_of_link[4], 0, -0.001),          # counts
    (geom_of_link[11], obj, 1, 0.002),          # reversed order, dist == touch_dist: counts
    (obj, geom_of_link[7], 1, 0.0021),          # too far
    (geom_of_link[2], geom_of_link[3], 0, -0.01),  # tip-tip, not the object
    (obj, 1, 2, -0.003),                        # object-palm: no link
    (0, obj, 2, -0.003),                        # object-floor
    (obj, -1, 2, -0.003),                       # flex (geom -1)
    (obj, geom_of_link[0], 2, np.nan),          # NaN dist never counts
    (geom_of_link[6], obj, 2, -0.0005),         # counts
    (obj, geom_of_link[9], 0, -0.01),           # beyond nacon: stale
    (obj, geom_of_link[5], 1, -0.01),           # beyond nacon: stale
  ]
  nacon = 9
  geoms = [(r[0], r[1]) for r in rows]
  worlds = [r[2] for r in rows]
  dist = [r[3] for r in rows]
  got = _flags(nacon, geoms, worlds, dist, link_of_geom, obj, 0.002, nworld=3)
  want = np.zeros((3, 12), np.int32)
  want[0, 4] = want[1, 11] = want[2, 6] = 1
  np.testing.assert_array_equal(got, want, err_msg=msg("hand-built contact buffer"))
  np.testing.assert_array_equal(
    ref.contact_flags(nacon, np.array(geoms), worlds, np.array(dist), link_of_geom, obj, 0.002, 3), want,
    err_msg=msg("reference on the hand-built buffer"))


def random_contact_buffer(rng, nworld, naconmax, ngeom=20, obj=5):
  """(geom_link, link_geoms, nacon, g0, g1, worlds): a contact buffer of random geom pairs, 70 % of them
  with the object (geom obj), 12 of the geoms finger links, in every world but the last."""
  geom_link = np.full(ngeom, -1, np.int32)
  link_geoms = rng.permutation(np.arange(6, ngeom))[:12]
  geom_link[link_geoms] = np.arange(12)
  nacon = int(rng.integers(100, naconmax - 20))
  g0, g1 = rng.integers(-1, ngeom, naconmax), rng.integers(-1, ngeom, naconmax)
  with_obj = rng.random(naconmax) < 0.7
  g0 = np.where(with_obj & (rng.random(naconmax) < 0.5), obj, g0)
  g1 = np.where(with_obj & (g0 != obj), obj, g1)
  return geom_link, link_geoms, nacon, g0, g1, rng.integers(0, nworld - 1, naconmax)


def test_contact_flags_random_buffer():
  rng = rng_for("flags")
  nworld, naconmax, obj = 64, 600, 5
  for trial in range(3):
    geom_link, link_geoms, nacon, g0, g1, worlds = random_contact_buffer(rng, nworld, naconmax, obj=obj)
    dist = rng.uniform(-0.01, 0.006, naconmax).astype(np.float32)
    # Stale slots past nacon that would mark links of the last world, which no live
    # contact touches: they must not show up.
    stale = np.arange(nacon, nacon + 10)
    g0[stale], g1[stale], worlds[stale], dist[stale] = obj, link_geoms[rng.integers(0, 12, 10)], nworld - 1, -0.001
    geoms = np.stack([g0, g1], 1)
    got = _flags(nacon, geoms, worlds, dist, geom_link, obj, 0.002, nworld)
    want = ref.contact_flags(nacon, geoms, worlds, dist.astype(np.float64), geom_link, obj,
                             float(np.float32(0.002)), nworld)
    np.testing.assert_array_equal(got, want, err_msg=msg(f"random contact buffer, trial {trial}, nacon={nacon}"))
    assert want.sum() > 10 and not want[-1].any(), \
      msg("random buffer: too few live contacts, or a live one in the last world")


def test_finger_forces_random_buffer():
  """Each finger's summed normal force (the wrench's first component) over its links' live object
  contacts; stale slots, contacts between other geoms and the wrench's other components count not."""
  rng = rng_for("finger_forces")
  nworld, naconmax, obj = 48, 500, 5
  for trial in range(3):
    geom_link, link_geoms, nacon, g0, g1, worlds = random_contact_buffer(rng, nworld, naconmax, obj=obj)
    wrench = rng.uniform(-5.0, 20.0, (naconmax, 6)).astype(np.float32)
    stale = np.arange(nacon, nacon + 10)  # would load the last world, which no live contact touches
    g0[stale], g1[stale], worlds[stale] = obj, link_geoms[rng.integers(0, 12, 10)], nworld - 1
    geoms = np.stack([g0, g1], 1)
    out = wp.zeros((nworld, 4), dtype=float, device=DEVICE)
    cs.finger_forces(geom_link=_arr(geom_link, int), object_geom=obj, nacon=_arr(np.array([nacon], np.int32), int),
                     contact_geom=_arr(geoms.astype(np.int32), wp.vec2i),
                     contact_worldid=_arr(worlds.astype(np.int32), int),
                     contact_wrench=_arr(wrench, wp.spatial_vector), finger_force=out, device=DEVICE)
    want = ref.finger_forces(nacon, geoms, worlds, wrench[:, 0].astype(np.float64), geom_link, obj, nworld)
    np.testing.assert_allclose(out.numpy(), want, rtol=1e-5, atol=1e-4, err_msg=msg(f"trial {trial}, nacon={nacon}"))
    assert np.count_nonzero(want) > 20 and not want[-1].any(), msg("too few loaded fingers, or the last world loaded")


# ----------------------------------------------------------------------------- record start

def test_record_start_masked():
  rng = rng_for("record")
  nw, rows = 50, 20
  a, eps = random_shapes(rng, nw)
  pos, mat = random_poses(rng, nw)
  tips = rng.uniform(-0.06, 0.06, (nw, 4, 3))
  data = world_data(rng, pos, mat, tips, ref.random_rotations(rng, nw * 4).reshape(nw, 4, 3, 3))
  mask = (rng.random(nw) < 0.5).astype(np.int32)
  mask[0], mask[1] = 1, 0
  prev = (np.full((nw, 4), 7.0), rng.normal(size=(nw, 3)), rng.normal(size=(nw, 3, 3)), rng.integers(0, 3, nw))
  src = rng.integers(0, rows, nw)
  crossing = rng.random(rows) < 0.5  # bank rows part-way through a crossing carry their start side and stage
  bank_side = np.where(crossing[:, None], rng.choice([-1.0, 1.0], (rows, 4)), 0.0)
  bank_stage = np.where(crossing, rng.integers(1, 3, rows), 0)
  got = launch_record_start(data, mask * rng.integers(1, 5, nw), *prev, src, bank_side, bank_stage)
  want = ref.record_start(OBJECT_BODY, TIP_SITES, *(data[k].astype(np.float64) for k in ("xpos", "xmat", "site_xpos")),
                          mask, src, bank_side, bank_stage, *prev)
  for name, g, w in zip(("start_side", "init_pos", "init_xmat", "stage"), got, want):
    np.testing.assert_allclose(g, w, atol=1e-6, err_msg=msg(name))
  m, fresh = mask.astype(bool), ~crossing[src]
  expect_side = np.sign(tips[..., 0])
  np.testing.assert_array_equal(got[0][m & fresh], expect_side[m & fresh],
                                err_msg=msg("start side = sign of the tip's depth x"))
  np.testing.assert_array_equal(got[0][m & ~fresh], bank_side[src][m & ~fresh], err_msg=msg("stored start side"))
  assert np.all(got[3][m] == bank_stage[src][m]) and np.all(got[0][~m] == 7.0), msg("mask not respected")
  assert (m & fresh).any() and (m & ~fresh).any()


def test_contact_state_matches_reference_on_random_worlds():
  rng = rng_for("random_state")
  nw = 256
  data, a, eps, tip_radius, links, start_side, stage0 = random_state_inputs(rng, nw)
  seen_stage = np.zeros(4, int)
  seen_step = {"0->1": 0, "1->2": 0, "stay0": 0, "stay1": 0}
  # the stage now against the highest one reached: back at 0 after having crossed, over the top
  # again after having been down the far side; desired lost on the height alone
  seen_now = {"reached >= 1, now 0": 0, "reached 2, now 1": 0, "surface above the top": 0}
  ambiguous = 0
  r = None
  clear_end = None
  for f in range(4):
    stage = _arr(stage0, int)
    got = launch_contact_state(data, a, eps, tip_radius, links, start_side, stage, f)
    r = reference_state(data, a, eps, tip_radius, links, start_side, stage0, f, sdf=None if r is None else r["sdf"])
    tag = f"crossing finger {f}"
    clear_end = away_from_the_ends(r["p_obj"], a)
    np.testing.assert_allclose(got["dz"], r["dz"], atol=2e-6, err_msg=msg(tag, "dz"))
    np.testing.assert_allclose(got["dtop"][clear_end], r["dtop"][clear_end], atol=3e-6, err_msg=msg(tag, "dtop"))
    np.testing.assert_allclose(got["dplane"], r["dplane"], atol=2e-6, err_msg=msg(tag, "dplane"))
    np.testing.assert_allclose(got["theta"], r["theta"], atol=2e-5, err_msg=msg(tag, "theta"))
    np.testing.assert_allclose(got["dx"], r["dx"], atol=1e-3, err_msg=msg(tag, "dx vs reference distance (1 mm)"))
    np.testing.assert_array_equal(got["touch"], r["touch"], err_msg=msg(tag, "touch"))
    np.testing.assert_array_equal(got["all_touch"], r["all_touch"], err_msg=msg(tag, "all_touch"))
    clear_x = np.abs(r["p_obj"][..., 0]) > 1e-6
    np.testing.assert_array_equal(got["side"][clear_x], r["side"][clear_x], err_msg=msg(tag, "side"))

    # Discrete outputs only where no input sits within rounding of a decision boundary.
    p_f = r["p_obj"][:, f]
    clear = ((r["order_margin"] > 1e-4) & (np.abs(p_f[:, 0]) > 1e-6) & (np.abs(r["dz"][:, f]) > 1e-6)
             & (np.abs(r["dz"][:, f] - tip_radius[f]) > 1e-6) & (np.abs(r["outline_F"] - 1.0) > 1e-4))
    ambiguous += int((~clear).sum())
    for k in ("order_ok", "desired", "stage", "stage_out"):
      np.testing.assert_array_equal(got[k][clear], r[k][clear], err_msg=msg(tag, k))
    assert np.all(got["stage"] <= 2) and np.all(got["stage"] >= stage0), \
      msg(tag, "stored progress left 0..2 or went back")
    seen_stage += np.bincount(got["stage_out"][clear], minlength=4)
    now = got["stage_out"][clear]
    seen_now["reached >= 1, now 0"] += int(np.sum((got["stage"][clear] >= 1) & (now == 0)))
    seen_now["reached 2, now 1"] += int(np.sum((got["stage"][clear] == 2) & (now == 1)))
    lifted = (r["dz"][:, f] > 0) & (r["dz"][:, f] < tip_radius[f]) & (r["all_touch"] == 1) & (r["order_ok"] == 1)
    seen_now["surface above the top"] += int(np.sum(lifted[clear] & (now == 2)))
    seen_step["0->1"] += int(np.sum((stage0 == 0) & (got["stage"] == 1)))
    seen_step["1->2"] += int(np.sum((stage0 == 1) & (got["stage"] == 2)))
    seen_step["stay0"] += int(np.sum((stage0 == 0) & (got["stage"] == 0)))
    seen_step["stay1"] += int(np.sum((stage0 == 1) & (got["stage"] == 1)))
  assert ambiguous < 0.05 * 4 * nw, msg(f"{ambiguous} worlds too close to a boundary to compare")
  assert np.all(seen_stage >= 3), msg("random worlds did not cover every reported stage:", seen_stage)
  assert min(seen_step.values()) >= 3, msg("random worlds did not cover the transitions:", seen_step)
  assert min(seen_now.values()) >= 3, msg("random worlds did not cover the stage-now cases:", seen_now)
  assert 0 < np.sum(r["order_ok"]) < nw, msg("order_ok constant over the random worlds")


@wp.kernel
def _sdf_kernel(p: wp.array(dtype=wp.vec3), a: wp.array(dtype=wp.vec3), e: wp.array(dtype=wp.vec2),
                out: wp.array(dtype=float)):
  i = wp.tid()
  out[i] = sq_signed_distance(p[i], a[i], e[i][0], e[i][1])


def test_dx_is_sdf_of_the_object_frame_tip_minus_radius():
  """Tight wiring check: dx == SDF(tip in object frame) - tip_radius[f] for the right
  finger's radius, the right site and the right body (the SDF's own accuracy is
  checked against the reference in the random test)."""
  rng = rng_for("wiring")
  nw = 128
  data, a, eps, tip_radius, links, start_side, stage0 = random_state_inputs(rng, nw)
  got = launch_contact_state(data, a, eps, tip_radius, links, start_side, _arr(stage0, int), 0)
  p = ref.to_object_frame(data["site_xpos"][:, TIP_SITES].astype(np.float64),
                          data["xpos"][:, None, OBJECT_BODY].astype(np.float64),
                          data["xmat"][:, None, OBJECT_BODY].astype(np.float64))
  sdf = wp.zeros(nw * 4, dtype=float, device=DEVICE)
  wp.launch(_sdf_kernel, dim=nw * 4,
            inputs=[_arr(p.reshape(-1, 3).astype(np.float32), wp.vec3), _arr(np.repeat(a, 4, axis=0), wp.vec3),
                    _arr(np.repeat(eps, 4, axis=0), wp.vec2)],
            outputs=[sdf], device=DEVICE)
  want = sdf.numpy().reshape(nw, 4) - tip_radius[None, :]
  np.testing.assert_allclose(got["dx"], want, atol=2e-5, err_msg=msg("dx wiring"))


# ----------------------------------------------------------------------------- boundaries

def test_stage_boundaries_exact():
  """Identity object pose at the origin, so object-frame coordinates are exact floats. Each
  case: the stored (highest) stage before the step, the one after it and the stage now."""
  cases = []  # (name, tip, start side of F, stage before, stage reached, stage now, e2)

  def add(name, xyz, start, stage, reached, now, e2=0.5):
    cases.append((name, xyz, start, stage, reached, now, e2))

  a1, a2, a3 = np.float32(0.0125), np.float32(WIDTH / 2), np.float32(HEIGHT / 2)
  up, down = np.float32(0.005), np.float32(0.01)
  half = np.float32(0.5)
  add("dz == 0 over the top: not above", (half * a1, 0, a3), 1, 0, 0, 0)
  add("just above, inside", (half * a1, 0, a3 + up), 1, 0, 1, 1)
  add("dz == 0 on the far side: not below", (-a1 - down, 0, a3), 1, 1, 1, 0)
  add("just below on the far side", (-a1 - down, 0, a3 - down), 1, 1, 2, 2)
  add("on the outline at y = a2", (0, a2, a3 + up), 1, 0, 1, 1)
  add("on the outline at x = a1", (a1, 0, a3 + up), 1, 0, 1, 1)
  add("just outside at y", (0, a2 * np.float32(1.0001), a3 + up), 1, 0, 0, 0)
  add("just outside at x", (a1 * np.float32(1.0001), 0, a3 + up), 1, 0, 0, 0)
  add("e2=0.1 corner inside", (np.float32(0.96) * a1, np.float32(0.96) * a2, a3 + up), 1, 0, 1, 1, 0.1)
  add("e2=0.1 corner outside", (np.float32(0.98) * a1, np.float32(0.98) * a2, a3 + up), 1, 0, 0, 0, 0.1)
  add("e2=1 diagonal inside", (np.float32(0.7) * a1, np.float32(0.7) * a2, a3 + up), 1, 0, 1, 1, 1.0)
  add("e2=1 diagonal outside", (np.float32(0.71) * a1, np.float32(0.71) * a2, a3 + up), 1, 0, 0, 0, 1.0)
  add("centre of the top", (0, 0, a3 + up), 1, 0, 1, 1)
  add("x == 0 counts as +1: opposite of start -1", (0, a2 + down, a3 - down), -1, 1, 2, 2)
  add("x == 0 counts as +1: same side as start +1", (0, a2 + down, a3 - down), 1, 1, 1, 0)
  add("0 -> 2 in one step is not allowed", (-a1 - down, 0, a3 - down), 1, 0, 0, 0)
  add("reached 2, now above the top beside it: 0", (a1 + down, 0, a3 + up), 1, 2, 2, 0)
  add("reached 2, back over the top: 1", (half * a1, 0, a3 + up), 1, 2, 2, 1)
  add("reached 2, down the far side again: 2", (-a1 - down, 0, a3 - down), 1, 2, 2, 2)
  add("reached 2, dz == 0 on the far side: 0", (-a1 - down, 0, a3), 1, 2, 2, 0)
  add("reached 1, back on the start side: 0", (a1 + down, 0, a3 - down), 1, 1, 1, 0)
  add("reached 1, over the top again: 1", (-half * a1, 0, a3 + up), 1, 1, 1, 1)
  nw = len(cases)
  f = 3
  a = np.tile(np.array([a1, a2, a3], np.float32), (nw, 1))
  eps = np.array([[E1, c[6]] for c in cases], np.float32)
  tips = np.tile(np.array([[-0.02, 0.0, 0.04], [0.02, 0.03, 0.04], [0.02, 0.0, 0.04], [0.02, -0.03, 0.04]],
                          np.float32), (nw, 1, 1))
  tips[:, f] = np.array([c[1] for c in cases], np.float32)
  down_frames = np.tile(np.diag([1.0, -1.0, -1.0]), (nw, 4, 1, 1))  # z axis = -z: pointing straight down
  data = world_data(np.random.default_rng(0), np.zeros((nw, 3)), np.tile(np.eye(3), (nw, 1, 1)), tips, down_frames)
  np.testing.assert_array_equal(data["site_xpos"][:, TIP_SITES[f]], tips[:, f])
  start_side = np.ones((nw, 4), np.float32)
  start_side[:, f] = [c[2] for c in cases]
  stage0 = np.array([c[3] for c in cases], np.int32)
  got = launch_contact_state(data, a, eps, np.full(4, 0.008), np.zeros((nw, 12)), start_side, _arr(stage0, int), f)
  for w, c in enumerate(cases):
    assert got["stage"][w] == c[4] and got["stage_out"][w] == c[5], \
      msg(c[0], "got stage reached", got["stage"][w], "stage now", got["stage_out"][w])
  assert got["dz"][0, f] == 0.0 and got["dz"][2, f] == 0.0, msg("dz must be exactly 0 at z == a3")
  x0 = [w for w, c in enumerate(cases) if c[1][0] == 0]
  assert np.all(got["side"][x0, f] == 1.0), msg("side at x == 0")
  np.testing.assert_array_equal(got["theta"], 0.0, err_msg=msg("pointing straight down has theta == 0 exactly"))
  r = reference_state(data, a, eps, np.full(4, 0.008), np.zeros((nw, 12), np.int32), start_side, stage0, f,
                      sdf=np.zeros((nw, 4)))
  np.testing.assert_array_equal(r["stage"], [c[4] for c in cases], err_msg=msg("reference: stage reached"))
  np.testing.assert_array_equal(r["stage_out"], [c[5] for c in cases], err_msg=msg("reference: stage now"))


def test_pointing_angle_extremes():
  rng = rng_for("theta")
  nw = 6
  a, eps = random_shapes(rng, nw)
  pos, mat = random_poses(rng, nw)
  theta = np.array([0.0, np.pi / 2, np.pi, 1e-3, np.pi - 1e-3, 0.7])
  rot = frames_with_angle(rng, np.repeat(theta[:, None], 4, axis=1))
  data = world_data(rng, pos, mat, grasp_layout(a, np.full(4, 0.008)), rot)
  got = launch_contact_state(data, a, eps, np.full(4, 0.008), np.zeros((nw, 12)), np.ones((nw, 4)),
                             _arr(np.zeros(nw, np.int32), int), 0)
  np.testing.assert_allclose(got["theta"], np.repeat(theta[:, None], 4, axis=1), atol=1e-5, err_msg=msg("theta"))


# ----------------------------------------------------------------------------- clockwise order

def test_clockwise_order():
  rng = rng_for("order")
  layouts = {}
  base = np.array([[-1, 0], [1, 0.03], [1, 0], [1, -0.03]])  # before A: T on -x, I, M, R on +x
  layouts["grasp before A"] = (base, 1)
  after_a = base.copy(); after_a[3, 0] = -1
  layouts["after A (R crossed)"] = (after_a, 1)
  swapped = base[[0, 2, 1, 3]]
  layouts["I and M swapped"] = (swapped, 0)
  mirrored = base * [1, -1]
  layouts["mirror image (counterclockwise)"] = (mirrored, 0)
  wrong_cross = base.copy(); wrong_cross[3] = [-1, 0.03]
  layouts["R crossed to the wrong end"] = (wrong_cross, 0)
  t_and_r = base[[3, 1, 2, 0]]
  layouts["T and R swapped"] = (t_and_r, 0)
  names = list(layouts)
  reps = 8  # each layout under several random object poses and shapes
  nw = len(names) * reps
  a, eps = random_shapes(rng, nw)
  pos, mat = random_poses(rng, nw)
  tips = np.zeros((nw, 4, 3))
  for i, name in enumerate(names):
    xy, _ = layouts[name]
    for k in range(reps):
      w = i * reps + k
      tips[w, :, 0] = xy[:, 0] * (a[w, 0] + 0.008)
      tips[w, :, 1] = xy[:, 1]
      tips[w, :, 2] = a[w, 2] - rng.uniform(0.01, 0.03, 4)  # tips wholly below the top (r = 8 mm)
  data = world_data(rng, pos, mat, tips, frames_with_angle(rng, np.full((nw, 4), 0.1)))
  start_side = np.where(np.repeat(base[None, :, 0], nw, 0) > 0, 1.0, -1.0)
  got = launch_contact_state(data, a, eps, np.full(4, 0.008), np.ones((nw, 12)), start_side,
                             _arr(np.full(nw, 2, np.int32), int), 3)
  for i, name in enumerate(names):
    want = layouts[name][1]
    sl = slice(i * reps, (i + 1) * reps)
    assert np.all(got["order_ok"][sl] == want), msg(name, got["order_ok"][sl])
    assert np.all(ref.order_ok(tips[sl]) == want), msg("reference:", name)
  # desired needs the order: R crossed and everyone touching is desired only for the right order
  assert np.all(got["desired"][names.index("after A (R crossed)") * reps:][:reps] == 1), msg("desired after A")
  assert np.all(got["stage_out"][names.index("after A (R crossed)") * reps:][:reps] == 3), msg("stage 3 after A")
  w_wrong = names.index("R crossed to the wrong end") * reps
  assert np.all(got["desired"][w_wrong:w_wrong + reps] == 0), msg("desired with the wrong order")
  assert np.all(got["stage_out"][w_wrong:w_wrong + reps] == 2), msg("stage 2 (not 3) with the wrong order")


def test_clockwise_order_rejects_tips_on_one_ray():
  """All four tips on one ray from the axis (exactly, thanks to power-of-two scales and an
  identity pose): the gaps sum to 0, not 2π, so the order is not the clockwise one."""
  nw = 1
  a = np.array([[0.0125, WIDTH / 2, HEIGHT / 2]], np.float32)
  eps = np.array([[E1, 0.5]], np.float32)
  tips = np.array([[[0.005 * 2**k, 0.0025 * 2**k, 0.03] for k in range(4)]], np.float32)
  frames = np.tile(np.eye(3), (1, 4, 1, 1))
  data = world_data(np.random.default_rng(0), np.zeros((nw, 3)), np.eye(3)[None], tips, frames)
  got = launch_contact_state(data, a, eps, np.full(4, 0.008), np.ones((nw, 12)), np.ones((nw, 4)),
                             _arr(np.zeros(nw, np.int32), int), 0)
  assert got["order_ok"][0] == 0 and ref.order_ok(tips)[0] == 0, msg("tips on one ray")


# ----------------------------------------------------------------------------- trajectories

def test_going_around_the_end_never_reaches_stage_2():
  """R goes around the end of the object (below and above the top's height, never over the
  face) and comes down on the far side in the desired contact-state: still stage 0."""
  rng = rng_for("around")
  f = 3  # the ring finger, starting on +x at y = -0.03
  nw = 8
  s = Script(rng, nw, f)
  a = s.a.astype(np.float64)
  g = a[:, 0] + s.tip_radius[f]
  tips = grasp_layout(s.a, s.tip_radius)
  tips[:, f, 0] = g  # start on +x
  s.start(tips, 0.1)
  assert np.all(s.start_side[:, f] == 1), msg("start side")
  beyond = -(a[:, 1] + 0.02)
  for z_name, z in (("below the top", a[:, 2] - 0.015), ("above the top", a[:, 2] + 0.01)):
    path = [(g + 0.004, -0.03), (g + 0.004, beyond), (0.0 * g, beyond), (-g - 0.004, beyond), (-g - 0.004, -0.03)]
    for x, y in path:
      tips[:, f] = np.stack([x, np.broadcast_to(y, nw), z], 1)
      _, _, got = s.step(tips, 0.1, [1, 1, 1, 0])
      assert np.all(got["stage_out"] == 0) and np.all(got["stage"] == 0), msg(z_name, got["stage_out"])
    # now come down on the far side, next to the face: still not crossed
    tips[:, f] = np.stack([-g, np.full(nw, -0.03), a[:, 2] - 0.015], 1)
    d, links, got = s.step(tips, 0.1, [1, 1, 1, 1], f_links=(0, 0, 1))
    assert np.all(got["side"][:, f] == -1) and np.all(got["dz"][:, f] > s.tip_radius[f]), \
      msg("the tip is wholly down on the far side")
    assert np.all(got["desired"] == 1), msg("the contact-state itself is the desired one")
    assert np.all(got["stage_out"] == 0) and np.all(got["stage"] == 0), msg("went around the end", z_name,
                                                                             got["stage_out"])
    r = reference_state(d, s.a, s.eps, s.tip_radius, links, s.start_side, np.zeros(nw, np.int32), f,
                        sdf=np.zeros((nw, 4)))
    assert np.all(r["desired"] == 1) and np.all(r["stage_out"] == 0), msg("reference", z_name, r["stage_out"])
    tips[:, f] = np.stack([g, np.full(nw, -0.03), a[:, 2] - 0.015], 1)
    s.step(tips, 0.1, [1, 1, 1, 1])


def test_stage_3_is_not_sticky():
  """Stage 3 only while in the desired contact-state: losing any contact drops it to 2. And
  every stage is the one of now: back over the top is 1, back on the start side 0, down the
  far side again 2 or 3, while the stage reached stays 2."""
  rng = rng_for("sticky")
  f = 3
  nw = 8
  s = Script(rng, nw, f)
  a = s.a.astype(np.float64)
  tips = grasp_layout(s.a, s.tip_radius)
  tips[:, f, 0] *= -1  # R starts on +x
  s.start(tips, 0.1)
  over = np.stack([np.zeros(nw), np.full(nw, -0.03), a[:, 2] + 0.01], 1)
  far = np.stack([-a[:, 0] - s.tip_radius[f], np.full(nw, -0.03), a[:, 2] - 0.015], 1)
  start = np.stack([a[:, 0] + s.tip_radius[f], np.full(nw, -0.03), a[:, 2] - 0.015], 1)
  script = [(over, [1, 1, 1, 0])]
  script += [(far, touch) for touch in ([1, 1, 1, 0], [1, 1, 1, 1], [1, 1, 1, 0], [1, 1, 1, 1], [0, 1, 1, 1],
                                        [1, 1, 1, 1])]
  script += [(over, [1, 1, 1, 0]), (start, [1, 1, 1, 1]), (far, [1, 1, 1, 1])]
  seq = []
  for tip, touch in script:
    tips[:, f] = tip
    seq.append(s.step(tips, 0.1, touch)[2])
  stages = np.array([g["stage_out"] for g in seq])
  stored = np.array([g["stage"] for g in seq])
  np.testing.assert_array_equal(stages, np.repeat(np.array([[1, 2, 3, 2, 3, 2, 3, 1, 0, 3]]).T, nw, 1),
                                err_msg=msg("stages now (losing any contact drops 3 to 2)"))
  np.testing.assert_array_equal(stored, np.repeat(np.array([[1, 2, 2, 2, 2, 2, 2, 2, 2, 2]]).T, nw, 1),
                                err_msg=msg("stage reached"))
