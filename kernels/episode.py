"""Per-world episode bookkeeping of the environment step, as Warp kernels (one tid per world):
actions to joint targets, episode counters and done flags, and which stored state a
finished world restarts from. Random draws use warp's per-thread RNG keyed on a step
counter held in an array, so the captured graph draws fresh numbers every replay.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

BROKEN_STATE = wp.constant(1)
"""broken[w] bit: non-finite or blown-up state."""
BROKEN_OVERFLOW = wp.constant(2)
"""broken[w] bit: a contact or constraint buffer overflowed in this world."""


@wp.kernel
def _apply_actions(
  # Model:
  action_scale: float,
  ctrl_lo: wp.array(dtype=float),
  ctrl_hi: wp.array(dtype=float),
  # Data in:
  actions: wp.array2d(dtype=float),
  # In/out:
  ctrl: wp.array2d(dtype=float),
  # Out:
  last_action: wp.array2d(dtype=float),
):
  """Δq: targets += action_scale · clip(a, −1, 1), clipped to the actuator ranges.
  A non-finite action component counts as 0, so a bad policy output cannot poison the state."""
  w = wp.tid()
  for i in range(ctrl.shape[1]):
    a = actions[w, i]
    if not wp.isfinite(a):
      a = 0.0
    a = wp.clamp(a, -1.0, 1.0)
    last_action[w, i] = a
    ctrl[w, i] = wp.clamp(ctrl[w, i] + action_scale * a, ctrl_lo[i], ctrl_hi[i])


def apply_actions(
  *,
  # Model:
  action_scale: float,
  ctrl_lo: wp.array,
  ctrl_hi: wp.array,
  # Data in:
  actions: wp.array,
  # In/out:
  ctrl: wp.array,
  # Out:
  last_action: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Turns the policy's actions into joint targets, kept within the actuator ranges and safe
  from non-finite actions; last_action feeds the next observation. One thread per world."""
  wp.launch(
    _apply_actions,
    dim=ctrl.shape[0],
    inputs=[action_scale, ctrl_lo, ctrl_hi, actions],
    outputs=[ctrl, last_action],
    device=device,
  )


@wp.func
def world_is_broken(qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float), w: int,
                    max_speed: float) -> bool:
  """Non-finite state or a speed no real hand reaches: the solver blew up in this world."""
  for i in range(qpos.shape[1]):
    if not wp.isfinite(qpos[w, i]):
      return True
  for i in range(qvel.shape[1]):
    v = qvel[w, i]
    if not wp.isfinite(v) or wp.abs(v) > max_speed:
      return True
  return False


@wp.kernel
def _episode(
  # Model:
  max_episode_length: int,
  max_speed: float,
  overflow_mask: int,
  overflow_penalty: float,
  penalty_term: int,
  seed: int,
  force_reset: int,
  world_shape: wp.array(dtype=int),
  bank_start: wp.array(dtype=int),
  bank_count: wp.array(dtype=int),
  bank_order: wp.array(dtype=int),
  archive_start: wp.array(dtype=int),
  archive_count: wp.array(dtype=int),
  archive_cdf: wp.array(dtype=float),
  archive_row: wp.array(dtype=int),
  archive_share: wp.array(dtype=float),
  # Data in:
  terminated: wp.array(dtype=int),
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  overflow: wp.array(dtype=int),
  counter: wp.array(dtype=int),
  # In/out:
  episode_length: wp.array(dtype=int),
  reward: wp.array(dtype=float),
  terms: wp.array2d(dtype=float),
  # Out:
  time_out: wp.array(dtype=int),
  done: wp.array(dtype=int),
  broken: wp.array(dtype=int),
  reset_src: wp.array(dtype=int),
):
  """Advance the episode clock; a world is done when terminated, timed out, broken (NaN or
  blown-up state) or overflowing its contact/constraint buffers (or force_reset != 0, for
  the first episode). A broken world's reward is zeroed; an overflowing world's is the
  termination penalty (-overflow_penalty, in terms[:, penalty_term]), so that a full buffer is
  no cheaper an end than a termination. Done worlds draw a stored state of their own shape to
  restart from: from the curriculum's archive with probability archive_share[0] (where it holds
  states of that shape; by weight: archive_cdf is the running sum of the weights within each
  shape's segment archive_start[s] .. + archive_count[s], rows archive_row), else uniformly from
  the task's own bank. The first episodes (force_reset) always start from the own bank."""
  w = wp.tid()
  length = episode_length[w] + 1
  bad = int(0)
  if world_is_broken(qpos, qvel, w, max_speed):
    bad = BROKEN_STATE
  if (overflow[w] & overflow_mask) != 0:
    bad = bad | BROKEN_OVERFLOW
  if bad != 0:
    # nothing computed from a broken state reaches the learner: zero reward, fresh start
    reward[w] = 0.0
    for k in range(terms.shape[1]):
      terms[w, k] = 0.0
    if bad == BROKEN_OVERFLOW:
      reward[w] = -overflow_penalty
      terms[w, penalty_term] = -overflow_penalty
  broken[w] = bad
  out = int(0)
  if length >= max_episode_length and terminated[w] == 0 and bad == 0:
    out = 1
  time_out[w] = out
  d = int(0)
  if terminated[w] != 0 or out != 0 or bad != 0 or force_reset != 0:
    d = 1
  done[w] = d
  if d != 0:
    length = 0
    s = world_shape[w]
    state = wp.rand_init(seed, counter[0] * episode_length.shape[0] + w)
    k = int(wp.randf(state) * float(bank_count[s]))
    k = wp.min(k, bank_count[s] - 1)
    row = bank_order[bank_start[s] + k]
    n = archive_count[s]
    if force_reset == 0 and n > 0:
      if wp.randf(state) < archive_share[0]:
        lo = archive_start[s]
        hi = lo + n - 1
        v = wp.randf(state) * archive_cdf[hi]
        while lo < hi:
          mid = (lo + hi) // 2
          if archive_cdf[mid] <= v:
            lo = mid + 1
          else:
            hi = mid
        row = archive_row[lo]
    reset_src[w] = row
  episode_length[w] = length


def episode(
  *,
  # Model:
  max_episode_length: int,
  max_speed: float,
  overflow_mask: int,
  overflow_penalty: float,
  penalty_term: int,
  seed: int,
  force_reset: int,
  world_shape: wp.array,
  bank_start: wp.array,
  bank_count: wp.array,
  bank_order: wp.array,
  archive_start: wp.array,
  archive_count: wp.array,
  archive_cdf: wp.array,
  archive_row: wp.array,
  archive_share: wp.array,
  # Data in:
  terminated: wp.array,
  qpos: wp.array,
  qvel: wp.array,
  overflow: wp.array,
  counter: wp.array,
  # In/out:
  episode_length: wp.array,
  reward: wp.array,
  terms: wp.array,
  # Out:
  time_out: wp.array,
  done: wp.array,
  broken: wp.array,
  reset_src: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Decides which worlds end their episode (terminated, timed out, broken or force_reset) and
  which stored state each restarts from (the own bank, or the curriculum's archive by weight),
  so that the reset needs no host. One thread per world."""
  wp.launch(
    _episode,
    dim=episode_length.shape[0],
    inputs=[
      max_episode_length,
      max_speed,
      overflow_mask,
      overflow_penalty,
      penalty_term,
      seed,
      force_reset,
      world_shape,
      bank_start,
      bank_count,
      bank_order,
      archive_start,
      archive_count,
      archive_cdf,
      archive_row,
      archive_share,
      terminated,
      qpos,
      qvel,
      overflow,
      counter,
    ],
    outputs=[episode_length, reward, terms, time_out, done, broken, reset_src],
    device=device,
  )


@wp.kernel
def _randomize_friction(
  # Model:
  object_geom: int,
  low: float,
  high: float,
  seed: int,
  # Data in:
  done: wp.array(dtype=int),
  counter: wp.array(dtype=int),
  # Out:
  geom_friction: wp.array2d(dtype=wp.vec3),
):
  """A finished world restarts with a fresh object friction ~ U[low, high]."""
  w = wp.tid()
  if done[w] == 0:
    return
  state = wp.rand_init(seed + 7919, counter[0] * done.shape[0] + w)
  f = geom_friction[w, object_geom]
  geom_friction[w, object_geom] = wp.vec3(low + (high - low) * wp.randf(state), f[1], f[2])


def randomize_friction(
  *,
  # Model:
  object_geom: int,
  low: float,
  high: float,
  seed: int,
  # Data in:
  done: wp.array,
  counter: wp.array,
  # Out:
  geom_friction: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Draws a fresh object friction for each finished world, so that every episode sees a new
  one (domain randomisation). One thread per world."""
  wp.launch(
    _randomize_friction,
    dim=done.shape[0],
    inputs=[object_geom, low, high, seed, done, counter],
    outputs=[geom_friction],
    device=device,
  )


@wp.kernel
def _advance_counter(
  # In/out:
  counter: wp.array(dtype=int),
):
  counter[0] = counter[0] + 1


def advance_counter(
  *,
  # In/out:
  counter: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Moves the random stream on by one step on the device, so that each replay of a captured
  graph draws fresh numbers."""
  wp.launch(_advance_counter, dim=1, outputs=[counter], device=device)


@wp.kernel
def _keep_final(
  # Model:
  object_geom: int,
  geom_friction: wp.array2d(dtype=wp.vec3),
  # Data in:
  done: wp.array(dtype=int),
  success: wp.array(dtype=int),
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  ctrl: wp.array2d(dtype=float),
  link_contact: wp.array2d(dtype=int),
  # Out:
  final_qpos: wp.array2d(dtype=float),
  final_qvel: wp.array2d(dtype=float),
  final_ctrl: wp.array2d(dtype=float),
  final_contacts: wp.array2d(dtype=int),
  final_success: wp.array(dtype=int),
  final_friction: wp.array(dtype=float),
):
  """Before a finished world restarts, keep its final state: the next primitive starts there."""
  w = wp.tid()
  if done[w] == 0:
    return
  for i in range(qpos.shape[1]):
    final_qpos[w, i] = qpos[w, i]
  for i in range(qvel.shape[1]):
    final_qvel[w, i] = qvel[w, i]
  for i in range(ctrl.shape[1]):
    final_ctrl[w, i] = ctrl[w, i]
  for i in range(link_contact.shape[1]):
    final_contacts[w, i] = link_contact[w, i]
  final_success[w] = success[w]
  final_friction[w] = geom_friction[w, object_geom][0]


def keep_final(
  *,
  # Model:
  object_geom: int,
  geom_friction: wp.array,
  # Data in:
  done: wp.array,
  success: wp.array,
  qpos: wp.array,
  qvel: wp.array,
  ctrl: wp.array,
  link_contact: wp.array,
  # Out:
  final_qpos: wp.array,
  final_qvel: wp.array,
  final_ctrl: wp.array,
  final_contacts: wp.array,
  final_success: wp.array,
  final_friction: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Keeps the last state of each finished world before it restarts: a chain starts the next
  primitive there. One thread per world."""
  wp.launch(
    _keep_final,
    dim=done.shape[0],
    inputs=[object_geom, geom_friction, done, success, qpos, qvel, ctrl, link_contact],
    outputs=[final_qpos, final_qvel, final_ctrl, final_contacts, final_success, final_friction],
    device=device,
  )
