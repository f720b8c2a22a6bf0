"""kernels/contact_state.py against the NumPy references in tests/reference.py.

Random inputs are fresh every run: the seed is drawn per run (override with
APRICOT_TEST_SEED) and printed in every assertion message.
"""

from __future__ import annotations

import os

import numpy as np
import warp as wp

import reference as ref
from apricot.kernels import contact_state as cs
from apricot.kernels.superquadric import sq_signed_distance

DEVICE = "cpu"
SEED = int(os.environ.get("APRICOT_TEST_SEED") or np.random.SeedSequence().entropy % (2**31))
E2_CHOICES = (0.1, 0.25, 0.5, 0.75, 1.0)
E1 = 0.1
WIDTH, HEIGHT = 0.11, 0.10

# A fake model: the object is body 1 of 3, the tips are sites 4, 0, 6, 2 (T, I, M, R) of 7,
# so that a wrong index picks a garbage pose.
NBODY, OBJECT_BODY = 3, 1
NSITE, TIP_SITES = 7, np.array([4, 0, 6, 2], dtype=np.int32)


def msg(*extra) -> str:
  return " ".join([f"[seed={SEED}; rerun with APRICOT_TEST_SEED={SEED}]", *map(str, extra)])


def rng_for(name: str) -> np.random.Generator:
  return np.random.default_rng([SEED, sum(map(ord, name))])


# ----------------------------------------------------------------------------- scene helpers

def random_shapes(rng, n):
  depth = rng.uniform(0.02, 0.035, n)
  a = np.stack([depth / 2, np.full(n, WIDTH / 2), np.full(n, HEIGHT / 2)], axis=1).astype(np.float32)
  eps = np.stack([np.full(n, E1), rng.choice(E2_CHOICES, n)], axis=1).astype(np.float32)
  return a, eps


def frames_with_angle(rng, theta):
  """Rotations (object frame) whose z axis makes angle theta with the object's -z."""
  theta = np.asarray(theta, np.float64)
  out = np.empty(theta.shape + (3, 3))
  for idx in np.ndindex(theta.shape):
    phi = rng.uniform(0, 2 * np.pi)
    z = np.array([np.sin(theta[idx]) * np.cos(phi), np.sin(theta[idx]) * np.sin(phi), -np.cos(theta[idx])])
    out[idx] = ref.rotation_between(np.array([0.0, 0.0, 1.0]), z) @ ref.rot_z(rng.uniform(0, 2 * np.pi))
  return out


def world_data(rng, obj_pos, obj_mat, tips_obj, tip_rot_obj):
  """MuJoCo-like float32 world arrays from the object pose and object-frame tip frames;
  bodies and sites that are not ours hold garbage."""
  nw = obj_pos.shape[0]
  xpos = rng.normal(size=(nw, NBODY, 3))
  xmat = ref.random_rotations(rng, nw * NBODY).reshape(nw, NBODY, 3, 3)
  site_xpos = rng.normal(size=(nw, NSITE, 3))
  site_xmat = ref.random_rotations(rng, nw * NSITE).reshape(nw, NSITE, 3, 3)
  xpos[:, OBJECT_BODY] = obj_pos
  xmat[:, OBJECT_BODY] = obj_mat
  site_xpos[:, TIP_SITES] = obj_pos[:, None] + np.einsum("wij,wfj->wfi", obj_mat, tips_obj)
  site_xmat[:, TIP_SITES] = np.einsum("wij,wfjk->wfik", obj_mat, tip_rot_obj)
  f32 = lambda v: np.ascontiguousarray(v, dtype=np.float32)
  return dict(xpos=f32(xpos), xmat=f32(xmat), site_xpos=f32(site_xpos), site_xmat=f32(site_xmat))


def random_poses(rng, nw, upright=False):
  pos = rng.uniform(-0.1, 0.1, (nw, 3))
  if upright:
    mat = np.stack([ref.rot_z(y) for y in rng.uniform(-np.pi, np.pi, nw)])
  else:
    mat = ref.random_rotations(rng, nw)
  return pos, mat


def grasp_layout(a, tip_radius, z_below=0.015):
  """Object-frame tips of the grasp after primitive A (clockwise T, I, M, R from above):
  T and R on -x, I and M on +x. [w, 4, 3]"""
  nw = a.shape[0]
  g = a[:, 0].astype(np.float64)[:, None] + np.asarray(tip_radius, np.float64)[None, :]
  z = a[:, 2].astype(np.float64) - z_below
  tips = np.zeros((nw, 4, 3))
  tips[:, 0] = np.stack([-g[:, 0], np.zeros(nw), z], 1)
  tips[:, 1] = np.stack([g[:, 1], np.full(nw, 0.03), z], 1)
  tips[:, 2] = np.stack([g[:, 2], np.zeros(nw), z], 1)
  tips[:, 3] = np.stack([-g[:, 3], np.full(nw, -0.03), z], 1)
  return tips


def _arr(v, dtype):
  return wp.array(np.ascontiguousarray(v), dtype=dtype, device=DEVICE)


def launch_record_start(data, reset_mask, start_side, init_pos, init_xmat, stage, reset_src=None,
                        bank_start_side=None, bank_stage=None):
  """Runs record_start_kernel on copies of the given outputs; returns them as NumPy. Without a
  bank, world w takes row w of a bank of fresh starts (start side 0, stage 0)."""
  nw = data["xpos"].shape[0]
  reset_src = np.arange(nw) if reset_src is None else reset_src
  bank_start_side = np.zeros((nw, 4)) if bank_start_side is None else bank_start_side
  bank_stage = np.zeros(nw) if bank_stage is None else bank_stage
  outs = [_arr(np.asarray(start_side, np.float32), float), _arr(np.asarray(init_pos, np.float32), wp.vec3),
          _arr(np.asarray(init_xmat, np.float32), wp.mat33), _arr(np.asarray(stage, np.int32), int)]
  wp.launch(cs.record_start_kernel, dim=nw,
            inputs=[OBJECT_BODY, _arr(TIP_SITES, int), _arr(data["xpos"], wp.vec3), _arr(data["xmat"], wp.mat33),
                    _arr(data["site_xpos"], wp.vec3), _arr(np.asarray(reset_mask, np.int32), int),
                    _arr(np.asarray(reset_src, np.int32), int), _arr(np.asarray(bank_start_side, np.float32), float),
                    _arr(np.asarray(bank_stage, np.int32), int)],
            outputs=outs, device=DEVICE)
  return [o.numpy() for o in outs]


CS_OUTPUTS = ("side", "dz", "dtop", "dfar", "dx", "theta", "touch", "order_ok", "all_touch", "desired", "stage_out")


def launch_contact_state(data, a, eps, tip_radius, link_contact, start_side, stage, crossing_finger):
  """One contact_state_kernel launch. `stage` is a warp int array updated in place (the
  stored progress, as in a rollout); returns the outputs as NumPy plus 'stage'."""
  nw = data["xpos"].shape[0]
  out = dict(side=wp.zeros((nw, 4), dtype=float, device=DEVICE), dz=wp.zeros((nw, 4), dtype=float, device=DEVICE),
             dtop=wp.zeros((nw, 4), dtype=float, device=DEVICE), dfar=wp.zeros((nw, 4), dtype=float, device=DEVICE),
             dx=wp.zeros((nw, 4), dtype=float, device=DEVICE), theta=wp.zeros((nw, 4), dtype=float, device=DEVICE),
             touch=wp.zeros((nw, 4), dtype=int, device=DEVICE), order_ok=wp.zeros(nw, dtype=int, device=DEVICE),
             all_touch=wp.zeros(nw, dtype=int, device=DEVICE), desired=wp.zeros(nw, dtype=int, device=DEVICE),
             stage_out=wp.zeros(nw, dtype=int, device=DEVICE))
  wp.launch(cs.contact_state_kernel, dim=nw,
            inputs=[OBJECT_BODY, _arr(TIP_SITES, int), _arr(np.asarray(tip_radius, np.float32), float),
                    int(crossing_finger), _arr(a, wp.vec3), _arr(eps, wp.vec2), _arr(data["xpos"], wp.vec3),
                    _arr(data["xmat"], wp.mat33), _arr(data["site_xpos"], wp.vec3), _arr(data["site_xmat"], wp.mat33),
                    _arr(np.asarray(link_contact, np.int32), int), _arr(np.asarray(start_side, np.float32), float),
                    stage],
            outputs=[out[k] for k in CS_OUTPUTS], device=DEVICE)
  res = {k: v.numpy() for k, v in out.items()}
  res["stage"] = stage.numpy().copy()  # a view on CPU: later launches would change it
  return res


def reference_state(data, a, eps, tip_radius, link_contact, start_side, stage, crossing_finger, sdf=None):
  """reference.contact_state on the same float32 inputs (promoted to float64)."""
  d = {k: v.astype(np.float64) for k, v in data.items()}
  return ref.contact_state(OBJECT_BODY, TIP_SITES, np.asarray(tip_radius, np.float64), crossing_finger,
                           a.astype(np.float64), eps.astype(np.float64), d["xpos"], d["xmat"], d["site_xpos"],
                           d["site_xmat"], link_contact, start_side, np.asarray(stage), sdf=sdf)


def touching_links(rng, touch):
  """[w, 12] link flags with at least one random link on for each touching finger."""
  touch = np.asarray(touch, bool)
  nw = touch.shape[0]
  flags = (rng.random((nw, 4, 3)) < 0.4)
  pick = rng.integers(0, 3, (nw, 4))
  flags[np.arange(nw)[:, None], np.arange(4)[None, :], pick] = True
  flags &= touch[:, :, None]
  return flags.reshape(nw, 12).astype(np.int32)


class Script:
  """Several worlds (random shape and pose each) following one object-frame script."""

  def __init__(self, rng, nw, crossing_finger, tip_radius=(0.009, 0.008, 0.0085, 0.0075)):
    self.rng = rng
    self.a, self.eps = random_shapes(rng, nw)
    self.pos, self.mat = random_poses(rng, nw)
    self.tip_radius = np.asarray(tip_radius, np.float64)
    self.f = crossing_finger
    self.stage = wp.zeros(nw, dtype=int, device=DEVICE)
    self.start_side = np.zeros((nw, 4), np.float32)
    self.init_pos = np.zeros((nw, 3), np.float32)
    self.init_xmat = np.zeros((nw, 3, 3), np.float32)
    self.nw = nw

  def data(self, tips, theta):
    rot = frames_with_angle(self.rng, np.broadcast_to(theta, (self.nw, 4)))
    return world_data(self.rng, self.pos, self.mat, tips, rot)

  def start(self, tips, theta):
    d = self.data(tips, theta)
    self.start_side, self.init_pos, self.init_xmat, st = launch_record_start(
      d, np.ones(self.nw), self.start_side, self.init_pos, self.init_xmat, np.full(self.nw, 2))
    self.stage = _arr(st, int)
    return d

  def step(self, tips, theta, touch):
    d = self.data(tips, theta)
    links = touching_links(self.rng, np.broadcast_to(touch, (self.nw, 4)))
    got = launch_contact_state(d, self.a, self.eps, self.tip_radius, links, self.start_side, self.stage, self.f)
    return d, links, got


# ----------------------------------------------------------------------------- contact flags

def _flags(nacon, geoms, worldid, dist, geom_link, object_geom, touch_dist, nworld):
  out = wp.zeros((nworld, 12), dtype=int, device=DEVICE)
  wp.launch(cs.contact_flags_kernel, dim=len(dist),
            inputs=[_arr(np.asarray(geom_link, np.int32), int), int(object_geom), float(touch_dist),
                    _arr(np.array([nacon], np.int32), int), _arr(np.asarray(geoms, np.int32), wp.vec2i),
                    _arr(np.asarray(worldid, np.int32), int), _arr(np.asarray(dist, np.float32), float)],
            outputs=[out], device=DEVICE)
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


def test_contact_flags_random_buffer():
  rng = rng_for("flags")
  nworld, naconmax, ngeom, obj = 64, 600, 20, 5
  geom_link = np.full(ngeom, -1, np.int32)
  link_geoms = rng.permutation(np.arange(6, ngeom))[:12]
  geom_link[link_geoms] = np.arange(12)
  for trial in range(3):
    nacon = int(rng.integers(100, naconmax - 20))
    g0 = rng.integers(-1, ngeom, naconmax)
    g1 = rng.integers(-1, ngeom, naconmax)
    with_obj = rng.random(naconmax) < 0.7
    g0 = np.where(with_obj & (rng.random(naconmax) < 0.5), obj, g0)
    g1 = np.where(with_obj & (g0 != obj), obj, g1)
    worlds = rng.integers(0, nworld - 1, naconmax)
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
    assert want.sum() > 20 and not want[-1].any(), \
      msg("random buffer: too few live contacts, or a live one in the last world")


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


# ----------------------------------------------------------------------------- random states

def random_state_inputs(rng, nw):
  a, eps = random_shapes(rng, nw)
  pos, mat = random_poses(rng, nw)
  tip_radius = rng.uniform(0.006, 0.012, 4)
  a64 = a.astype(np.float64)
  m = 0.015
  tips = np.stack([rng.uniform(-a64[:, 0] - m, a64[:, 0] + m, (4, nw)).T,
                   rng.uniform(-a64[:, 1] - m, a64[:, 1] + m, (4, nw)).T,
                   rng.uniform(a64[:, 2] - 0.04, a64[:, 2] + m, (4, nw)).T], axis=-1)
  # A third of the worlds start from the (clockwise) grasp layout with noise, so that
  # order_ok, desired and stage 3 occur often.
  grasp = rng.random(nw) < 1 / 3
  tips[grasp] = grasp_layout(a[grasp], tip_radius, 0.02) + rng.uniform(-0.004, 0.004, (grasp.sum(), 4, 3))
  rot = ref.random_rotations(rng, nw * 4).reshape(nw, 4, 3, 3)
  data = world_data(rng, pos, mat, tips, rot)
  touch = np.where(rng.random((nw, 1)) < 0.5, True, rng.random((nw, 4)) < 0.6)
  links = touching_links(rng, touch)
  start_side = rng.choice([-1.0, 1.0], (nw, 4)).astype(np.float32)
  stage = rng.integers(0, 3, nw).astype(np.int32)
  return data, a, eps, tip_radius, links, start_side, stage


def test_contact_state_matches_reference_on_random_worlds():
  rng = rng_for("random_state")
  nw = 256
  data, a, eps, tip_radius, links, start_side, stage0 = random_state_inputs(rng, nw)
  seen_stage = np.zeros(4, int)
  seen_step = {"0->1": 0, "1->2": 0, "stay0": 0, "stay1": 0}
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
    np.testing.assert_allclose(got["dfar"][clear_end], r["dfar"][clear_end], atol=3e-6, err_msg=msg(tag, "dfar"))
    np.testing.assert_allclose(got["theta"], r["theta"], atol=2e-5, err_msg=msg(tag, "theta"))
    np.testing.assert_allclose(got["dx"], r["dx"], atol=1e-3, err_msg=msg(tag, "dx vs reference distance (SPEC: 1 mm)"))
    np.testing.assert_array_equal(got["touch"], r["touch"], err_msg=msg(tag, "touch"))
    np.testing.assert_array_equal(got["all_touch"], r["all_touch"], err_msg=msg(tag, "all_touch"))
    clear_x = np.abs(r["p_obj"][..., 0]) > 1e-6
    np.testing.assert_array_equal(got["side"][clear_x], r["side"][clear_x], err_msg=msg(tag, "side"))

    # Discrete outputs only where no input sits within rounding of a decision boundary.
    p_f = r["p_obj"][:, f]
    clear = ((r["order_margin"] > 1e-4) & (np.abs(p_f[:, 0]) > 1e-6) & (np.abs(r["dz"][:, f]) > 1e-6)
             & (np.abs(r["outline_F"] - 1.0) > 1e-4))
    ambiguous += int((~clear).sum())
    for k in ("order_ok", "desired", "stage", "stage_out"):
      np.testing.assert_array_equal(got[k][clear], r[k][clear], err_msg=msg(tag, k))
    assert np.all(got["stage"] <= 2) and np.all(got["stage"] >= stage0), \
      msg(tag, "stored progress left 0..2 or went back")
    seen_stage += np.bincount(got["stage_out"][clear], minlength=4)
    seen_step["0->1"] += int(np.sum((stage0 == 0) & (got["stage"] == 1)))
    seen_step["1->2"] += int(np.sum((stage0 == 1) & (got["stage"] == 2)))
    seen_step["stay0"] += int(np.sum((stage0 == 0) & (got["stage"] == 0)))
    seen_step["stay1"] += int(np.sum((stage0 == 1) & (got["stage"] == 1)))
  assert ambiguous < 0.05 * 4 * nw, msg(f"{ambiguous} worlds too close to a boundary to compare")
  assert np.all(seen_stage >= 3), msg("random worlds did not cover every reported stage:", seen_stage)
  assert min(seen_step.values()) >= 3, msg("random worlds did not cover the transitions:", seen_step)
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


# ----------------------------------------------------------------------------- top-face distance

def away_from_the_ends(p_obj, a, margin=1e-3):
  """Tips whose |y| is not within margin·a2 of an end of the top outline (|y| = a2): there,
  for small e2, x_edge(y) is so steep that the float32 rounding of y moves it visibly."""
  v = np.abs(p_obj[..., 1]) / a[:, None, 1].astype(np.float64)
  return np.abs(v - 1.0) > margin


def tips_around_the_top(rng, nw):
  """Random shapes (half of them with e2 drawn from [0.1, 1]) and poses, with the four tips
  within 2 cm of the outline and 3 cm of the top: (a, eps, a as float64, e2 as float64, data)."""
  a, eps = random_shapes(rng, nw)
  eps[: nw // 2, 1] = rng.uniform(0.1, 1.0, nw // 2)
  pos, mat = random_poses(rng, nw)
  a64, e2 = a.astype(np.float64), eps[:, 1].astype(np.float64)
  u = rng.uniform(-1.0, 1.0, (nw, 4, 3))
  tips = np.stack([u[..., 0] * (a64[:, None, 0] + 0.02), u[..., 1] * (a64[:, None, 1] + 0.02),
                   a64[:, None, 2] + 0.03 * u[..., 2]], axis=-1)
  return a, eps, a64, e2, world_data(rng, pos, mat, tips, ref.random_rotations(rng, nw * 4).reshape(nw, 4, 3, 3))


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


# ----------------------------------------------------------------------------- boundaries

def test_stage_boundaries_exact():
  """Identity object pose at the origin, so object-frame coordinates are exact floats."""
  cases = []  # (e2, tip (in units of a unless absolute), start side of F, stored stage, expected stage)

  def add(name, xyz, start, stage, expect, e2=0.5):
    cases.append((name, xyz, start, stage, expect, e2))

  a1, a2, a3 = np.float32(0.0125), np.float32(WIDTH / 2), np.float32(HEIGHT / 2)
  up, down = np.float32(0.005), np.float32(0.01)
  half = np.float32(0.5)
  add("dz == 0 over the top: not above", (half * a1, 0, a3), 1, 0, 0)
  add("just above, inside", (half * a1, 0, a3 + up), 1, 0, 1)
  add("dz == 0 on the far side: not below", (-a1 - down, 0, a3), 1, 1, 1)
  add("just below on the far side", (-a1 - down, 0, a3 - down), 1, 1, 2)
  add("on the outline at y = a2", (0, a2, a3 + up), 1, 0, 1)
  add("on the outline at x = a1", (a1, 0, a3 + up), 1, 0, 1)
  add("just outside at y", (0, a2 * np.float32(1.0001), a3 + up), 1, 0, 0)
  add("just outside at x", (a1 * np.float32(1.0001), 0, a3 + up), 1, 0, 0)
  add("e2=0.1 corner inside", (np.float32(0.96) * a1, np.float32(0.96) * a2, a3 + up), 1, 0, 1, 0.1)
  add("e2=0.1 corner outside", (np.float32(0.98) * a1, np.float32(0.98) * a2, a3 + up), 1, 0, 0, 0.1)
  add("e2=1 diagonal inside", (np.float32(0.7) * a1, np.float32(0.7) * a2, a3 + up), 1, 0, 1, 1.0)
  add("e2=1 diagonal outside", (np.float32(0.71) * a1, np.float32(0.71) * a2, a3 + up), 1, 0, 0, 1.0)
  add("centre of the top", (0, 0, a3 + up), 1, 0, 1)
  add("x == 0 counts as +1: opposite of start -1", (0, a2 + down, a3 - down), -1, 1, 2)
  add("x == 0 counts as +1: same side as start +1", (0, a2 + down, a3 - down), 1, 1, 1)
  add("0 -> 2 in one step is not allowed", (-a1 - down, 0, a3 - down), 1, 0, 0)
  add("stage 2 never goes back", (a1 + down, 0, a3 + up), 1, 2, 2)
  add("stage 1 never goes back", (a1 + down, 0, a3 - down), 1, 1, 1)
  nw = len(cases)
  f = 3
  a = np.tile(np.array([a1, a2, a3], np.float32), (nw, 1))
  eps = np.array([[E1, c[5]] for c in cases], np.float32)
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
    assert got["stage"][w] == c[4] and got["stage_out"][w] == c[4], msg(c[0], "got stage", got["stage"][w])
  assert got["dz"][0, f] == 0.0 and got["dz"][2, f] == 0.0, msg("dz must be exactly 0 at z == a3")
  x0 = [w for w, c in enumerate(cases) if c[1][0] == 0]
  assert np.all(got["side"][x0, f] == 1.0), msg("side at x == 0")
  np.testing.assert_array_equal(got["theta"], 0.0, err_msg=msg("pointing straight down has theta == 0 exactly"))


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
      tips[w, :, 2] = a[w, 2] - rng.uniform(0.005, 0.03, 4)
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
    _, _, got = s.step(tips, 0.1, [1, 1, 1, 1])
    assert np.all(got["side"][:, f] == -1) and np.all(got["dz"][:, f] > 0), msg("the tip is down on the far side")
    assert np.all(got["desired"] == 1), msg("the contact-state itself is the desired one")
    assert np.all(got["stage_out"] == 0), msg("went around the end", z_name, got["stage_out"])
    tips[:, f] = np.stack([g, np.full(nw, -0.03), a[:, 2] - 0.015], 1)
    s.step(tips, 0.1, [1, 1, 1, 1])


def test_stage_3_is_not_sticky():
  rng = rng_for("sticky")
  f = 3
  nw = 8
  s = Script(rng, nw, f)
  a = s.a.astype(np.float64)
  tips = grasp_layout(s.a, s.tip_radius)
  tips[:, f, 0] *= -1  # R starts on +x
  s.start(tips, 0.1)
  seq = []
  tips[:, f] = np.stack([np.zeros(nw), np.full(nw, -0.03), a[:, 2] + 0.01], 1)  # over the top
  seq.append(s.step(tips, 0.1, [1, 1, 1, 0])[2])
  tips[:, f] = np.stack([-a[:, 0] - s.tip_radius[f], np.full(nw, -0.03), a[:, 2] - 0.015], 1)  # down the far side
  for touch in ([1, 1, 1, 0], [1, 1, 1, 1], [1, 1, 1, 0], [1, 1, 1, 1], [0, 1, 1, 1], [1, 1, 1, 1]):
    seq.append(s.step(tips, 0.1, touch)[2])
  stages = np.array([g["stage_out"] for g in seq])
  stored = np.array([g["stage"] for g in seq])
  np.testing.assert_array_equal(stages, np.repeat(np.array([[1, 2, 3, 2, 3, 2, 3]]).T, nw, 1),
                                err_msg=msg("reported stages (losing any contact drops 3 to 2)"))
  np.testing.assert_array_equal(stored, np.repeat(np.array([[1, 2, 2, 2, 2, 2, 2]]).T, nw, 1),
                                err_msg=msg("stored progress"))
