"""Shared scaffolding of the contact-state and reward kernel tests (tests/kernels): the fake
model, random scenes in MuJoCo's float32 layout, launch helpers that run apricot's kernels
through their launchers and return NumPy, and the float64 references' entry points.

Random inputs are fresh every run: the seed is drawn per run (override with
APRICOT_TEST_SEED) and printed in every assertion message.
"""

from __future__ import annotations

import os

import numpy as np
import warp as wp

import reference as ref
from apricot.kernels import contact_state as cs
from apricot.kernels import reward as rw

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
  """Runs record_start on copies of the given outputs; returns them as NumPy. Without a
  bank, world w takes row w of a bank of fresh starts (start side 0, stage 0)."""
  nw = data["xpos"].shape[0]
  reset_src = np.arange(nw) if reset_src is None else reset_src
  bank_start_side = np.zeros((nw, 4)) if bank_start_side is None else bank_start_side
  bank_stage = np.zeros(nw) if bank_stage is None else bank_stage
  outs = dict(start_side=_arr(np.asarray(start_side, np.float32), float),
              init_pos=_arr(np.asarray(init_pos, np.float32), wp.vec3),
              init_xmat=_arr(np.asarray(init_xmat, np.float32), wp.mat33), stage=_arr(np.asarray(stage, np.int32), int))
  cs.record_start(object_body=OBJECT_BODY, tip_sites=_arr(TIP_SITES, int), xpos=_arr(data["xpos"], wp.vec3),
                  xmat=_arr(data["xmat"], wp.mat33), site_xpos=_arr(data["site_xpos"], wp.vec3),
                  reset_mask=_arr(np.asarray(reset_mask, np.int32), int),
                  reset_src=_arr(np.asarray(reset_src, np.int32), int),
                  bank_start_side=_arr(np.asarray(bank_start_side, np.float32), float),
                  bank_stage=_arr(np.asarray(bank_stage, np.int32), int), **outs, device=DEVICE)
  return [o.numpy() for o in outs.values()]


def launch_contact_state(data, a, eps, tip_radius, link_contact, start_side, stage, crossing_finger):
  """One contact_state launch. `stage` is a warp int array updated in place (the highest
  stage reached, as in a rollout); returns the outputs as NumPy plus 'stage'."""
  nw = data["xpos"].shape[0]
  out = dict(side=wp.zeros((nw, 4), dtype=float, device=DEVICE), dz=wp.zeros((nw, 4), dtype=float, device=DEVICE),
             dplane=wp.zeros((nw, 4), dtype=float, device=DEVICE), dtop=wp.zeros((nw, 4), dtype=float, device=DEVICE),
             dx=wp.zeros((nw, 4), dtype=float, device=DEVICE), theta=wp.zeros((nw, 4), dtype=float, device=DEVICE),
             touch=wp.zeros((nw, 4), dtype=int, device=DEVICE), order_ok=wp.zeros(nw, dtype=int, device=DEVICE),
             all_touch=wp.zeros(nw, dtype=int, device=DEVICE), desired=wp.zeros(nw, dtype=int, device=DEVICE),
             stage_out=wp.zeros(nw, dtype=int, device=DEVICE))
  cs.contact_state(object_body=OBJECT_BODY, tip_sites=_arr(TIP_SITES, int),
                   tip_radius=_arr(np.asarray(tip_radius, np.float32), float), crossing_finger=int(crossing_finger),
                   half_extents=_arr(a, wp.vec3), eps=_arr(eps, wp.vec2), xpos=_arr(data["xpos"], wp.vec3),
                   xmat=_arr(data["xmat"], wp.mat33), site_xpos=_arr(data["site_xpos"], wp.vec3),
                   site_xmat=_arr(data["site_xmat"], wp.mat33),
                   link_contact=_arr(np.asarray(link_contact, np.int32), int),
                   start_side=_arr(np.asarray(start_side, np.float32), float), stage=stage, **out, device=DEVICE)
  res = {k: v.numpy() for k, v in out.items()}
  res["stage"] = stage.numpy().copy()  # a view on CPU: later launches would change it
  return res


def reference_state(data, a, eps, tip_radius, link_contact, start_side, stage, crossing_finger, sdf=None):
  """reference.contact_state on the same float32 inputs (promoted to float64)."""
  d = {k: v.astype(np.float64) for k, v in data.items()}
  return ref.contact_state(OBJECT_BODY, TIP_SITES, np.asarray(tip_radius, np.float64), crossing_finger,
                           a.astype(np.float64), eps.astype(np.float64), d["xpos"], d["xmat"], d["site_xpos"],
                           d["site_xmat"], link_contact, start_side, np.asarray(stage), sdf=sdf)


def launch_reward(params, crossing_finger, xpos, xmat, init_pos, init_xmat, stage_out, dplane, dtop, dx, theta,
                  touch=None, finger_force=None, site_xpos=None):
  """One reward launch (pose arrays [w, NBODY, ...]; touch [w, 4], none by default; finger_force
  [w, 4] in N, zero by default; site_xpos [w, NSITE, 3], all at the origin by default; the tips'
  sides, contact_state's `side`, from site_xpos); returns the outputs as NumPy."""
  nw = len(stage_out)
  site_xpos = np.zeros((nw, NSITE, 3)) if site_xpos is None else site_xpos
  local_x = ref.to_object_frame(np.asarray(site_xpos)[:, TIP_SITES], np.asarray(xpos)[:, None, OBJECT_BODY],
                                np.asarray(xmat)[:, None, OBJECT_BODY])[..., 0]
  side = np.where(local_x >= 0.0, 1.0, -1.0)
  touch = np.zeros((nw, 4), np.int32) if touch is None else np.asarray(touch, np.int32)
  finger_force = np.zeros((nw, 4)) if finger_force is None else finger_force
  out = dict(reward=wp.zeros(nw, dtype=float, device=DEVICE), terms=wp.zeros((nw, len(rw.TERM_NAMES)), dtype=float, device=DEVICE),
             terminated=wp.zeros(nw, dtype=int, device=DEVICE), cause=wp.zeros(nw, dtype=int, device=DEVICE),
             success=wp.zeros(nw, dtype=int, device=DEVICE))
  f32 = lambda v: np.asarray(v, np.float32)
  rw.reward(params=params, crossing_finger=int(crossing_finger), object_body=OBJECT_BODY,
            tip_sites=_arr(TIP_SITES, int), xpos=_arr(f32(xpos), wp.vec3), xmat=_arr(f32(xmat), wp.mat33),
            site_xpos=_arr(f32(site_xpos), wp.vec3), init_pos=_arr(f32(init_pos), wp.vec3),
            init_xmat=_arr(f32(init_xmat), wp.mat33), stage_out=_arr(np.asarray(stage_out, np.int32), int),
            dplane=_arr(f32(dplane), float), dtop=_arr(f32(dtop), float), dx=_arr(f32(dx), float),
            theta=_arr(f32(theta), float), touch=_arr(touch, int), side=_arr(f32(side), float),
            finger_force=_arr(f32(finger_force), float), **out, device=DEVICE)
  return {k: v.numpy() for k, v in out.items()}


def reference_reward(params, f, xpos, xmat, init_pos, init_xmat, stage_out, dplane, dtop, dx, theta, touch=None,
                     finger_force=None, site_xpos=None):
  """reference.reward on the same inputs, rounded to float32 as the kernel sees them."""
  d = lambda v: np.asarray(v, np.float32).astype(np.float64)
  site_xpos = np.zeros((len(stage_out), NSITE, 3)) if site_xpos is None else site_xpos
  touch = np.zeros((len(stage_out), 4), np.int32) if touch is None else np.asarray(touch, np.int32)
  finger_force = np.zeros((len(stage_out), 4)) if finger_force is None else finger_force
  return ref.reward(params, f, d(xpos)[:, OBJECT_BODY], d(xmat)[:, OBJECT_BODY], d(init_pos), d(init_xmat),
                    stage_out, d(dplane), d(dtop), d(dx), d(theta), touch, d(finger_force),
                    d(site_xpos)[:, TIP_SITES])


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

  def step(self, tips, theta, touch, f_links=None):
    """One contact_state launch on the given object-frame tips. The touching fingers get random
    link flags; the crossing finger F, when it touches, always with its middle or distal link
    (so that its touch counts for `desired`), or exactly with f_links (proximal, middle, distal)."""
    d = self.data(tips, theta)
    touch = np.broadcast_to(touch, (self.nw, 4)).astype(bool)
    links = touching_links(self.rng, touch).reshape(self.nw, 4, 3)
    f = self.f
    if f_links is None:
      links[np.arange(self.nw), f, self.rng.integers(1, 3, self.nw)] = 1
    else:
      links[:, f] = np.asarray(f_links, np.int32)
    links[:, f] *= touch[:, f, None]
    links = links.reshape(self.nw, 12)
    got = launch_contact_state(d, self.a, self.eps, self.tip_radius, links, self.start_side, self.stage, self.f)
    return d, links, got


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
  # order_ok, desired and stage 3 occur often; their tips 0 to 25 mm below the top, so that
  # some crossing tips are below it with their surface above it (dz_F < r_F: not desired).
  grasp = rng.random(nw) < 1 / 3
  z_below = rng.uniform(0.0, 0.025, grasp.sum())
  tips[grasp] = grasp_layout(a[grasp], tip_radius, z_below) + rng.uniform(-0.004, 0.004, (grasp.sum(), 4, 3))
  rot = ref.random_rotations(rng, nw * 4).reshape(nw, 4, 3, 3)
  data = world_data(rng, pos, mat, tips, rot)
  touch = np.where(rng.random((nw, 1)) < 0.5, True, rng.random((nw, 4)) < 0.6)
  links = touching_links(rng, touch)
  start_side = rng.choice([-1.0, 1.0], (nw, 4)).astype(np.float32)
  # the grasp-layout worlds start where their tips are, one finger each from the other side: where
  # that finger is the crossing one, the others are on their start sides, as desired asks
  start_side[grasp] = np.sign(tips[grasp, :, 0])
  flip = rng.integers(0, 4, grasp.sum())
  start_side[np.flatnonzero(grasp), flip] *= -1.0
  stage = rng.integers(0, 3, nw).astype(np.int32)
  return data, a, eps, tip_radius, links, start_side, stage


# ----------------------------------------------------------------------------- tips around the top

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


# ----------------------------------------------------------------------------- reward inputs

def bodies(rng, obj_pos, obj_mat):
  """[w, NBODY] pose arrays with the object at OBJECT_BODY and garbage elsewhere."""
  nw = obj_pos.shape[0]
  xpos = rng.normal(size=(nw, NBODY, 3))
  xmat = ref.random_rotations(rng, nw * NBODY).reshape(nw, NBODY, 3, 3)
  xpos[:, OBJECT_BODY], xmat[:, OBJECT_BODY] = obj_pos, obj_mat
  return xpos.astype(np.float32), xmat.astype(np.float32)


def random_reward_inputs(rng, nw):
  """Random poses and contact-state outputs at every stage: (xpos, xmat, init_pos, init_mat,
  stage, dplane, dtop, dx, theta, touch, finger_force); dplane = max(|dz| - r, 0) of random heights dz
  and tip radii r (0 in about a third of the worlds), dtop >= |dz|; each finger touches in about half,
  pressing with 0-20 N; site_xpos [w, NSITE, 3] with the fingertips on either side of the object's
  mid-plane, anywhere along its length (tip_sites_around)."""
  init_pos = rng.uniform(-0.1, 0.1, (nw, 3))
  init_mat = ref.random_rotations(rng, nw)
  rel = np.stack([ref.rot_z(rng.uniform(-np.pi, np.pi)) @ ref.rot_x(rng.uniform(-0.3, 0.3))
                  @ ref.rot_y(rng.uniform(-0.3, 0.3)) @ ref.rot_z(rng.uniform(-np.pi, np.pi)) for _ in range(nw)])
  obj_mat = np.einsum("wij,wjk->wik", init_mat, rel)
  u = rng.normal(size=(nw, 3))
  obj_pos = init_pos + u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0, 0.05, (nw, 1))
  xpos, xmat = bodies(rng, obj_pos, obj_mat)
  stage = rng.integers(0, 4, nw)
  dz = rng.uniform(-0.03, 0.03, (nw, 4))
  dplane = np.maximum(np.abs(dz) - rng.uniform(0.006, 0.012, (1, 4)), 0.0)
  dtop = np.hypot(dz, rng.uniform(0.0, 0.03, (nw, 4)) * (rng.random((nw, 4)) < 0.7))
  dx = rng.uniform(-0.005, 0.03, (nw, 4))
  theta = rng.uniform(0.0, 0.8, (nw, 4))
  touch = (rng.random((nw, 4)) < 0.5).astype(np.int32)
  finger_force = touch * rng.uniform(0.0, 20.0, (nw, 4))
  site_xpos = tip_sites_around(rng, obj_pos, obj_mat, rng.uniform(-0.06, 0.06, (nw, 4)))
  return xpos, xmat, init_pos, init_mat, stage, dplane, dtop, dx, theta, touch, finger_force, site_xpos


def tip_sites_around(rng, obj_pos, obj_mat, y, x=None):
  """[w, NSITE, 3] world sites, garbage but the fingertips (TIP_SITES), which sit at object-frame y
  [w, 4] and x [w, 4] (by default a random side, 5-30 mm off the mid-plane), a random height."""
  nw = len(y)
  if x is None:
    x = rng.choice([-1.0, 1.0], (nw, 4)) * rng.uniform(0.005, 0.03, (nw, 4))
  local = np.stack([x, y, rng.uniform(-0.02, 0.04, (nw, 4))], axis=-1)
  sites = rng.normal(size=(nw, NSITE, 3))
  sites[:, TIP_SITES] = obj_pos[:, None] + np.einsum("wij,wfj->wfi", obj_mat, local)
  return sites
