"""Step-wise reward, termination and success of one action primitive (docs/design.md §5, Table II).

    r = w_det r_det + r_X + w_att r_att + w_dir r_dir + w_rot r_rot + w_pos r_pos + w_yaw r_yaw + w_load r_load
        + w_span r_span + r_term

with F the crossing finger and s its stage now (contact_state's stage_out, from where the
finger is at this step: 0 not crossing, 1 over the top, 2 down the far side, 3 attached):
  r_det  = -d^z_F at s <= det_max_stage (default 1: until the crossover is done), else 0;
           d^z_F is the distance from the upper surface to the finger, taken from the tip's
           surface (contact_state's dplane). det_to_face = k mixes in the distance from the
           tip to the top face: -((1 - k) dplane_F + k dtop_F). The det term also pays
           c_release for every step F is off the object while r_det is paid (0 by default:
           not in the paper), so that a finger lets go before it lifts instead of dragging the
           object up with it; a bonus, not a cost for touching, which would make ending the
           episode pay.
  r_X    = 0 (s = 0), c_X1 (s = 1), c_X1 + c_X2 (s >= 2)       (crossover)
  r_att  = 0 (s < 2), -dx_F (s = 2), -dx_F + c_att (s = 3)      (attach)
  r_dir  = -sum_{f != F} theta_f at s < 2, -sum_f theta_f once F spans below the upper
           surface (s >= 2)
  r_rot  = -(|roll| + |pitch|)   relative to the initial orientation (roll_pitch), or with
           rot_from_grasp = 1 to GRASP_UP, the up axis of the chain's grasp in the world: the
           hand holds the object 7° tilted, and a primitive paid from its own start carries that
           tilt round with the object's heading (after a half turn it is 14° from the grasp's),
           one paid from GRASP_UP tilts it back. The roll termination stays the episode's.
  r_pos  = -||p - p_init||, or with pos_from_grasp = 1 -||p - GRASP_POS||, the object's place in the
           chain's grasp (within 3 mm of every grasp's), as r_rot from GRASP_UP: paid from its own
           start, each primitive lets the object wander some 20 mm from the grasp and none brings it
           back. The drop termination stays the episode's.
  r_yaw  = 0 (s < m), |e(ψ_init)| - |e(ψ)| (s >= m), e(ψ) = wrap(ψ - yaw_target): how much nearer
           the object's heading ψ (its x axis about the world vertical, yaw_heading) has come to
           yaw_target since the start, paid from stage m = yaw_min_stage on: 2 (READINGS), once F
           spans below the upper surface (paid before, it taught turning the object with the
           holding fingers instead of crossing), or 3, once F is attached (primitive_c's and
           primitive_d's: paid down the far side, the object was turned there instead of
           attaching); negative when it turned away. Not in the paper (w_yaw = 0 in READINGS;
           primitive_c's and primitive_d's DEFAULT_CHANGES turn it on): the paper's reward leaves
           yaw free, and its four crossings then turn the object what the attaches happen to leave,
           short of a half turn; a chain's primitive k can be paid for leaving the object at the
           grasp's heading + k · 45°.
  r_load = -N_L (s = 3), else 0: the normal force [N] the finger L = next_finger (the one the next
           primitive lifts first) presses the object with (contact_state's finger_forces),
           charged once F is attached.
  r_span = -g_L (s = 3), else 0: with L lifted, two of the three fingers that stay are on one side
           of the mid-plane and one, the lone finger, on the other (L's side-mate where L shares
           its side with one of them, as the thumb after primitive_c; the finger opposite L and
           its two side-mates, as the ring finger after primitive_b): how far [m], along the
           object's long axis y, the lone finger lies outside the span of the two opposite it
           (max(y - y_max, y_min - y, 0)), plus how far the object's centre (y = 0) lies outside
           the span of the three shrunk by span_margin (1 cm) at each end: a lone finger beyond
           the span of the two it presses against turns the object about the nearer one, and
           fingers all on one side of the centre let it tip; three on one side: the centre alone.
           With mates_margin = c > 0, also max(|y| - c, 0) for the lone finger: alone opposite
           the middle and ring fingers, the thumb presses the object against the nearer of the
           two; far from the centre, the object turns about that pinch.
           With span_bonus = B > 0, r_span = max(B - g_L, 0) (s = 3) instead: a bonus for the grasp
           handed over, never a cost of being attached; as a cost large enough to move the thumb,
           primitive_c learning from scratch stayed down the far side rather than attach (run GX1).
           r_load and r_span are not in the paper (w_load = w_span = 0 in READINGS; next_finger
           -1 pays neither). Its primitive_c ends where the index finger cannot let go: the thumb
           on the index finger's side lies some 30 mm beyond the middle and ring fingers'
           span (in the final states that primitive_d learnt from, those within it held without
           the index finger, those beyond it all rolled), and halving the index finger's force
           (r_load) does not change that; paid for the span, primitive_c ends in a grasp the
           next primitive can let go of.
  r_term = +c_term while alive, -c_term on the terminating step.
Every term is paid on the stage the finger is in now: a finger that went over the top and came
back earns c_X1 no more. The defaults are Table II's coefficients (TABLE_II) with the smallest
departures that train, DEFAULT_CHANGES: w_det = 10 per metre for rows A-C (Table II prints 0.1:
with d^z in metres that pays 0.002 per step for a fingertip 2 cm below the top, and no run
detached; 0.1 per centimetre does); for primitive_b also w_att = 10 (the thumb hovered 2 cm off
the far side under 0.1, never attaching) and angle_term_stage = 3 (below); for primitive_d,
c_term = 0.2 (under row D's 0.1 holding still from primitive_c's final states costs 0.04 per step,
and the policy learnt to end its episodes by rolling the object). Table II exactly is
`--set reward.w_det=0.1` (and `reward.w_att=0.1 reward.angle_term_stage=2` for primitive_b,
`reward.c_term=0.1` for primitive_d).

Termination (cause bits): 1 object dropped, ||p - p_init|| > drop_distance; 2 the pointing
angles of the fingers that must hold the object sum above theta1 (those of r_dir, except that
theta_F joins the sum only from stage angle_term_stage on: 2 by default, as in r_dir; 3, once F
is attached, for a finger such as the thumb that comes down the far side pointing sideways
before it turns onto the surface); 4 |roll| >
theta2 (pitch only costs reward, as in the paper). All comparisons are strict: a value exactly
at its threshold is still alive. success = (s == 3) and not terminated.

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

TERM_NAMES = ("det", "X", "att", "dir", "rot", "pos", "yaw", "load", "span", "term")
NUM_TERMS = wp.constant(10)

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
  """rad: termination when the pointing angles of the holding fingers sum above it."""
  theta2: float
  """rad: termination when |roll| exceeds it."""
  w_det: float
  det_to_face: float
  """0 (default): r_det = -d^z_F; 1: r_det = -dtop_F (distance to the top face); in between,
  the linear mix."""
  det_max_stage: float
  """r_det is paid while the stage s <= det_max_stage: 1 (default) until the crossover is done,
  the paper's "until the finger crosses over the object"; 0: before the crossover only."""
  angle_term_stage: float
  """theta_F counts towards the theta1 termination from this stage on: 2 (default), once F spans
  below the upper surface, as in r_dir; 3, once it is attached."""
  c_release: float
  """paid (in the det term) each step the crossing finger is off the object while r_det is
  paid; 0 (default) never."""
  w_att: float
  w_dir: float
  w_rot: float
  w_pos: float
  w_yaw: float
  yaw_target: float
  """rad: the heading (yaw_heading) r_yaw pays the object for nearing."""
  rot_from_grasp: float
  """0 (default): r_rot's roll and pitch from the episode's initial orientation; 1: from GRASP_UP
  (the termination's roll is the episode's either way)."""
  pos_from_grasp: float
  """0 (default): r_pos from the episode's initial position; 1: from GRASP_POS (the drop
  termination is the episode's either way)."""
  yaw_min_stage: float
  """r_yaw is paid while the stage s >= yaw_min_stage: 2 (default) once F spans below the upper
  surface; 3, once it is attached."""
  w_load: float
  """per N: the weight of r_load, the normal force of finger next_finger once F is attached."""
  w_span: float
  """per m: the weight of r_span, how far the next finger's side-mates lie outside the other side's span."""
  span_margin: float
  """m: r_span wants the object's centre this far inside the span of the fingertips that stay (1 cm)."""
  span_bonus: float
  """m: with B > 0, r_span pays w_span max(B - g_L, 0), a bonus for the grasp handed over, instead of
  charging -w_span g_L; 0 (default): the charge."""
  mates_margin: float
  """m: r_span also charges how far the tips on next_finger's side but its own lie beyond this from the
  object's centre along y; 0 (default) charges nothing for it."""
  next_finger: float
  """0..3 = T, I, M, R: the finger r_load and r_span hand the grasp over to (the next primitive's
  crossing finger); -1 none."""
  drop_distance: float
  """m: "object dropped" when ||p - p_init|| exceeds it."""


PARAM_NAMES = (
  "c_X1", "c_X2", "c_att", "c_term", "theta1", "theta2",
  "w_det", "det_to_face", "det_max_stage", "angle_term_stage", "c_release", "w_att", "w_dir", "w_rot", "w_pos",
  "w_yaw", "yaw_target", "yaw_min_stage", "rot_from_grasp", "pos_from_grasp", "w_load", "w_span", "span_margin",
  "span_bonus", "mates_margin", "next_finger", "drop_distance",
)

DEFAULT_DROP_DISTANCE = 0.04
"""m; the paper only says "the object falls from the hand": 4 cm from its start."""

TABLE_II = {
  "abc": dict(c_X1=0.1, c_X2=0.2, c_att=1.0, c_term=0.1, theta1=math.radians(120.0), theta2=math.radians(15.0),
              w_det=0.1, w_att=0.1, w_dir=0.1, w_rot=0.1, w_pos=0.01),
  "d": dict(c_X1=0.2, c_X2=0.5, c_att=0.5, c_term=0.1, theta1=math.radians(120.0), theta2=math.radians(15.0),
            w_det=2.0, w_att=1.0, w_dir=0.1, w_rot=0.1, w_pos=0.01),
}
"""Table II of the paper as printed (angles converted to radians)."""

GRASP_HEADING_DEG = -7.0
"""The heading (yaw_heading) of the object in the grasp bank the chain starts from: `apricot states`
leaves it at −7.0° ± 3.2° (seed 1, 492 grasps of the training shapes)."""


GRASP_UP = (-0.1207, 0.0017, 0.9927)
"""The object's up axis in the world in the grasp bank the chain starts from, 6.9° from the vertical
towards -x (the same 492 grasps; each within 3.6° of it, and of fresh grasps within about 5°)."""
_GRASP_UP = wp.constant(wp.vec3(*(x / math.hypot(*GRASP_UP) for x in GRASP_UP)))

GRASP_POS = (0.0061, 0.0168, -0.0373)
"""m: the object's position in the world in the same grasps, 1.9, 1.4 and 2.0 mm standard deviation in
x, y, z (each shape's mean within 3 mm of it)."""
_GRASP_POS = wp.constant(wp.vec3(*GRASP_POS))


def chain_heading(k: int) -> float:
  """rad: where primitive k (1..4) of the half turn should leave the object's heading, a quarter of
  the half turn per primitive from the grasp's."""
  return math.radians(GRASP_HEADING_DEG + 45.0 * k)


DEFAULT_CHANGES = {
  "a": {"w_det": 10.0},
  "b": {"w_det": 10.0, "w_att": 10.0, "angle_term_stage": 3.0},
  "c": {"w_det": 10.0, "c_term": 0.2, "w_yaw": 0.5, "yaw_target": chain_heading(3), "yaw_min_stage": 3.0,
        "rot_from_grasp": 1.0, "w_span": 2.0, "next_finger": 1.0},
  "d": {"c_term": 0.2, "w_yaw": 0.5, "yaw_target": chain_heading(4), "yaw_min_stage": 3.0, "rot_from_grasp": 1.0},
}
"""Each primitive's departures from its TABLE_II row and READINGS, the smallest that trains
(docs/training.md, runs 24 and 28; primitive_b: runs B6 and B7; primitive_d: run D3; primitive_c:
c_term 0.2 as primitive_d's, run C6). primitive_c and primitive_d are paid for the half turn's
third and fourth quarter headings (r_yaw; primitive_a and primitive_b, trained without it, leave
the object at +83°, on the second's): chained with them the half-turn test passes 2.5 times as
often (runs CY2 and DY1). They are paid once attached (yaw_min_stage 3): paid from stage 2 on, a
policy that had learnt primitive_c turned the object down the far side instead of attaching (runs
CF1, CF2). `--set reward.w_yaw=0` is the paper's reward."""

READINGS = {"det_to_face": 0.0, "det_max_stage": 1.0, "angle_term_stage": 2.0, "c_release": 0.0,
            "w_yaw": 0.0, "yaw_target": 0.0, "yaw_min_stage": 2.0, "rot_from_grasp": 0.0, "pos_from_grasp": 0.0,
            "w_load": 0.0, "w_span": 0.0, "span_margin": 0.01, "span_bonus": 0.0, "mates_margin": 0.0,
            "next_finger": -1.0,
            "drop_distance": DEFAULT_DROP_DISTANCE}
"""Our defaults where the paper gives no number: r_det on d^z_F, paid until the crossover is
done; theta_F in the theta1 termination as in r_dir; no bonus for letting go while detaching;
no pay for the heading (the paper's reward); the tilt from the episode's start; no charge for a
finger's load; the drop distance."""


def make_params(**values: float) -> RewardParams:
  """RewardParams from PARAM_NAMES as keywords (angles in radians); the fields of READINGS may
  be left out."""
  values = {**READINGS, **values}
  unknown = sorted(set(values) - set(PARAM_NAMES))
  missing = sorted(set(PARAM_NAMES) - set(values))
  if unknown or missing:
    raise TypeError(f"RewardParams: unknown {unknown}, missing {missing}; fields are {', '.join(PARAM_NAMES)}")
  p = RewardParams()
  for name in PARAM_NAMES:
    setattr(p, name, float(values[name]))
  return p


def task_params(primitive: str) -> RewardParams:
  """A primitive's default reward ('a' .. 'd'): its Table II row with DEFAULT_CHANGES."""
  key = primitive.lower().removeprefix("primitive_")
  return params_for(key, **DEFAULT_CHANGES[key])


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
  return make_params(**{**READINGS, **TABLE_II[key], **overrides})


@wp.func
def roll_pitch(obj_mat: wp.mat33, init_mat: wp.mat33) -> wp.vec2:
  """(roll, pitch) of the object relative to its initial orientation (module docstring)."""
  up0 = wp.vec3(init_mat[0, 2], init_mat[1, 2], init_mat[2, 2])
  u = wp.transpose(obj_mat) @ up0
  return wp.vec2(wp.atan2(u[1], u[2]), wp.atan2(-u[0], u[2]))


@wp.func
def yaw_heading(obj_mat: wp.mat33) -> float:
  """Heading of the object's x (depth) axis about the world vertical, in (-π, π]."""
  return wp.atan2(obj_mat[1, 0], obj_mat[0, 0])


@wp.func
def wrap_angle(x: float) -> float:
  return wp.atan2(wp.sin(x), wp.cos(x))


@wp.func
def heading_error(heading: float, target: float) -> float:
  """|heading - target| wrapped to [0, π]."""
  return wp.abs(wrap_angle(heading - target))


@wp.func
def span_gap(nxt: int, margin: float, mates: float, tip_sites: wp.array(dtype=int), obj_pos: wp.vec3,
             obj_mat: wp.mat33, site_xpos: wp.array2d(dtype=wp.vec3), side: wp.array2d(dtype=float),
             worldid: int) -> float:
  """r_span's g_L (module docstring): along the object's y, with finger nxt lifted, how far the
  lone finger (the one of the three that stay alone on its side of the mid-plane, contact_state's
  side) lies outside the span of the two opposite it, plus how far the object's centre lies
  outside the span of the three, shrunk by margin, and (mates > 0) how far the lone finger lies
  more than mates from the centre."""
  rot = wp.transpose(obj_mat)
  y = wp.vec4()
  mine = int(0)  # the fingers that stay on nxt's side
  rest_min, rest_max = float(1.0e9), float(-1.0e9)  # the span of the fingers that stay
  for f in range(4):
    y[f] = (rot @ (site_xpos[worldid, tip_sites[f]] - obj_pos))[1]
    if f != nxt:
      rest_min = wp.min(rest_min, y[f])
      rest_max = wp.max(rest_max, y[f])
      if side[worldid, f] == side[worldid, nxt]:
        mine = mine + 1
  lone = int(-1)
  pair_min, pair_max = float(1.0e9), float(-1.0e9)
  for f in range(4):
    if f != nxt:
      on_mine = side[worldid, f] == side[worldid, nxt]
      if (mine == 1 and on_mine) or (mine == 2 and not on_mine):
        lone = f
      else:
        pair_min = wp.min(pair_min, y[f])
        pair_max = wp.max(pair_max, y[f])
  gap = float(0.0)
  if lone >= 0:  # three on one side hold nothing against each other: no lone finger to place
    gap = wp.max(wp.max(y[lone] - pair_max, pair_min - y[lone]), 0.0)
    if mates > 0.0:  # near the centre, so that the pair shares its force
      gap = gap + wp.max(wp.abs(y[lone]) - mates, 0.0)
  # the object's centre (y = 0) at least margin inside the span of the fingers that stay
  return gap + wp.max(wp.max(rest_min + margin, margin - rest_max), 0.0)


@wp.kernel
def _reward(
  # Model:
  params: RewardParams,
  crossing_finger: int,
  object_body: int,
  tip_sites: wp.array(dtype=int),
  # Data in:
  xpos: wp.array2d(dtype=wp.vec3),
  xmat: wp.array2d(dtype=wp.mat33),
  site_xpos: wp.array2d(dtype=wp.vec3),
  init_pos: wp.array(dtype=wp.vec3),
  init_xmat: wp.array(dtype=wp.mat33),
  stage_out: wp.array(dtype=int),
  dplane: wp.array2d(dtype=float),
  dtop: wp.array2d(dtype=float),
  dx: wp.array2d(dtype=float),
  theta: wp.array2d(dtype=float),
  touch: wp.array2d(dtype=int),
  side: wp.array2d(dtype=float),
  finger_force: wp.array2d(dtype=float),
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
  release = float(0.0)
  if float(s) <= params.det_max_stage:
    k = params.det_to_face
    r_det = -((1.0 - k) * dplane[worldid, fing] + k * dtop[worldid, fing])
    if touch[worldid, fing] == 0:
      release = params.c_release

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

  theta_sum = float(0.0)
  theta_held = float(0.0)
  for f in range(4):
    if f != fing or s >= 2:
      theta_sum = theta_sum + theta[worldid, f]
    if f != fing or float(s) >= params.angle_term_stage:
      theta_held = theta_held + theta[worldid, f]
  r_dir = -theta_sum

  obj_pos = xpos[worldid, object_body]
  rp = roll_pitch(xmat[worldid, object_body], init_xmat[worldid])
  r_rot = -(wp.abs(rp[0]) + wp.abs(rp[1]))
  if params.rot_from_grasp != 0.0:
    u = wp.transpose(xmat[worldid, object_body]) @ _GRASP_UP
    r_rot = -(wp.abs(wp.atan2(u[1], u[2])) + wp.abs(wp.atan2(-u[0], u[2])))
  disp = wp.length(obj_pos - init_pos[worldid])
  r_pos = -disp
  if params.pos_from_grasp != 0.0:
    r_pos = -wp.length(obj_pos - _GRASP_POS)
  r_yaw = float(0.0)
  if float(s) >= params.yaw_min_stage:
    r_yaw = (heading_error(yaw_heading(init_xmat[worldid]), params.yaw_target)
             - heading_error(yaw_heading(xmat[worldid, object_body]), params.yaw_target))

  r_load = float(0.0)
  r_span = float(0.0)
  nxt = int(params.next_finger)
  if s == 3 and nxt >= 0 and nxt < 4:
    r_load = -finger_force[worldid, nxt]
    r_span = -span_gap(nxt, params.span_margin, params.mates_margin, tip_sites, obj_pos, xmat[worldid, object_body],
                       site_xpos, side, worldid)
    if params.span_bonus > 0.0:
      r_span = wp.max(params.span_bonus + r_span, 0.0)

  c = int(0)
  if disp > params.drop_distance:
    c = c | CAUSE_DROPPED
  if theta_held > params.theta1:
    c = c | CAUSE_FINGER_ANGLE
  if wp.abs(rp[0]) > params.theta2:
    c = c | CAUSE_ROLL
  r_term = params.c_term
  if c != 0:
    r_term = -params.c_term

  t_det = params.w_det * r_det + release
  t_att = params.w_att * r_att
  t_dir = params.w_dir * r_dir
  t_rot = params.w_rot * r_rot
  t_pos = params.w_pos * r_pos
  t_yaw = params.w_yaw * r_yaw
  t_load = params.w_load * r_load
  t_span = params.w_span * r_span
  terms[worldid, 0] = t_det
  terms[worldid, 1] = r_x
  terms[worldid, 2] = t_att
  terms[worldid, 3] = t_dir
  terms[worldid, 4] = t_rot
  terms[worldid, 5] = t_pos
  terms[worldid, 6] = t_yaw
  terms[worldid, 7] = t_load
  terms[worldid, 8] = t_span
  terms[worldid, 9] = r_term
  reward[worldid] = t_det + r_x + t_att + t_dir + t_rot + t_pos + t_yaw + t_load + t_span + r_term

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
  tip_sites: wp.array,
  # Data in:
  xpos: wp.array,
  xmat: wp.array,
  site_xpos: wp.array,
  init_pos: wp.array,
  init_xmat: wp.array,
  stage_out: wp.array,
  dplane: wp.array,
  dtop: wp.array,
  dx: wp.array,
  theta: wp.array,
  touch: wp.array,
  side: wp.array,
  finger_force: wp.array,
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
      tip_sites,
      xpos,
      xmat,
      site_xpos,
      init_pos,
      init_xmat,
      stage_out,
      dplane,
      dtop,
      dx,
      theta,
      touch,
      side,
      finger_force,
    ],
    outputs=[reward, terms, terminated, cause, success],
    device=device,
  )
