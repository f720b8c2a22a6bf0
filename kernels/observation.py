"""Observation assembly (docs/design.md §6), one tid per world.

Proprioceptive frame o_t (what a real hand measures), FRAME_DIM = 2·nu + nhand:
    [commanded targets q_t (nu) | measured joints q̂_t + U[−noise, noise] (nhand) | a_{t−1} (nu)]
kept in a per-world history of H frames, oldest first; a world that restarts gets its first
frame copied into the whole history.
Privileged h_t (teacher only), PRIV_DIM = 25:
    [object position − grasp position (3) | object quaternion w,x,y,z (4) |
     superquadric a1, a2, a3, ε1, ε2 (5) | object friction (1) | contacts per finger link (12)]
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

PRIV_DIM = 25
PRIV_TERMS = {"position": (0, 3), "orientation": (3, 7), "shape": (7, 12), "friction": (12, 13), "contacts": (13, 25)}
"""h_t's terms by name: index range [start, stop) of each."""


@wp.kernel
def _observe(
  # Model:
  nhand: int,
  object_body: int,
  object_geom: int,
  joint_noise: float,
  seed: int,
  grasp_pos: wp.vec3,
  half_extents: wp.array(dtype=wp.vec3),
  eps: wp.array(dtype=wp.vec2),
  geom_friction: wp.array2d(dtype=wp.vec3),
  # Data in:
  ctrl: wp.array2d(dtype=float),
  qpos: wp.array2d(dtype=float),
  last_action: wp.array2d(dtype=float),
  xpos: wp.array2d(dtype=wp.vec3),
  xquat: wp.array2d(dtype=wp.quat),
  link_contact: wp.array2d(dtype=int),
  restart: wp.array(dtype=int),
  counter: wp.array(dtype=int),
  # Out:
  history: wp.array3d(dtype=float),
  privileged: wp.array2d(dtype=float),
):
  w = wp.tid()
  nu = ctrl.shape[1]
  hist = history.shape[1]
  dim = history.shape[2]
  last = hist - 1
  for k in range(last):  # shift the history one frame towards the past
    for i in range(dim):
      history[w, k, i] = history[w, k + 1, i]
  state = wp.rand_init(seed, counter[0] * ctrl.shape[0] + w)
  for i in range(nu):
    history[w, last, i] = ctrl[w, i]
    history[w, last, nu + nhand + i] = last_action[w, i]
  for j in range(nhand):
    history[w, last, nu + j] = qpos[w, j] + joint_noise * (2.0 * wp.randf(state) - 1.0)
  if restart[w] != 0:
    for k in range(last):
      for i in range(dim):
        history[w, k, i] = history[w, last, i]

  p = xpos[w, object_body] - grasp_pos
  q = xquat[w, object_body]  # MuJoCo order w, x, y, z
  a = half_extents[w]
  e = eps[w]
  privileged[w, 0] = p[0]
  privileged[w, 1] = p[1]
  privileged[w, 2] = p[2]
  for i in range(4):
    privileged[w, 3 + i] = q[i]
  privileged[w, 7] = a[0]
  privileged[w, 8] = a[1]
  privileged[w, 9] = a[2]
  privileged[w, 10] = e[0]
  privileged[w, 11] = e[1]
  privileged[w, 12] = geom_friction[w, object_geom][0]
  for i in range(12):
    privileged[w, 13 + i] = float(link_contact[w, i])


def observe(
  *,
  # Model:
  nhand: int,
  object_body: int,
  object_geom: int,
  joint_noise: float,
  seed: int,
  grasp_pos: wp.vec3,
  half_extents: wp.array,
  eps: wp.array,
  geom_friction: wp.array,
  # Data in:
  ctrl: wp.array,
  qpos: wp.array,
  last_action: wp.array,
  xpos: wp.array,
  xquat: wp.array,
  link_contact: wp.array,
  restart: wp.array,
  counter: wp.array,
  # Out:
  history: wp.array,
  privileged: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Appends this step's proprioceptive frame to each world's history (a restarted world's
  fills it) and writes the teacher's privileged state: what the policies see. One thread per
  world."""
  wp.launch(
    _observe,
    dim=history.shape[0],
    inputs=[
      nhand,
      object_body,
      object_geom,
      joint_noise,
      seed,
      grasp_pos,
      half_extents,
      eps,
      geom_friction,
      ctrl,
      qpos,
      last_action,
      xpos,
      xquat,
      link_contact,
      restart,
      counter,
    ],
    outputs=[history, privileged],
    device=device,
  )
