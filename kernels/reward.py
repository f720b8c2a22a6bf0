"""Step-wise reward, termination and success of one action primitive (docs/design.md §5, Table II).

    r = w_det r_det + r_X + w_att r_att + w_dir r_dir + w_rot r_rot + w_pos r_pos + r_term

with F the crossing finger and s its reported stage (contact_state's stage_out):
  r_det  = -((1 - k - j) max(dz_F, 0) + k dtop_F + j dfar_F) at s <= det_max_stage
           (default 0), else 0; k = det_to_face, j = det_far_edge (both 0 by default)
                                      (detach: towards the top / top face / far rim)
           With det_potential = 1 the det term is the step's change of w_det r_det instead
           (potential-based shaping, below).
  r_X    = 0 (s = 0), c_X1 (s = 1), c_X1 + c_X2 (s >= 2)   (crossover)
  r_att  = 0 (s < 2), -dx_F (s = 2), -dx_F + c_att (s = 3)  (attach)
  r_dir  = -sum_{f != F} theta_f at s < dir_all_from_stage (default 2), else -sum_f theta_f
  r_rot  = -(|roll| + |pitch|)   relative to the initial orientation (roll_pitch)
  r_pos  = -||p - p_init||
  r_term = +c_term while alive, -c_term on the terminating step.

The paper calls d^z_F "the distance from the object's upper surface to the finger". With
det_to_face = 0 (the default of both rows) it is the height below the top, clamped at the
top, so a tip held above the top beside the object (still stage 0) earns nothing more: with
the signed height a larger w_det pays for lifting the finger high next to the object instead
of crossing. But the height alone gives no signal for moving into the footprint once above
the top, which stage 1 needs. det_to_face = 1 uses the distance to the top face itself
(contact_state's dtop, 0 only on the face): it keeps pulling the tip horizontally into the
outline, and it also stops paying for lifting far above. Values in between mix the two.

det_far_edge = 1 uses the distance to the far rim of the top face (contact_state's dfar, the
outline point opposite the finger's start side): with det_max_stage = 1 a policy trained with
the face distance laid the ring finger flat on the face on its start side and stayed there,
since on the face dtop_F is at its floor and moving on paid nothing until the tip was down
the far side. The rim distance falls along the whole crossing (up the near side, across the
top, to the far rim), and it is continuous at the near rim (no drop of r_det on entering
stage 1, as the face distance would have if it were swapped for the rim distance there).

det_potential = 1 pays w_det (r_det,t - r_det,t-1) instead of w_det r_det,t: potential-based
shaping with the potential w_det r_det (<= 0) and no discount (gamma = 1; the discounted form
differs by (1 - gamma) w_det r_det,t per step). An episode's det terms then sum to the change of
the potential from its first to its last step, so ending an episode early earns nothing from
them. With r_det paid per step, a large r_det (the distance to the far rim is 30-40 mm at the
grasp) made every step worth less than the episode's end, and the policy learnt to end its
episodes at once by rolling the object. The previous potential is kept per world in det_prev;
a restarted world's is set to RESTART_POTENTIAL (positive, which no potential is) by
restart_potential, and its first step pays 0.

The paper says r_det "becomes 0 after the crossover"; Table II as we read it ends it with
stage 0 (det_max_stage = 0). det_max_stage = 1 reads it as the whole crossover and keeps r_det
while over the top: a policy trained with det_to_face = 1 reached stage 1 by curling the ring
finger, tip about 45 mm above the top, pointing up, and stayed there, since at s = 1 nothing
penalised hovering far above the face; with det_max_stage = 1 hovering there keeps costing
w_det dtop_F until the tip goes down the far side (s = 2).

The paper sums f != F "until the finger spans the object" and all four afterwards; it says
"spans above the upper surface" for stage 1 and "spans below" for stage 2, so either stage can
be meant. dir_all_from_stage = 2 (default, Table II as we read it) adds theta_F from stage 2
on; dir_all_from_stage = 1 adds it already over the top: a policy reached stage 1 with the
crossing finger curled into the palm, pointing up (theta_F about 157 deg), and never entered
stage 2, where theta_F would join the sum (about 206 deg against theta1 = 120 deg) and end the
episode at once; with 1 the curl already costs r_dir and ends the episode over the top, so the
finger has to cross pointing down.

Termination (cause bits): 1 object dropped, ||p - p_init|| > drop_distance;
2 the pointing-angle sum of the fingers that must hold the object exceeds theta1 (by default
the same sum as r_dir: f != F at s < dir_all_from_stage, all four from that stage on: the
crossing finger has to turn away while it detaches (and, with the default, crosses), which is
no loss of grip; angle_all_from_stage = 1, 2 or 3 sets that stage for the termination alone:
with 3 the crossing finger counts only once attached, the paper's "when finger-surface contact
cannot be maintained", so that it may come down the far side still turned away, as a finger
lying across the top face is (theta_F about 90-120 deg, Sigma theta 102-137 deg against
theta1 = 120 deg in our runs), and r_dir turns it down before it attaches); 4 |roll| > theta2
(pitch only costs reward, as in the paper). All comparisons are strict: a value exactly at its
threshold is still alive. success = (s == 3) and not terminated.

terms[w, :] holds the WEIGHTED contributions in TERM_NAMES order, so that
reward[w] == sum(terms[w, :]) (the kernel adds them in that order).

Roll/pitch convention (roll_pitch): u = R^T R_init[:, 2] is the initial up axis seen in
the current object frame; roll = atan2(u_y, u_z) is the rotation about the object's
depth axis x, pitch = atan2(-u_x, u_z) the rotation about its long axis y. For
R = R_init Rx(phi), roll = phi and pitch = 0; for R = R_init Ry(psi), pitch = psi and
roll = 0; yaw (about the object's z, or the world's vertical when it starts upright)
changes neither.
"""

import math

import warp as wp


wp.set_module_options({"enable_backward": False})

TERM_NAMES = ("det", "X", "att", "dir", "rot", "pos", "term")
NUM_TERMS = wp.constant(7)

CAUSE_DROPPED = wp.constant(1)
CAUSE_FINGER_ANGLE = wp.constant(2)
CAUSE_ROLL = wp.constant(4)


@wp.struct
class RewardParams:
  c_X1: float
  c_X2: float
  c_att: float
  c_term: float
  theta1: float
  """rad: termination when the sum of the four pointing angles exceeds it."""
  theta2: float
  """rad: termination when |roll| exceeds it."""
  w_det: float
  det_to_face: float
  """0: r_det = -max(dz_F, 0) (height below the top); 1: r_det = -dtop_F (distance to the top
  face); in between, the linear mix."""
  det_far_edge: float
  """Weight j of the far-rim distance in r_det (module docstring); 0 (default) leaves r_det to
  det_to_face; det_to_face + det_far_edge must not exceed 1."""
  det_potential: float
  """0 (default): the det term is w_det r_det; 1: its change since the previous step
  (module docstring)."""
  det_max_stage: float
  """r_det is paid while the reported stage s <= det_max_stage. 0 (default, Table II as we
  read it): stage 0 only; 1: also while over the top (s = 1), so that with det_to_face = 1 a
  tip hovering high over the face keeps costing w_det dtop_F until it goes down the far side."""
  w_att: float
  w_dir: float
  dir_all_from_stage: float
  """The stage from which r_dir and the finger-angle termination count all four fingers
  (theta_F included): 2 (default, our reading of Table II) or 1 (theta_F counts already while
  over the top, so the crossing finger must cross pointing down instead of curling)."""
  angle_all_from_stage: float
  """The stage from which the finger-angle termination counts theta_F: 0 (default) follows
  dir_all_from_stage; 1, 2 or 3 sets it for the termination alone (module docstring)."""
  w_rot: float
  w_pos: float
  drop_distance: float
  """m: "object dropped" when ||p - p_init|| exceeds it."""


PARAM_NAMES = (
  "c_X1", "c_X2", "c_att", "c_term", "theta1", "theta2",
  "w_det", "det_to_face", "det_far_edge", "det_potential", "det_max_stage", "w_att", "w_dir", "dir_all_from_stage",
  "angle_all_from_stage", "w_rot", "w_pos",
  "drop_distance",
)

DEFAULT_DROP_DISTANCE = 0.04
"""m; the paper only says "the object falls from the hand": 4 cm from its start."""

TABLE_II = {
  "abc": dict(c_X1=0.1, c_X2=0.2, c_att=1.0, c_term=0.1, theta1=math.radians(120.0), theta2=math.radians(15.0),
              w_det=0.1, det_to_face=0.0, det_far_edge=0.0, det_potential=0.0,
              det_max_stage=0.0, w_att=0.1, w_dir=0.1, dir_all_from_stage=2.0, angle_all_from_stage=0.0,
              w_rot=0.1, w_pos=0.01, drop_distance=DEFAULT_DROP_DISTANCE),
  "d": dict(c_X1=0.2, c_X2=0.5, c_att=0.5, c_term=0.1, theta1=math.radians(120.0), theta2=math.radians(15.0),
            w_det=2.0, det_to_face=0.0, det_far_edge=0.0, det_potential=0.0,
            det_max_stage=0.0, w_att=1.0, w_dir=0.1, dir_all_from_stage=2.0, angle_all_from_stage=0.0,
            w_rot=0.1, w_pos=0.01, drop_distance=DEFAULT_DROP_DISTANCE),
}
"""Table II of the paper (angles converted to radians), plus our drop_distance,
det_to_face and det_far_edge (0: r_det on the height below the top), det_potential (0: r_det
paid per step), det_max_stage (0: r_det at stage 0
only), dir_all_from_stage (2: theta_F joins r_dir from stage 2) and angle_all_from_stage (0: the
termination counts theta_F from the same stage)."""


ADDED_LATER = {"det_to_face": 0.0, "det_far_edge": 0.0, "det_potential": 0.0, "det_max_stage": 0.0,
               "dir_all_from_stage": 2.0, "angle_all_from_stage": 0.0}
"""Fields that configs written before they existed (older checkpoints) lack, with the value
that gives the reward those were trained with."""


def make_params(**values: float) -> RewardParams:
  """RewardParams from all of PARAM_NAMES as keywords (angles in radians); only the fields
  of ADDED_LATER may be left out."""
  values = {**ADDED_LATER, **values}
  unknown = sorted(set(values) - set(PARAM_NAMES))
  missing = sorted(set(PARAM_NAMES) - set(values))
  if unknown or missing:
    raise TypeError(f"RewardParams: unknown {unknown}, missing {missing}; fields are {', '.join(PARAM_NAMES)}")
  p = RewardParams()
  for name in PARAM_NAMES:
    setattr(p, name, float(values[name]))
  return p


def params_abc(**overrides: float) -> RewardParams:
  """Table II, row A/B/C; keywords override single fields (angles in radians)."""
  return _row("abc", overrides)


def params_d(**overrides: float) -> RewardParams:
  """Table II, row D; keywords override single fields (angles in radians)."""
  return _row("d", overrides)


def params_for(primitive: str, **overrides: float) -> RewardParams:
  """The Table II row of a primitive 'a', 'b', 'c' or 'd' (case-insensitive)."""
  key = primitive.lower().removeprefix("primitive_")
  if key in ("a", "b", "c"):
    return params_abc(**overrides)
  if key == "d":
    return params_d(**overrides)
  raise ValueError(f"unknown primitive {primitive!r}; valid: a, b, c, d")


def params_to_dict(p: RewardParams) -> dict[str, float]:
  """Plain dict of a RewardParams (for configs and logs)."""
  return {name: float(getattr(p, name)) for name in PARAM_NAMES}


def _row(key: str, overrides: dict) -> RewardParams:
  unknown = sorted(set(overrides) - set(PARAM_NAMES))
  if unknown:
    raise TypeError(f"RewardParams has no field(s) {unknown}; fields are {', '.join(PARAM_NAMES)}")
  return make_params(**{**TABLE_II[key], **overrides})


@wp.func
def roll_pitch(obj_mat: wp.mat33, init_mat: wp.mat33) -> wp.vec2:
  """(roll, pitch) of the object relative to its initial orientation (module docstring)."""
  up0 = wp.vec3(init_mat[0, 2], init_mat[1, 2], init_mat[2, 2])
  u = wp.transpose(obj_mat) @ up0
  return wp.vec2(wp.atan2(u[1], u[2]), wp.atan2(-u[0], u[2]))


@wp.kernel
def _reward(
  # Model:
  params: RewardParams,
  crossing_finger: int,
  object_body: int,
  # Data in:
  xpos: wp.array2d(dtype=wp.vec3),
  xmat: wp.array2d(dtype=wp.mat33),
  init_pos: wp.array(dtype=wp.vec3),
  init_xmat: wp.array(dtype=wp.mat33),
  stage_out: wp.array(dtype=int),
  dz: wp.array2d(dtype=float),
  dtop: wp.array2d(dtype=float),
  dfar: wp.array2d(dtype=float),
  dx: wp.array2d(dtype=float),
  theta: wp.array2d(dtype=float),
  # In/out:
  det_prev: wp.array(dtype=float),
  # Out:
  reward: wp.array(dtype=float),
  terms: wp.array2d(dtype=float),
  terminated: wp.array(dtype=int),
  cause: wp.array(dtype=int),
  success: wp.array(dtype=int),
):
  """One tid per world: the reward, its weighted terms, termination and success."""
  worldid = wp.tid()
  s = stage_out[worldid]
  fing = crossing_finger

  r_det = float(0.0)
  if float(s) <= params.det_max_stage:
    k = params.det_to_face
    j = params.det_far_edge
    r_det = -((1.0 - k - j) * wp.max(dz[worldid, fing], 0.0) + k * dtop[worldid, fing] + j * dfar[worldid, fing])

  r_x = float(0.0)
  if s == 1:
    r_x = params.c_X1
  elif s >= 2:
    r_x = params.c_X1 + params.c_X2

  r_att = float(0.0)
  if s >= 2:
    r_att = -dx[worldid, fing]
  if s == 3:
    r_att = r_att + params.c_att

  theta_all = float(0.0)
  theta_others = float(0.0)
  for f in range(4):
    theta_all = theta_all + theta[worldid, f]
    if f != fing:
      theta_others = theta_others + theta[worldid, f]
  r_dir = -theta_others
  if float(s) >= params.dir_all_from_stage:
    r_dir = -theta_all

  obj_pos = xpos[worldid, object_body]
  rp = roll_pitch(xmat[worldid, object_body], init_xmat[worldid])
  r_rot = -(wp.abs(rp[0]) + wp.abs(rp[1]))
  disp = wp.length(obj_pos - init_pos[worldid])
  r_pos = -disp

  c = int(0)
  if disp > params.drop_distance:
    c = c | CAUSE_DROPPED
  theta_term = -r_dir
  if params.angle_all_from_stage != 0.0:
    theta_term = theta_others
    if float(s) >= params.angle_all_from_stage:
      theta_term = theta_all
  if theta_term > params.theta1:
    c = c | CAUSE_FINGER_ANGLE
  if wp.abs(rp[0]) > params.theta2:
    c = c | CAUSE_ROLL
  r_term = params.c_term
  if c != 0:
    r_term = -params.c_term

  t_det = params.w_det * r_det
  if params.det_potential != 0.0:
    prev = det_prev[worldid]
    det_prev[worldid] = t_det
    if prev > 0.0:  # the first step after a restart
      t_det = 0.0
    else:
      t_det = t_det - prev
  t_att = params.w_att * r_att
  t_dir = params.w_dir * r_dir
  t_rot = params.w_rot * r_rot
  t_pos = params.w_pos * r_pos
  terms[worldid, 0] = t_det
  terms[worldid, 1] = r_x
  terms[worldid, 2] = t_att
  terms[worldid, 3] = t_dir
  terms[worldid, 4] = t_rot
  terms[worldid, 5] = t_pos
  terms[worldid, 6] = r_term
  reward[worldid] = t_det + r_x + t_att + t_dir + t_rot + t_pos + r_term

  cause[worldid] = c
  done = int(0)
  if c != 0:
    done = 1
  terminated[worldid] = done
  ok = int(0)
  if s == 3 and done == 0:
    ok = 1
  success[worldid] = ok


def reward(
  *,
  # Model:
  params: RewardParams,
  crossing_finger: int,
  object_body: int,
  # Data in:
  xpos: wp.array,
  xmat: wp.array,
  init_pos: wp.array,
  init_xmat: wp.array,
  stage_out: wp.array,
  dz: wp.array,
  dtop: wp.array,
  dfar: wp.array,
  dx: wp.array,
  theta: wp.array,
  # In/out:
  det_prev: wp.array,
  # Out:
  reward: wp.array,
  terms: wp.array,
  terminated: wp.array,
  cause: wp.array,
  success: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """The primitive's step reward (with its weighted terms for the logs), termination and
  success, from contact_state's outputs (module docstring). One thread per world."""
  wp.launch(
    _reward,
    dim=reward.shape[0],
    inputs=[
      params,
      crossing_finger,
      object_body,
      xpos,
      xmat,
      init_pos,
      init_xmat,
      stage_out,
      dz,
      dtop,
      dfar,
      dx,
      theta,
    ],
    outputs=[det_prev, reward, terms, terminated, cause, success],
    device=device,
  )


RESTART_POTENTIAL = wp.constant(1.0)
"""det_prev of a restarted world: positive, which no potential w_det r_det (<= 0) is."""


@wp.kernel
def _restart_potential(
  # Data in:
  reset_mask: wp.array(dtype=int),
  # Out:
  det_prev: wp.array(dtype=float),
):
  """One tid per world: a restarted world's first step pays no change of potential."""
  worldid = wp.tid()
  if reset_mask[worldid] != 0:
    det_prev[worldid] = RESTART_POTENTIAL


def restart_potential(
  *,
  # Data in:
  reset_mask: wp.array,
  # Out:
  det_prev: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Marks the restarted worlds (reset_mask != 0) so that their first step pays no change of
  potential: an episode's det terms then sum to the change over that episode alone. One thread
  per world."""
  wp.launch(_restart_potential, dim=reset_mask.shape[0], inputs=[reset_mask], outputs=[det_prev], device=device)
