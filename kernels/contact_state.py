"""Contact-state of the hand on the object (docs/design.md §5): per-finger geometry, per-link
contact flags, and the crossing finger's progress through detach → crossover → attach.

Fingers are 0..3 = T, I, M, R; finger f owns links 3f + k (k = 0 proximal, 1 middle,
2 distal), 12 links. All geometry is taken in the object frame: x = depth (thin axis),
y = width (long axis), z = up, upper surface z = a3; r_f is finger f's tip radius.

Per finger f (arrays [world, 4]):
  side    +1 if the tip's x >= 0, else -1 (the mid-plane x = 0 counts as +1, so start
          sides are always ±1).
  dz      a3 - tip z: positive while the tip's centre is below the upper surface.
  dplane  max(|dz| - r_f, 0): the distance from the plane of the upper surface to the tip's
          surface (the reward's d^z_F); 0 while the tip sphere cuts the plane.
  dtop    distance from the tip's centre to the top face {z = a3, (x, y) inside the top
          outline} (top_face_distance); 0 only on the face itself.
  dx      sq_signed_distance(tip) - r_f: the gap between the fingertip's end sphere and the
          surface (negative when penetrating).
  theta   angle [rad] between the finger's pointing direction (site z axis) and the
          object's -z: 0 pointing straight down into the top, pi/2 horizontal.
  touch   1 if any of the finger's 3 links is in contact with the object.
Per world:
  order_ok   seen from above (object +z), the tips (x, y) sit clockwise in the cyclic
             order T, I, M, R. Test: the clockwise angular gaps T→I, I→M, M→R, R→T,
             each in [0, 2π), sum to 2π·k where k is how many times the cycle winds;
             the right order winds once (k = 1), any other order k >= 2, all four tips
             on one ray k = 0. We accept π < sum < 3π, which is robust to rounding.
  all_touch  all four fingers touch.
  desired    the primitive's desired contact-state (desired_contact_state): the crossing
             finger F touches with its middle or distal link, its tip is past the mid-plane
             (side_F · start_side_F < 0) and below the upper surface, measured from the tip's
             surface (dz_F > r_F); the three other fingers touch, each still on its start side
             (the graph's next node is an arrangement of sides: a finger walked around the
             object's end reaches another); order_ok.

The crossing finger's stage, from where it is now (stage_out, 0..3):
  over_top  = dz_F < 0 and the tip's (x, y) is inside the top outline,
              |x/a1|^(2/e2) + |y/a2|^(2/e2) <= 1 (the boundary counts as inside);
              or, once F has been over the top, dz_F < 0 past the mid-plane: rounding the
              far rim (the tip's centre beyond the outline, not yet below the top) is
              still over the top, so the way down the far side has no gap at stage 0.
  far_side  = side_F · start_side_F < 0 and dz_F > 0.
  stage_out = 1 if over_top; 2 if far_side and F has been over the top in this episode;
              3 if 2 and desired; else 0. A finger back on its start side is at 0 again, one
              that went around the end of the object (never over the top) never reaches 2.
The highest stage reached (`stage`, 0..2, stored across steps) only advances: 0 → 1 when
over_top, 1 → 2 when far_side. It remembers that F has been over the top, and is what the
episode logs as its progress. Strict inequalities on dz: a tip centre exactly level with the
upper surface is neither over the top nor down the far side.

finger_forces sums, per finger, the normal force of its links' contacts with the object (from
mujoco_warp's contact wrenches), for the reward's r_load.

record_start writes start_side, the initial object pose (for the reward's r_rot,
r_pos and the drop test) and the stage, for the worlds whose reset_mask != 0: stage 0 and
the tips' present sides, except for bank states part-way through a crossing, which carry
the start sides and the stage of the crossing they are taken from.
"""

import warp as wp

from apricot.kernels.superquadric import sq_signed_distance

wp.set_module_options({"enable_backward": False})

NUM_FINGERS = wp.constant(4)
LINKS_PER_FINGER = wp.constant(3)
NUM_LINKS = wp.constant(12)
FINGER_NAMES = ("T", "I", "M", "R")

STAGE_NOT_CROSSED = wp.constant(0)
STAGE_OVER_TOP = wp.constant(1)
STAGE_FAR_SIDE = wp.constant(2)
STAGE_ATTACHED = wp.constant(3)

_TWO_PI = wp.constant(6.283185307179586)
_PI = wp.constant(3.141592653589793)


@wp.func
def to_object_frame(p: wp.vec3, obj_pos: wp.vec3, obj_mat: wp.mat33) -> wp.vec3:
  """World point -> object frame (obj_mat maps object to world)."""
  return wp.transpose(obj_mat) @ (p - obj_pos)


@wp.func
def side_of(x: float) -> float:
  """Side of the depth mid-plane: +1 for x >= 0, -1 otherwise (never 0)."""
  if x >= 0.0:
    return 1.0
  return -1.0


@wp.func
def in_top_outline(x: float, y: float, a1: float, a2: float, e2: float) -> bool:
  """(x, y) inside or on the top outline |x/a1|^(2/e2) + |y/a2|^(2/e2) <= 1.

  Normalised by the larger ratio r so the powers (up to 20 for e2 = 0.1) stay in [0, 1]:
  the test becomes (2/e2) log r + log(s) <= 0 with s in [1, 2].
  """
  u = wp.abs(x) / a1
  v = wp.abs(y) / a2
  r = wp.max(u, v)
  if r == 0.0:
    return True
  p = 2.0 / e2
  s = wp.pow(u / r, p) + wp.pow(v / r, p)
  return p * wp.log(r) + wp.log(s) <= 0.0


@wp.func
def top_outline_x_edge(y: float, a1: float, a2: float, e2: float) -> float:
  """|x| of the top outline at width y: a1 max(1 - |y/a2|^(2/e2), 0)^(e2/2), 0 beyond the ends.

  |y/a2|^(2/e2) (a power of up to 20 for e2 = 0.1) is only taken for |y| < a2, where it
  lies in [0, 1)."""
  v = wp.abs(y) / a2
  if v < 1.0:
    return a1 * wp.pow(wp.max(1.0 - wp.pow(v, 2.0 / e2), 0.0), 0.5 * e2)
  return 0.0


@wp.func
def top_face_distance(p: wp.vec3, a: wp.vec3, e2: float) -> float:
  """Distance from p (object frame) to the top face {z = a3, (x, y) inside the outline}:
  sqrt((p_z - a3)^2 + g^2), with g the horizontal gap to the outline measured along the
  depth axis plus any overshoot of the long axis,
      g = sqrt(max(|x| - x_edge(y), 0)^2 + max(|y| - a2, 0)^2)   (0 inside the outline).
  g is the distance to the outline point (x_edge(y), y), or (0, ±a2) beyond the ends, so the
  result bounds the nearest-point distance from above: equal on and over the face and, for a
  box-like outline (e2 -> 0), beside the long faces (|y| <= a2); an approximation elsewhere.
  """
  x_edge = top_outline_x_edge(p[1], a[0], a[1], e2)
  gx = wp.max(wp.abs(p[0]) - x_edge, 0.0)
  gy = wp.max(wp.abs(p[1]) - a[1], 0.0)
  h = p[2] - a[2]
  return wp.sqrt(h * h + gx * gx + gy * gy)


@wp.func
def pointing_angle(site_mat: wp.mat33, obj_mat: wp.mat33) -> float:
  """Angle between the site's z axis and the object's -z; atan2 keeps it exact near 0."""
  d = wp.vec3(site_mat[0, 2], site_mat[1, 2], site_mat[2, 2])
  down = -wp.vec3(obj_mat[0, 2], obj_mat[1, 2], obj_mat[2, 2])
  return wp.atan2(wp.length(wp.cross(d, down)), wp.dot(d, down))


@wp.func
def _cw_gap(from_angle: float, to_angle: float) -> float:
  """Clockwise (seen from +z) angle from one polar angle to the next, in [0, 2π)."""
  g = from_angle - to_angle
  if g < 0.0:
    g = g + _TWO_PI
  return g


@wp.func
def clockwise_order_ok(p_t: wp.vec3, p_i: wp.vec3, p_m: wp.vec3, p_r: wp.vec3) -> int:
  """1 if, seen from above, the object-frame tips sit clockwise in the order T, I, M, R."""
  a_t = wp.atan2(p_t[1], p_t[0])
  a_i = wp.atan2(p_i[1], p_i[0])
  a_m = wp.atan2(p_m[1], p_m[0])
  a_r = wp.atan2(p_r[1], p_r[0])
  total = _cw_gap(a_t, a_i) + _cw_gap(a_i, a_m) + _cw_gap(a_m, a_r) + _cw_gap(a_r, a_t)
  if total > _PI and total < 3.0 * _PI:
    return 1
  return 0


@wp.func
def desired_contact_state(others_touch: int, others_home: int, f_touch: int, order_ok: int, side_f: float,
                          start_side_f: float, dz_f: float, radius_f: float) -> int:
  """The primitive's goal: F touches with its middle or distal link, its tip is past the
  mid-plane and wholly below the upper surface, the three other fingers touch on their start
  sides, and the fingers are in clockwise order."""
  if (others_touch != 0 and others_home != 0 and f_touch != 0 and order_ok != 0 and side_f * start_side_f < 0.0
      and dz_f > radius_f):
    return 1
  return 0


@wp.func
def crossing_progress(stage: int, over_top: bool, far_side: bool) -> int:
  """Advance the highest stage reached 0 -> 1 -> 2, one stage per condition, in order."""
  s = stage
  if s == 0 and over_top:
    s = 1
  if s == 1 and far_side:
    s = 2
  return s


@wp.func
def stage_now(progress: int, over_top: bool, far_side: bool, desired: int) -> int:
  """Where the crossing finger is now: 1 over the top, 2 down the far side after having been
  over the top, 3 there in the desired contact-state, else 0."""
  if over_top:
    return STAGE_OVER_TOP
  if far_side and progress >= STAGE_OVER_TOP:
    if desired != 0:
      return STAGE_ATTACHED
    return STAGE_FAR_SIDE
  return STAGE_NOT_CROSSED


@wp.func
def object_contact_link(geom_link: wp.array(dtype=int), object_geom: int, geom: wp.vec2i) -> int:
  """The finger link (0..11) of a contact between the object and a finger link's geom, else -1."""
  other = int(-1)
  if geom[0] == object_geom:
    other = geom[1]
  elif geom[1] == object_geom:
    other = geom[0]
  if other < 0:
    return -1
  return geom_link[other]


@wp.kernel
def _contact_flags(
  # Model:
  geom_link: wp.array(dtype=int),
  object_geom: int,
  touch_dist: float,
  # Data in:
  nacon: wp.array(dtype=int),
  contact_geom: wp.array(dtype=wp.vec2i),
  contact_worldid: wp.array(dtype=int),
  contact_dist: wp.array(dtype=float),
  # Out:
  link_contact: wp.array2d(dtype=int),
):
  """One tid per contact slot (launch over naconmax). Marks link_contact[world, link] = 1
  for object–finger-link contacts with dist <= touch_dist; the caller zeroes it first.
  Slots >= nacon[0] are stale and ignored; a NaN dist never counts. Every live slot
  counts whatever its contact type (a model with collision sensors would add SENSOR
  contacts to the same buffer)."""
  conid = wp.tid()
  if conid >= nacon[0]:
    return
  if not (contact_dist[conid] <= touch_dist):
    return
  link = object_contact_link(geom_link, object_geom, contact_geom[conid])
  if link < 0:
    return
  link_contact[contact_worldid[conid], link] = 1


def contact_flags(
  *,
  # Model:
  geom_link: wp.array,
  object_geom: int,
  touch_dist: float,
  # Data in:
  nacon: wp.array,
  contact_geom: wp.array,
  contact_worldid: wp.array,
  contact_dist: wp.array,
  # Out:
  link_contact: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Marks which finger links touch the object (link_contact must be zeroed first): the
  contact-state, the observations and the bank read these flags. One thread per contact slot."""
  wp.launch(
    _contact_flags,
    dim=contact_dist.shape[0],
    inputs=[geom_link, object_geom, touch_dist, nacon, contact_geom, contact_worldid, contact_dist],
    outputs=[link_contact],
    device=device,
  )


@wp.kernel
def _finger_forces(
  # Model:
  geom_link: wp.array(dtype=int),
  object_geom: int,
  # Data in:
  nacon: wp.array(dtype=int),
  contact_geom: wp.array(dtype=wp.vec2i),
  contact_worldid: wp.array(dtype=int),
  contact_wrench: wp.array(dtype=wp.spatial_vector),
  # Out:
  finger_force: wp.array2d(dtype=float),
):
  """One tid per contact slot (launch over naconmax). Adds the normal force [N] of each live
  object–finger-link contact (contact_wrench[c][0], in the contact frame) to
  finger_force[world, finger]; the caller zeroes it first. Stale slots (>= nacon[0]) are ignored."""
  conid = wp.tid()
  if conid >= nacon[0]:
    return
  link = object_contact_link(geom_link, object_geom, contact_geom[conid])
  if link < 0:
    return
  wp.atomic_add(finger_force, contact_worldid[conid], link // LINKS_PER_FINGER, contact_wrench[conid][0])


def finger_forces(
  *,
  # Model:
  geom_link: wp.array,
  object_geom: int,
  # Data in:
  nacon: wp.array,
  contact_geom: wp.array,
  contact_worldid: wp.array,
  contact_wrench: wp.array,
  # Out:
  finger_force: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Sums the normal force each finger presses the object with (finger_force must be zeroed
  first), from the contact wrenches of mujoco_warp.contact_force: what the reward's load term
  charges. One thread per contact slot."""
  wp.launch(
    _finger_forces,
    dim=contact_wrench.shape[0],
    inputs=[geom_link, object_geom, nacon, contact_geom, contact_worldid, contact_wrench],
    outputs=[finger_force],
    device=device,
  )


@wp.kernel
def _record_start(
  # Model:
  object_body: int,
  tip_sites: wp.array(dtype=int),
  # Data in:
  xpos: wp.array2d(dtype=wp.vec3),
  xmat: wp.array2d(dtype=wp.mat33),
  site_xpos: wp.array2d(dtype=wp.vec3),
  reset_mask: wp.array(dtype=int),
  reset_src: wp.array(dtype=int),
  bank_start_side: wp.array2d(dtype=float),
  bank_stage: wp.array(dtype=int),
  # Out:
  start_side: wp.array2d(dtype=float),
  init_pos: wp.array(dtype=wp.vec3),
  init_xmat: wp.array(dtype=wp.mat33),
  stage: wp.array(dtype=int),
):
  """One tid per world; where reset_mask != 0, records each finger's start side and the
  object's initial pose, and sets the crossing progress, from the world's bank row
  reset_src: a stored start side (±1) and stage for states part-way through a crossing,
  else (start side 0) the side where the tip is now."""
  worldid = wp.tid()
  if reset_mask[worldid] == 0:
    return
  row = reset_src[worldid]
  obj_pos = xpos[worldid, object_body]
  obj_mat = xmat[worldid, object_body]
  for f in range(NUM_FINGERS):
    stored = bank_start_side[row, f]
    if stored != 0.0:
      start_side[worldid, f] = stored
    else:
      p = to_object_frame(site_xpos[worldid, tip_sites[f]], obj_pos, obj_mat)
      start_side[worldid, f] = side_of(p[0])
  init_pos[worldid] = obj_pos
  init_xmat[worldid] = obj_mat
  stage[worldid] = bank_stage[row]


def record_start(
  *,
  # Model:
  object_body: int,
  tip_sites: wp.array,
  # Data in:
  xpos: wp.array,
  xmat: wp.array,
  site_xpos: wp.array,
  reset_mask: wp.array,
  reset_src: wp.array,
  bank_start_side: wp.array,
  bank_stage: wp.array,
  # Out:
  start_side: wp.array,
  init_pos: wp.array,
  init_xmat: wp.array,
  stage: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Records, for the worlds that restart (reset_mask != 0), what the crossing and the reward
  measure against: the start sides, the initial object pose and the stage. One thread per world."""
  wp.launch(
    _record_start,
    dim=reset_mask.shape[0],
    inputs=[object_body, tip_sites, xpos, xmat, site_xpos, reset_mask, reset_src, bank_start_side, bank_stage],
    outputs=[start_side, init_pos, init_xmat, stage],
    device=device,
  )


@wp.kernel
def _contact_state(
  # Model:
  object_body: int,
  tip_sites: wp.array(dtype=int),
  tip_radius: wp.array(dtype=float),
  crossing_finger: int,
  half_extents: wp.array(dtype=wp.vec3),
  eps: wp.array(dtype=wp.vec2),
  # Data in:
  xpos: wp.array2d(dtype=wp.vec3),
  xmat: wp.array2d(dtype=wp.mat33),
  site_xpos: wp.array2d(dtype=wp.vec3),
  site_xmat: wp.array2d(dtype=wp.mat33),
  link_contact: wp.array2d(dtype=int),
  start_side: wp.array2d(dtype=float),
  # In/out:
  stage: wp.array(dtype=int),
  # Out:
  side: wp.array2d(dtype=float),
  dz: wp.array2d(dtype=float),
  dplane: wp.array2d(dtype=float),
  dtop: wp.array2d(dtype=float),
  dx: wp.array2d(dtype=float),
  theta: wp.array2d(dtype=float),
  touch: wp.array2d(dtype=int),
  order_ok: wp.array(dtype=int),
  all_touch: wp.array(dtype=int),
  desired: wp.array(dtype=int),
  stage_out: wp.array(dtype=int),
):
  """One tid per world: per-finger side/dz/dplane/dtop/dx/theta/touch, the world's contact-state,
  and the crossing finger's stage (see the module docstring for the stage rule)."""
  worldid = wp.tid()
  obj_pos = xpos[worldid, object_body]
  obj_mat = xmat[worldid, object_body]
  a = half_extents[worldid]
  e = eps[worldid]

  every = int(1)
  for f in range(NUM_FINGERS):
    site = tip_sites[f]
    p = to_object_frame(site_xpos[worldid, site], obj_pos, obj_mat)
    side[worldid, f] = side_of(p[0])
    dz[worldid, f] = a[2] - p[2]
    dplane[worldid, f] = wp.max(wp.abs(a[2] - p[2]) - tip_radius[f], 0.0)
    dtop[worldid, f] = top_face_distance(p, a, e[1])
    dx[worldid, f] = sq_signed_distance(p, a, e[0], e[1]) - tip_radius[f]
    theta[worldid, f] = pointing_angle(site_xmat[worldid, site], obj_mat)
    t = int(0)
    for k in range(LINKS_PER_FINGER):
      if link_contact[worldid, LINKS_PER_FINGER * f + k] != 0:
        t = 1
    touch[worldid, f] = t
    if t == 0:
      every = 0
  all_touch[worldid] = every

  p_t = to_object_frame(site_xpos[worldid, tip_sites[0]], obj_pos, obj_mat)
  p_i = to_object_frame(site_xpos[worldid, tip_sites[1]], obj_pos, obj_mat)
  p_m = to_object_frame(site_xpos[worldid, tip_sites[2]], obj_pos, obj_mat)
  p_r = to_object_frame(site_xpos[worldid, tip_sites[3]], obj_pos, obj_mat)
  ok = clockwise_order_ok(p_t, p_i, p_m, p_r)
  order_ok[worldid] = ok

  fing = crossing_finger
  p_f = to_object_frame(site_xpos[worldid, tip_sites[fing]], obj_pos, obj_mat)
  side_f = side_of(p_f[0])
  start_f = start_side[worldid, fing]
  dz_f = a[2] - p_f[2]
  rounding = stage[worldid] >= STAGE_OVER_TOP and side_f * start_f < 0.0
  over_top = dz_f < 0.0 and (in_top_outline(p_f[0], p_f[1], a[0], a[1], e[1]) or rounding)
  far_side = side_f * start_f < 0.0 and dz_f > 0.0
  progress = crossing_progress(stage[worldid], over_top, far_side)
  stage[worldid] = progress

  others = int(1)
  home = int(1)
  for f in range(NUM_FINGERS):
    if f != fing:
      if touch[worldid, f] == 0:
        others = 0
      if side[worldid, f] * start_side[worldid, f] < 0.0:
        home = 0
  f_touch = int(0)
  if link_contact[worldid, LINKS_PER_FINGER * fing + 1] != 0 or link_contact[worldid, LINKS_PER_FINGER * fing + 2] != 0:
    f_touch = 1
  want = desired_contact_state(others, home, f_touch, ok, side_f, start_f, dz_f, tip_radius[fing])
  desired[worldid] = want
  stage_out[worldid] = stage_now(progress, over_top, far_side, want)


def contact_state(
  *,
  # Model:
  object_body: int,
  tip_sites: wp.array,
  tip_radius: wp.array,
  crossing_finger: int,
  half_extents: wp.array,
  eps: wp.array,
  # Data in:
  xpos: wp.array,
  xmat: wp.array,
  site_xpos: wp.array,
  site_xmat: wp.array,
  link_contact: wp.array,
  start_side: wp.array,
  # In/out:
  stage: wp.array,
  # Out:
  side: wp.array,
  dz: wp.array,
  dplane: wp.array,
  dtop: wp.array,
  dx: wp.array,
  theta: wp.array,
  touch: wp.array,
  order_ok: wp.array,
  all_touch: wp.array,
  desired: wp.array,
  stage_out: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """The per-finger geometry, contact-state and crossing stage that the reward, the
  termination and success are computed from (module docstring). One thread per world."""
  wp.launch(
    _contact_state,
    dim=stage.shape[0],
    inputs=[
      object_body,
      tip_sites,
      tip_radius,
      crossing_finger,
      half_extents,
      eps,
      xpos,
      xmat,
      site_xpos,
      site_xmat,
      link_contact,
      start_side,
    ],
    outputs=[stage, side, dz, dplane, dtop, dx, theta, touch, order_ok, all_touch, desired, stage_out],
    device=device,
  )
