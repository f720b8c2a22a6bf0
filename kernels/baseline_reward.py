"""The baselines' rewards (docs/design.md §9): one policy for the whole half turn, rewarded by
object rotation instead of contact-state transitions, in place of kernels/reward.py's primitive
reward for reward_kind 'rotation'. Both track the object's yaw about the world vertical relative
to its start, unwrapped across steps (total_yaw), and succeed like the full chain: a half turn
within yaw_tolerance and the initial grasp type (every finger on the face opposite to the one it
started on, all four touching, clockwise T, I, M, R).
  kind 0, Andrychowicz-style: r = w_rot (d_{t-1} - d_t) + bonus · [success now] - c_drop · [dropped],
          d = |pi - |total_yaw||, the distance left to a half turn (either direction).
  kind 1, Hora-style:         r = w_rot clip(direction · yaw rate, ±rate_clip) - w_joint ||q_t - q_{t-1}||^2
                              - c_drop · [dropped].
Termination: the object dropped (||p - p_init|| > drop_distance), cause bit CAUSE_DROPPED (the
same bit as the primitive reward's).
"""

import warp as wp

from apricot.kernels.reward import wrap_angle

wp.set_module_options({"enable_backward": False})

CAUSE_DROPPED = wp.constant(1)
"""cause[w] bit: the object dropped (kernels/reward.py uses the same bit)."""

BASELINE_TERM_NAMES = ("rotation", "bonus", "joint_change", "drop")


@wp.struct
class RotationParams:
  kind: int
  w_rot: float
  bonus: float
  c_drop: float
  w_joint: float
  rate_clip: float
  """rad/s (Hora clips the rotation speed it rewards)."""
  direction: float
  """+1: counter-clockwise seen from above (Hora's reward is directional)."""
  yaw_tolerance: float
  drop_distance: float
  control_dt: float


ROTATION_PARAM_NAMES = ("kind", "w_rot", "bonus", "c_drop", "w_joint", "rate_clip", "direction", "yaw_tolerance",
                        "drop_distance", "control_dt")


def make_rotation_params(**values) -> RotationParams:
  unknown = sorted(set(values) - set(ROTATION_PARAM_NAMES))
  missing = sorted(set(ROTATION_PARAM_NAMES) - set(values))
  if unknown or missing:
    raise TypeError(f"RotationParams: unknown {unknown}, missing {missing}")
  p = RotationParams()
  for name in ROTATION_PARAM_NAMES:
    setattr(p, name, int(values[name]) if name == "kind" else float(values[name]))
  return p


@wp.func
def relative_yaw(obj_mat: wp.mat33, init_mat: wp.mat33) -> float:
  """Yaw of the object about the world vertical since its start: heading of its x axis."""
  a = wp.vec3(init_mat[0, 0], init_mat[1, 0], 0.0)
  b = wp.vec3(obj_mat[0, 0], obj_mat[1, 0], 0.0)
  return wp.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])


@wp.kernel
def _rotation_start(
  # Data in:
  restart: wp.array(dtype=int),
  qpos: wp.array2d(dtype=float),
  nhand: int,
  # Out:
  total_yaw: wp.array(dtype=float),
  prev_yaw: wp.array(dtype=float),
  prev_q: wp.array2d(dtype=float),
):
  """A restarting world begins its half turn from zero yaw and its current joints."""
  w = wp.tid()
  if restart[w] == 0:
    return
  total_yaw[w] = 0.0
  prev_yaw[w] = 0.0
  for j in range(nhand):
    prev_q[w, j] = qpos[w, j]


def rotation_start(
  *,
  # Data in:
  restart: wp.array,
  qpos: wp.array,
  nhand: int,
  # Out:
  total_yaw: wp.array,
  prev_yaw: wp.array,
  prev_q: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Resets the baselines' yaw and joint tracking of the restarted worlds, so that each
  episode's half turn is measured from its own start. One thread per world."""
  wp.launch(
    _rotation_start,
    dim=restart.shape[0],
    inputs=[restart, qpos, nhand],
    outputs=[total_yaw, prev_yaw, prev_q],
    device=device,
  )


@wp.kernel
def _rotation_reward(
  # Model:
  params: RotationParams,
  object_body: int,
  nhand: int,
  # Data in:
  xpos: wp.array2d(dtype=wp.vec3),
  xmat: wp.array2d(dtype=wp.mat33),
  qpos: wp.array2d(dtype=float),
  init_pos: wp.array(dtype=wp.vec3),
  init_xmat: wp.array(dtype=wp.mat33),
  side: wp.array2d(dtype=float),
  start_side: wp.array2d(dtype=float),
  all_touch: wp.array(dtype=int),
  order_ok: wp.array(dtype=int),
  # In/out:
  total_yaw: wp.array(dtype=float),
  prev_yaw: wp.array(dtype=float),
  prev_q: wp.array2d(dtype=float),
  # Out:
  reward: wp.array(dtype=float),
  terms: wp.array2d(dtype=float),
  terminated: wp.array(dtype=int),
  cause: wp.array(dtype=int),
  success: wp.array(dtype=int),
):
  """One tid per world: the baseline rewards (module docstring)."""
  w = wp.tid()
  yaw = relative_yaw(xmat[w, object_body], init_xmat[w])
  step = wrap_angle(yaw - prev_yaw[w])
  before = total_yaw[w]
  after = before + step
  total_yaw[w] = after
  prev_yaw[w] = yaw

  flipped = int(1)
  for f in range(4):
    if side[w, f] * start_side[w, f] >= 0.0:
      flipped = 0
  half_turn = wp.abs(wp.pi - wp.abs(after)) < params.yaw_tolerance
  ok_now = half_turn and flipped == 1 and all_touch[w] == 1 and order_ok[w] == 1

  change = float(0.0)
  for j in range(nhand):
    dq = qpos[w, j] - prev_q[w, j]
    change = change + dq * dq
    prev_q[w, j] = qpos[w, j]

  dropped = wp.length(xpos[w, object_body] - init_pos[w]) > params.drop_distance
  t_rot = float(0.0)
  t_bonus = float(0.0)
  t_joint = float(0.0)
  if params.kind == 0:
    t_rot = params.w_rot * (wp.abs(wp.pi - wp.abs(before)) - wp.abs(wp.pi - wp.abs(after)))
    if ok_now:
      t_bonus = params.bonus
  else:
    rate = wp.clamp(params.direction * step / params.control_dt, -params.rate_clip, params.rate_clip)
    t_rot = params.w_rot * rate
    t_joint = -params.w_joint * change
  t_drop = float(0.0)
  c = int(0)
  if dropped:
    t_drop = -params.c_drop
    c = CAUSE_DROPPED
  terms[w, 0] = t_rot
  terms[w, 1] = t_bonus
  terms[w, 2] = t_joint
  terms[w, 3] = t_drop
  reward[w] = t_rot + t_bonus + t_joint + t_drop
  cause[w] = c
  done = int(0)
  if c != 0:
    done = 1
  terminated[w] = done
  ok = int(0)
  if ok_now and done == 0:
    ok = 1
  success[w] = ok


def rotation_reward(
  *,
  # Model:
  params: RotationParams,
  object_body: int,
  nhand: int,
  # Data in:
  xpos: wp.array,
  xmat: wp.array,
  qpos: wp.array,
  init_pos: wp.array,
  init_xmat: wp.array,
  side: wp.array,
  start_side: wp.array,
  all_touch: wp.array,
  order_ok: wp.array,
  # In/out:
  total_yaw: wp.array,
  prev_yaw: wp.array,
  prev_q: wp.array,
  # Out:
  reward: wp.array,
  terms: wp.array,
  terminated: wp.array,
  cause: wp.array,
  success: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """The baselines' rotation reward, termination and success (module docstring), in place of
  the primitive reward for reward_kind 'rotation'. One thread per world."""
  wp.launch(
    _rotation_reward,
    dim=reward.shape[0],
    inputs=[params, object_body, nhand, xpos, xmat, qpos, init_pos, init_xmat, side, start_side, all_touch, order_ok],
    outputs=[total_yaw, prev_yaw, prev_q, reward, terms, terminated, cause, success],
    device=device,
  )
