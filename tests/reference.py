"""Independent NumPy float64 references of kernels/contact_state.py and kernels/reward.py.

Written from docs/design.md §5 and the documented conventions, not from the kernels' code; where
a quantity has a second natural formula the reference uses it (clockwise order by
sorting angles, roll/pitch from the relative rotation, the pointing angle by arccos, the
top outline by plain powers, the superquadric distance by dense sampling and a local
pattern search on the surface). Nothing here imports warp.
"""

from __future__ import annotations

import numpy as np

NUM_FINGERS = 4
LINKS_PER_FINGER = 3
NUM_LINKS = 12
TERM_NAMES = ("det", "X", "att", "dir", "rot", "pos", "yaw", "load", "span", "term")

TABLE_II = {
  # c_X1, c_X2, c_att, c_term, Θ1 [deg], Θ2 [deg], w_det, w_att, w_dir, w_rot, w_pos
  "abc": (0.1, 0.2, 1.0, 0.1, 120.0, 15.0, 0.1, 0.1, 0.1, 0.1, 0.01),
  "d": (0.2, 0.5, 0.5, 0.1, 120.0, 15.0, 2.0, 1.0, 0.1, 0.1, 0.01),
}
DROP_DISTANCE = 0.04
DET_TO_FACE = 0.0  # our default: r_det on d^z_F, the upper surface's plane to the tip's surface
DET_MAX_STAGE = 1.0  # our default: r_det until the crossover is done (stages 0 and 1)
ANGLE_TERM_STAGE = 2.0  # our default: theta_F in the finger-angle termination from stage 2, as in r_dir
C_RELEASE = 0.0  # our default: letting go while detaching earns nothing extra
W_YAW, YAW_TARGET = 0.0, 0.0  # our default: the heading is not paid for (the paper's reward)
YAW_MIN_STAGE = 2.0  # our default: r_yaw, where paid, once the crossing finger is down the far side
ROT_FROM_GRASP = 0.0  # our default: r_rot's tilt from the episode's start
POS_FROM_GRASP = 0.0  # our default: r_pos from the episode's start
GRASP_POS = np.array([0.0061, 0.0168, -0.0373])  # m: the grasp bank's object position
GRASP_UP = np.array([-0.1207, 0.0017, 0.9927]) / np.linalg.norm([-0.1207, 0.0017, 0.9927])  # the grasp bank's up axis
W_LOAD, W_SPAN, NEXT_FINGER = 0.0, 0.0, -1
SPAN_MARGIN = 0.01  # our default, m: r_span wants the object's centre this far inside the span of the fingers that stay
SPAN_BONUS = 0.0  # our default: r_span a charge, not a bonus
MATES_MARGIN = 0.0  # our default: r_span leaves the next finger's side-mates' place along the object free


def table_params(row: str) -> dict[str, float]:
  """Table II as a dict with angles in radians, the default drop distance, det_to_face,
  det_max_stage, angle_term_stage, c_release, w_yaw, yaw_target, yaw_min_stage, rot_from_grasp, pos_from_grasp,
  w_load, w_span, span_margin, span_bonus, mates_margin and next_finger."""
  c_x1, c_x2, c_att, c_term, t1, t2, w_det, w_att, w_dir, w_rot, w_pos = TABLE_II[row]
  return dict(c_X1=c_x1, c_X2=c_x2, c_att=c_att, c_term=c_term, theta1=np.deg2rad(t1), theta2=np.deg2rad(t2),
              w_det=w_det, det_to_face=DET_TO_FACE, det_max_stage=DET_MAX_STAGE, angle_term_stage=ANGLE_TERM_STAGE,
              c_release=C_RELEASE, w_att=w_att, w_dir=w_dir, w_rot=w_rot, w_pos=w_pos,
              w_yaw=W_YAW, yaw_target=YAW_TARGET, yaw_min_stage=YAW_MIN_STAGE,
              rot_from_grasp=ROT_FROM_GRASP, pos_from_grasp=POS_FROM_GRASP, w_load=W_LOAD, w_span=W_SPAN,
              span_margin=SPAN_MARGIN, span_bonus=SPAN_BONUS, mates_margin=MATES_MARGIN, next_finger=NEXT_FINGER,
              drop_distance=DROP_DISTANCE)


# ----------------------------------------------------------------------------- rotations

def rot_x(a: float) -> np.ndarray:
  c, s = np.cos(a), np.sin(a)
  return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
  c, s = np.cos(a), np.sin(a)
  return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
  c, s = np.cos(a), np.sin(a)
  return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
  """(n, 3, 3) uniformly random rotations (from unit quaternions)."""
  q = rng.normal(size=(n, 4))
  q /= np.linalg.norm(q, axis=1, keepdims=True)
  w, x, y, z = q.T
  return np.stack([
    np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
    np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
    np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
  ], axis=1)


def rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
  """A rotation taking unit vector u to unit vector v (Rodrigues)."""
  u = u / np.linalg.norm(u)
  v = v / np.linalg.norm(v)
  axis = np.cross(u, v)
  s, c = np.linalg.norm(axis), float(np.dot(u, v))
  if s < 1e-12:
    if c > 0:
      return np.eye(3)
    perp = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    perp /= np.linalg.norm(perp)
    return 2.0 * np.outer(perp, perp) - np.eye(3)
  k = axis / s
  kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
  return np.eye(3) + s * kx + (1 - c) * kx @ kx


def to_object_frame(p: np.ndarray, obj_pos: np.ndarray, obj_mat: np.ndarray) -> np.ndarray:
  """p [..., 3] (world) -> object frame, obj_pos [..., 3], obj_mat [..., 3, 3] object->world."""
  return np.einsum("...ji,...j->...i", obj_mat, p - obj_pos)


# ----------------------------------------------------------------------------- superquadric

def _log_abs(x: np.ndarray) -> np.ndarray:
  with np.errstate(divide="ignore"):
    return np.log(np.abs(x))


def sq_log_inside_outside(p: np.ndarray, a: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
  """log of Barr's F (float64, log-sum-exp so exponents of 20 cannot overflow); < 0 inside."""
  p, a = np.asarray(p, np.float64), np.asarray(a, np.float64)
  e1, e2 = np.asarray(e1, np.float64), np.asarray(e2, np.float64)
  lx = (2.0 / e2) * (_log_abs(p[..., 0]) - np.log(a[..., 0]))
  ly = (2.0 / e2) * (_log_abs(p[..., 1]) - np.log(a[..., 1]))
  lxy = np.logaddexp(lx, ly) * (e2 / e1)
  lz = (2.0 / e1) * (_log_abs(p[..., 2]) - np.log(a[..., 2]))
  return np.logaddexp(lxy, lz)


def _surface_along(d: np.ndarray, a: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
  """The surface point on the ray from the centre along d: F is homogeneous of degree
  2/e1, so F(t d) = 1 at t = F(d)^(-e1/2)."""
  t = np.exp(-0.5 * e1 * sq_log_inside_outside(d, a, e1, e2))
  return d * t[..., None]


def _fibonacci_sphere(n: int) -> np.ndarray:
  k = np.arange(n) + 0.5
  z = 1.0 - 2.0 * k / n
  r = np.sqrt(1.0 - z * z)
  phi = np.pi * (1.0 + 5.0 ** 0.5) * k
  return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


_SPHERE = _fibonacci_sphere(12000)


_GROUP = np.argmax(np.abs(_SPHERE), axis=1) * 2 + (np.take_along_axis(_SPHERE, np.argmax(np.abs(_SPHERE), axis=1)[:, None],
                                                                      axis=1)[:, 0] > 0)
"""Which of the six faces of the box [-a, a] a sphere direction points at (0..5)."""
_GROUP_IDX = [np.nonzero(_GROUP == g)[0] for g in range(6)]


def sq_distance(p: np.ndarray, a: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
  """Signed Euclidean distance from points p (n, 3) to superquadrics (a (n, 3), e1, e2 (n,)),
  negative inside. Dense sampling of the surface gives, per point, the nearest sample
  towards each of the six box faces (inside a box-like shape every face has its own
  local minimum); a pattern search over surface directions refines all six to ~1e-9 m
  and the smallest wins."""
  p = np.asarray(p, np.float64).reshape(-1, 3)
  n = p.shape[0]
  a = np.broadcast_to(np.asarray(a, np.float64), (n, 3))
  e1 = np.broadcast_to(np.asarray(e1, np.float64), (n,))
  e2 = np.broadcast_to(np.asarray(e2, np.float64), (n,))

  # Coarse: the surface sampled through directions of the box-scaled sphere.
  starts = np.empty((n, 6, 3))
  for i in range(n):
    d = _SPHERE * a[i]
    surf = _surface_along(d, a[i], e1[i], e2[i])
    dist2 = np.sum((surf - p[i]) ** 2, axis=1)
    for g, idx in enumerate(_GROUP_IDX):
      j = idx[np.argmin(dist2[idx])]
      starts[i, g] = d[j] / np.linalg.norm(d[j])

  # Fine: 5x5 pattern search in the tangent plane of the direction, halving the step
  # whenever the centre is best; six starts per point.
  m = 6 * n
  cur = starts.reshape(m, 3)
  am, e1m, e2m, pm = np.repeat(a, 6, axis=0), np.repeat(e1, 6), np.repeat(e2, 6), np.repeat(p, 6, axis=0)
  offs = np.array([(i, j) for i in range(-2, 3) for j in range(-2, 3)], dtype=np.float64)
  centre = 12  # index of (0, 0)
  h = np.full(m, 0.05)
  live = np.arange(m)  # rows still refining
  for _ in range(400):
    c, hl = cur[live], h[live]
    helper = np.where(np.abs(c[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(c, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(c, t1)
    step = offs[None, :, :1] * t1[:, None, :] + offs[None, :, 1:] * t2[:, None, :]
    cand = c[:, None, :] + hl[:, None, None] * step
    cand /= np.linalg.norm(cand, axis=2, keepdims=True)
    surf = _surface_along(cand, am[live, None, :], e1m[live, None], e2m[live, None])
    dist2 = np.sum((surf - pm[live, None, :]) ** 2, axis=2)
    rows = np.arange(len(live))
    k = np.argmin(dist2, axis=1)
    k = np.where(dist2[rows, k] < dist2[:, centre], k, centre)
    cur[live] = cand[rows, k]
    h[live] = np.where(k == centre, 0.5 * hl, hl)
    live = live[h[live] >= 1e-10]
    if live.size == 0:
      break
  surf = _surface_along(cur, am, e1m, e2m)
  dist = np.linalg.norm(surf - pm, axis=1).reshape(n, 6).min(axis=1)
  inside = sq_log_inside_outside(p, a, e1, e2) < 0.0
  return np.where(inside, -dist, dist)


def top_outline_value(x, y, a1, a2, e2) -> np.ndarray:
  """|x/a1|^(2/e2) + |y/a2|^(2/e2): <= 1 inside the top outline (plain float64 powers)."""
  x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
  return np.abs(x / a1) ** (2.0 / e2) + np.abs(y / a2) ** (2.0 / e2)


def top_outline_x_edge(y, a1, a2, e2) -> np.ndarray:
  """Half-width |x| of the top outline at y, from its parametrisation x = a1 cos(t)^e2,
  y = a2 sin(t)^e2 (t in [0, π/2]): t = arcsin(|y/a2|^(1/e2)); 0 for |y| >= a2."""
  v = np.abs(np.asarray(y, np.float64)) / a2
  t = np.arcsin(np.minimum(v, 1.0) ** (1.0 / e2))
  return np.where(v < 1.0, a1 * np.abs(np.cos(t)) ** e2, 0.0)


def top_face_distance(p, a, e2) -> np.ndarray:
  """The documented top-face distance of points p [..., 3] (object frame), a [..., 3],
  e2 [...]: sqrt((z - a3)^2 + g^2), g the gap to the outline along x (to x_edge(y)) plus
  the overshoot of |y| beyond a2."""
  p, a = np.asarray(p, np.float64), np.asarray(a, np.float64)
  gx = np.maximum(np.abs(p[..., 0]) - top_outline_x_edge(p[..., 1], a[..., 0], a[..., 1], e2), 0.0)
  gy = np.maximum(np.abs(p[..., 1]) - a[..., 1], 0.0)
  return np.hypot(p[..., 2] - a[..., 2], np.hypot(gx, gy))


def top_face_nearest_distance(p, a, e2, n: int = 4000) -> np.ndarray:
  """The nearest-point distance from points p (m, 3) to the top faces (a (m, 3), e2 (m,)),
  for checking top_face_distance's bound: horizontally inside the outline the height alone,
  else the distance to the outline in the quadrant of |x|, |y|, taken as a polyline through
  its parametrisation (dense in t, denser still towards t = 0 and π/2, where small e2 turns
  the outline's corners). Both halves are taken from sines of small angles, so that the ends
  are exact: cos(π/2) is 6e-17 in floating point, and 6e-17 ** 0.1 puts a box-like outline's
  end 0.02·a1 off the y axis."""
  p, a = np.asarray(p, np.float64).reshape(-1, 3), np.asarray(a, np.float64).reshape(-1, 3)
  e2 = np.broadcast_to(np.asarray(e2, np.float64), (p.shape[0],))
  u = np.linspace(0.0, 1.0, n)
  v = 0.25 * np.pi * np.unique(np.concatenate([u, u ** 8]))  # 0..π/4, dense towards 0
  near_x = np.stack([np.cos(v), np.sin(v)], axis=1)  # t = v: from (1, 0)
  near_y = np.stack([np.sin(v), np.cos(v)], axis=1)[::-1]  # t = π/2 − v: on to (0, 1)
  cs = np.concatenate([near_x, near_y])  # (cos t, sin t) with t rising from 0 to π/2
  out = np.empty(p.shape[0])
  for i in range(p.shape[0]):
    o = np.stack([a[i, 0] * cs[:, 0] ** e2[i], a[i, 1] * cs[:, 1] ** e2[i]], axis=1)
    q = np.abs(p[i, :2])
    if top_outline_value(q[0], q[1], a[i, 0], a[i, 1], e2[i]) <= 1.0:
      g = 0.0
    else:
      seg = o[1:] - o[:-1]
      lam = np.clip(np.sum((q - o[:-1]) * seg, axis=1) / np.maximum(np.sum(seg * seg, axis=1), 1e-300), 0.0, 1.0)
      g = np.min(np.linalg.norm(o[:-1] + lam[:, None] * seg - q, axis=1))
    out[i] = np.hypot(p[i, 2] - a[i, 2], g)
  return out


# ----------------------------------------------------------------------------- contact state

def contact_flags(nacon, contact_geom, contact_worldid, contact_dist, geom_link, object_geom, touch_dist, nworld):
  """[nworld, 12] int: 1 where a live object–finger-link contact has dist <= touch_dist."""
  out = np.zeros((nworld, NUM_LINKS), dtype=np.int32)
  for c in range(int(nacon)):
    g0, g1 = (int(g) for g in contact_geom[c])
    if not contact_dist[c] <= touch_dist:
      continue
    if g0 == object_geom:
      other = g1
    elif g1 == object_geom:
      other = g0
    else:
      continue
    if other < 0 or geom_link[other] < 0:
      continue
    out[contact_worldid[c], geom_link[other]] = 1
  return out


def finger_forces(nacon, contact_geom, contact_worldid, normal_force, geom_link, object_geom, nworld):
  """[nworld, 4]: per finger, the sum of the normal forces of its links' live contacts with the object."""
  out = np.zeros((nworld, NUM_FINGERS))
  for c in range(int(nacon)):
    pair = [int(g) for g in contact_geom[c]]
    if object_geom not in pair:
      continue
    other = pair[1] if pair[0] == object_geom else pair[0]
    if other < 0 or geom_link[other] < 0:
      continue
    out[contact_worldid[c], geom_link[other] // LINKS_PER_FINGER] += normal_force[c]
  return out


def side(x: np.ndarray) -> np.ndarray:
  """+1 for x >= 0 (the mid-plane belongs to +1), -1 for x < 0."""
  return np.where(np.asarray(x) >= 0.0, 1.0, -1.0)


def record_start(object_body, tip_sites, xpos, xmat, site_xpos, reset_mask, reset_src, bank_start_side, bank_stage,
                 start_side, init_pos, init_xmat, stage):
  """Copies of the outputs with the masked worlds written (a stored start side != 0 wins)."""
  start_side, init_pos, init_xmat, stage = (np.array(v, copy=True) for v in (start_side, init_pos, init_xmat, stage))
  for w in np.nonzero(np.asarray(reset_mask))[0]:
    row = reset_src[w]
    p = to_object_frame(site_xpos[w, tip_sites], xpos[w, object_body], xmat[w, object_body])
    start_side[w] = np.where(bank_start_side[row] != 0, bank_start_side[row], side(p[:, 0]))
    init_pos[w] = xpos[w, object_body]
    init_xmat[w] = xmat[w, object_body]
    stage[w] = bank_stage[row]
  return start_side, init_pos, init_xmat, stage


def pointing_angle(direction: np.ndarray, obj_mat: np.ndarray) -> np.ndarray:
  """arccos of the cosine between the pointing direction and the object's -z."""
  d = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
  down = -obj_mat[..., :, 2]
  return np.arccos(np.clip(np.sum(d * down, axis=-1), -1.0, 1.0))


def clockwise_rank(p_tips: np.ndarray) -> np.ndarray:
  """Clockwise angle (seen from +z) of each tip from the thumb, in [0, 2π), [..., 4]."""
  ang = np.arctan2(p_tips[..., 1], p_tips[..., 0])
  return np.mod(ang[..., :1] - ang, 2.0 * np.pi)


def order_ok(p_tips: np.ndarray) -> np.ndarray:
  """Sorted-angle test: going clockwise from T one meets I, then M, then R."""
  r = clockwise_rank(p_tips)
  return ((r[..., 1] < r[..., 2]) & (r[..., 2] < r[..., 3])).astype(np.int32)


def order_margin(p_tips: np.ndarray) -> np.ndarray:
  """Smallest angular separation between two tips (rad): near 0 the order is a tie."""
  ang = np.arctan2(p_tips[..., 1], p_tips[..., 0])
  m = np.full(ang.shape[:-1], np.inf)
  for i in range(4):
    for j in range(i + 1, 4):
      g = np.mod(ang[..., i] - ang[..., j], 2 * np.pi)
      m = np.minimum(m, np.minimum(g, 2 * np.pi - g))
  return m


def contact_state(object_body, tip_sites, tip_radius, crossing_finger, half_extents, eps, xpos, xmat, site_xpos,
                  site_xmat, link_contact, start_side, stage, sdf=None):
  """All outputs of the contact_state kernel (float64 / int32), plus diagnostics: p_obj
  [w, 4, 3] object-frame tips, sdf [w, 4], outline_F (the crossing tip's outline value)
  and order_margin (the closest angular tie between two tips). Pass a previous result's
  sdf to skip the (slow) distance computation for the same tips."""
  nw = xpos.shape[0]
  pos, mat = xpos[:, object_body], xmat[:, object_body]
  p = to_object_frame(site_xpos[:, tip_sites], pos[:, None], mat[:, None])
  a = half_extents.astype(np.float64)
  out = {"p_obj": p}
  out["side"] = side(p[..., 0])
  out["dz"] = a[:, None, 2] - p[..., 2]
  radius = np.asarray(tip_radius, np.float64)[None, :]
  out["dplane"] = np.maximum(np.abs(out["dz"]) - radius, 0.0)
  out["dtop"] = top_face_distance(p, a[:, None, :], eps[:, None, 1].astype(np.float64))
  e1 = np.repeat(eps[:, 0], 4)
  e2 = np.repeat(eps[:, 1], 4)
  if sdf is None:
    sdf = sq_distance(p.reshape(-1, 3), np.repeat(a, 4, axis=0), e1, e2).reshape(nw, 4)
  out["sdf"] = sdf
  out["dx"] = sdf - np.asarray(tip_radius, np.float64)[None, :]
  out["theta"] = pointing_angle(site_xmat[:, tip_sites][..., :, 2], mat[:, None])
  links = np.asarray(link_contact).reshape(nw, 4, 3)
  touch = links.any(axis=2).astype(np.int32)
  out["touch"] = touch
  out["all_touch"] = touch.all(axis=1).astype(np.int32)
  out["order_ok"] = order_ok(p)
  out["order_margin"] = order_margin(p)

  f = crossing_finger
  pf = p[:, f]
  side_f = out["side"][:, f]
  opposite = side_f * start_side[:, f] < 0
  dz_f = out["dz"][:, f]
  outline = top_outline_value(pf[:, 0], pf[:, 1], a[:, 0], a[:, 1], eps[:, 1].astype(np.float64))
  out["outline_F"] = outline
  rounding = (np.asarray(stage) >= 1) & opposite  # past the mid-plane after having been over the top
  over_top = (dz_f < 0) & ((outline <= 1.0) | rounding)
  far_side = opposite & (dz_f > 0)
  highest = np.array(stage, dtype=np.int32, copy=True)
  highest[(highest == 0) & over_top] = 1
  highest[(highest == 1) & far_side] = 2
  out["stage"] = highest
  others = np.delete(touch, f, axis=1).all(axis=1)
  home = (np.delete(out["side"] * np.asarray(start_side, np.float64), f, axis=1) > 0).all(axis=1)
  f_touch = links[:, f, 1] | links[:, f, 2]  # the middle or distal link, not the proximal one
  below = dz_f > radius[0, f]  # the tip's surface below the upper surface
  desired = (others & home & (f_touch != 0) & (out["order_ok"] == 1) & opposite & below).astype(np.int32)
  out["desired"] = desired
  now = np.where(over_top, 1, np.where(far_side & (highest >= 1), np.where(desired == 1, 3, 2), 0))
  out["stage_out"] = now.astype(np.int32)
  return out


# ----------------------------------------------------------------------------- reward

def roll_pitch(obj_mat: np.ndarray, init_mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """From the relative rotation Q = R_init^T R (R = R_init Q): the initial up axis seen in
  the current frame is Q's last row; roll about x, pitch about y."""
  q = np.einsum("...ji,...jk->...ik", init_mat, obj_mat)
  u = q[..., 2, :]
  return np.arctan2(u[..., 1], u[..., 2]), np.arctan2(-u[..., 0], u[..., 2])


def reward(params: dict, crossing_finger, obj_pos, obj_mat, init_pos, init_mat, stage_out, dplane, dtop, dx, theta,
           touch, finger_force, tips):
  """Per world (tips [w, 4, 3]: the fingertips T, I, M, R in the world): reward, weighted terms [w, 10],
  terminated, cause, success, and the continuous quantities behind the termination tests (for boundary
  screening)."""
  P = params
  f = crossing_finger
  s = np.asarray(stage_out)
  nw = s.shape[0]
  k = P["det_to_face"]  # 1: the distance to the top face; 0: d^z_F
  paid = s <= P["det_max_stage"]  # until the crossover is done, by default
  r_det = np.where(paid, -(1.0 - k) * dplane[:, f] - k * dtop[:, f], 0.0)
  # c_release: a bonus for each step F is off the object while r_det is paid
  release = np.where(paid & (np.asarray(touch)[:, f] == 0), P["c_release"], 0.0)
  r_x = np.select([s == 0, s == 1], [0.0, P["c_X1"]], P["c_X1"] + P["c_X2"])
  r_att = np.select([s < 2, s == 2], [0.0, -dx[:, f]], -dx[:, f] + P["c_att"])
  others = [g for g in range(4) if g != f]
  # the fingers that must hold the object: all but F until F spans below the upper surface
  theta_sum = np.where(s >= 2, theta.sum(axis=1), theta[:, others].sum(axis=1))
  r_dir = -theta_sum
  # the termination's sum: theta_F joins it from stage angle_term_stage on
  theta_held = np.where(s >= P["angle_term_stage"], theta.sum(axis=1), theta[:, others].sum(axis=1))
  roll, pitch = roll_pitch(obj_mat, init_mat)
  if P["rot_from_grasp"]:  # the tilt from the grasp's up axis, by angles of its components in the object frame
    up = np.einsum("wji,j->wi", np.asarray(obj_mat), GRASP_UP)
    r_rot = -(np.abs(np.arctan2(up[:, 1], up[:, 2])) + np.abs(np.arctan2(-up[:, 0], up[:, 2])))
  else:
    r_rot = -(np.abs(roll) + np.abs(pitch))
  disp = np.linalg.norm(obj_pos - init_pos, axis=1)
  r_pos = -np.linalg.norm(obj_pos - GRASP_POS, axis=1) if P["pos_from_grasp"] else -disp
  # r_yaw: from stage yaw_min_stage on, how much nearer yaw_target the heading of the object's x axis has come
  # since the start
  def heading_error(mat):
    d = np.arctan2(mat[:, 1, 0], mat[:, 0, 0]) - P["yaw_target"]
    return np.abs((d + np.pi) % (2 * np.pi) - np.pi)
  r_yaw = np.where(s >= P["yaw_min_stage"],
                   heading_error(np.asarray(init_mat, float)) - heading_error(np.asarray(obj_mat, float)), 0.0)
  # r_load: once F is attached, the normal force of the next primitive's finger (none where next_finger < 0)
  lf = int(P["next_finger"])
  r_load = np.where(s == 3, -finger_force[:, lf], 0.0) if lf >= 0 else np.zeros(nw)
  # r_span: once F is attached, with L lifted, how far along y the lone finger of the three that stay (alone on
  # its side) lies outside the span of the two opposite it, and the object's centre outside the span of the
  # three, shrunk by the margin
  r_span = np.zeros(nw)
  if lf >= 0:
    for w in range(nw):
      y = [to_object_frame(tips[w, g], obj_pos[w], obj_mat[w]) for g in range(4)]
      stay = [g for g in range(4) if g != lf]
      mine = [g for g in stay if (y[g][0] >= 0) == (y[lf][0] >= 0)]
      theirs = [g for g in stay if g not in mine]
      lone = mine if len(mine) == 1 else theirs if len(theirs) == 1 else []
      if s[w] == 3:
        side, mates, c = 0.0, 0.0, P["mates_margin"]
        for g in lone:
          pair = [y[h][1] for h in stay if h != g]
          side = max(y[g][1] - max(pair), min(pair) - y[g][1], 0.0)
          mates = max(abs(y[g][1]) - c, 0.0) if c > 0.0 else 0.0
        ys = [y[g][1] for g in stay]
        centre = max(min(ys) + P["span_margin"], P["span_margin"] - max(ys), 0.0)
        gap, bonus = side + centre + mates, P["span_bonus"]
        r_span[w] = max(bonus - gap, 0.0) if bonus > 0.0 else -gap
  cause = ((disp > P["drop_distance"]).astype(np.int32) * 1 + (theta_held > P["theta1"]).astype(np.int32) * 2
           + (np.abs(roll) > P["theta2"]).astype(np.int32) * 4)
  terminated = (cause != 0).astype(np.int32)
  r_term = np.where(terminated == 1, -P["c_term"], P["c_term"])
  terms = np.stack([P["w_det"] * r_det + release, r_x, P["w_att"] * r_att, P["w_dir"] * r_dir, P["w_rot"] * r_rot,
                    P["w_pos"] * r_pos, P["w_yaw"] * r_yaw, P["w_load"] * r_load, P["w_span"] * r_span,
                    r_term], axis=1)
  assert terms.shape == (nw, 10)
  return dict(reward=terms.sum(axis=1), terms=terms, terminated=terminated, cause=cause,
              success=((s == 3) & (terminated == 0)).astype(np.int32), roll=roll, pitch=pitch, disp=disp,
              theta_sum=theta_sum, theta_held=theta_held)
