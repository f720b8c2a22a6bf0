"""The half-turn success test of a chain (docs/design.md §8), as pure NumPy over scripted or simulated
states: the object yawed 180° ± tolerance about the vertical between the chain's start and its
end, no more tilted and no further from where it started than the config allows (each primitive
bounds roll and drift from its own start only, so over four they can add up), and the initial
grasp type holds at the end (all four fingers touch, T on one large face and I, M, R on the other,
clockwise T, I, M, R seen from above). Termination on the way is the caller's to add
(apricot.eval.chain does).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class HalfTurnConfig:
  target_yaw_deg: float = 180.0
  yaw_tolerance_deg: float = 15.0
  """docs/design.md §8: the object yawed 180° ± 15° between the chain's start and its end."""
  max_tilt_deg: float = 15.0
  """The object's orientation at the end within this tilt of its orientation at the chain's
  start, yaw about the vertical aside (tilt_between; Θ2, one primitive's roll bound, over the
  whole chain)."""
  max_shift_m: float = 0.02
  """The object's centre at the end within this distance of where it was at the chain's start
  (half one primitive's drop distance)."""


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  aw, ax, ay, az = np.moveaxis(a, -1, 0)
  bw, bx, by, bz = np.moveaxis(b, -1, 0)
  return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                   aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def wrap_angle(a):
  return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def yaw_between(q_start: np.ndarray, q_end: np.ndarray) -> np.ndarray:
  """Rotation about the world vertical taking q_start to q_end (w, x, y, z), in [−π, π): the
  twist of R_end R_startᵀ about z, well defined however the object tilts on the way."""
  conj = np.asarray(q_start, float) * np.array([1.0, -1.0, -1.0, -1.0])
  rel = quat_mul(np.asarray(q_end, float), conj)
  return wrap_angle(2.0 * np.arctan2(rel[..., 3], rel[..., 0]))


def tilt_between(q_start: np.ndarray, q_end: np.ndarray) -> np.ndarray:
  """The tilt [rad] of the rotation taking q_start to q_end once its twist about the world
  vertical (yaw_between) is taken out: the angle through which R_end R_startᵀ moves the
  vertical. A pure yaw tilts nothing, however tilted the object starts."""
  conj = np.asarray(q_start, float) * np.array([1.0, -1.0, -1.0, -1.0])
  rel = quat_mul(np.asarray(q_end, float), conj)
  rel = rel / np.linalg.norm(rel, axis=-1, keepdims=True)
  zz = 1.0 - 2.0 * (rel[..., 1] ** 2 + rel[..., 2] ** 2)  # (R_rel)_zz: the vertical's cosine to itself moved
  return np.arccos(np.clip(zz, -1.0, 1.0))


def clockwise_order(tips: np.ndarray) -> np.ndarray:
  """Seen from the object's +z, the tips (…, 4, 3) in the object frame sit clockwise in the
  cyclic order T, I, M, R: the clockwise gaps T→I→M→R→T wind once (the contact-state
  kernel's test, in NumPy)."""
  ang = np.arctan2(tips[..., 1], tips[..., 0])
  gaps = (ang - np.roll(ang, -1, axis=-1)) % (2 * np.pi)
  total = gaps.sum(axis=-1)
  return (total > np.pi) & (total < 3 * np.pi)


def initial_grasp(tips: np.ndarray, touch: np.ndarray) -> np.ndarray:
  """The initial grasp type: all four fingers touch, the thumb on one large face and I, M, R
  on the other (sides = sign of the depth axis x), clockwise T, I, M, R."""
  side = np.where(tips[..., 0] >= 0.0, 1, -1)
  faces = (side[..., 0] != side[..., 1]) & (side[..., 1] == side[..., 2]) & (side[..., 2] == side[..., 3])
  return np.all(touch, axis=-1) & faces & clockwise_order(tips)


HALF_TURN_CHECKS = ("yaw", "tilt", "shift", "grasp")
"""The half-turn test's parts, in the order a report lists the ones a world fails."""


def half_turn_checks(q_start, q_end, tips, touch, cfg: HalfTurnConfig = HalfTurnConfig(), p_start=None,
                     p_end=None) -> tuple[dict[str, np.ndarray], np.ndarray]:
  """({check: passed} per world for HALF_TURN_CHECKS, yaw error [rad]) from the object quaternion
  at the start and at the end (w, x, y, z), the fingertips in the object frame at the end (n, 4,
  3, order T, I, M, R), per-finger contact at the end (n, 4) and the object's centre at the start
  and the end (n, 3; None: the shift is not judged and passes)."""
  yaw = yaw_between(q_start, q_end)
  err = np.abs(wrap_angle(yaw - math.radians(cfg.target_yaw_deg)))
  checks = {"yaw": err <= math.radians(cfg.yaw_tolerance_deg),
            "tilt": tilt_between(q_start, q_end) <= math.radians(cfg.max_tilt_deg),
            "shift": np.ones(len(err), bool),
            "grasp": initial_grasp(np.asarray(tips), np.asarray(touch, bool))}
  if p_start is not None:
    checks["shift"] = np.linalg.norm(np.asarray(p_end, float) - np.asarray(p_start, float), axis=-1) <= cfg.max_shift_m
  return checks, err


def half_turn_success(q_start, q_end, tips, touch, cfg: HalfTurnConfig = HalfTurnConfig(), p_start=None,
                      p_end=None):
  """(success, yaw error [rad]) per world: every part of half_turn_checks passed. Termination on
  the way is the caller's to add."""
  checks, err = half_turn_checks(q_start, q_end, tips, touch, cfg, p_start, p_end)
  return passes_all(checks), err


def passes_all(checks: dict[str, np.ndarray]) -> np.ndarray:
  """Per world: every part of the half-turn test (half_turn_checks) passed."""
  return np.logical_and.reduce([checks[c] for c in HALF_TURN_CHECKS])


def finger_touch(link_contacts: np.ndarray) -> np.ndarray:
  """(n, 12) per-link flags (finger f owns links 3f..3f+2) → (n, 4) per finger."""
  return np.asarray(link_contacts).reshape(-1, 4, 3).any(axis=-1)


def tips_in_object_frame(mjm, tip_sites, object_qpos: int, qpos: np.ndarray) -> np.ndarray:
  """Fingertip sites in the object's body frame for each state (n, nq) → (n, 4, 3). The hand
  is welded to the world, so its kinematics do not depend on the world's object shape."""

  d = mujoco.MjData(mjm)
  out = np.full((len(qpos), 4, 3), np.nan)
  rot = np.zeros(9)
  for w, q in enumerate(qpos):
    if not np.all(np.isfinite(q)):
      continue
    d.qpos[:] = q
    mujoco.mj_kinematics(mjm, d)
    quat = q[object_qpos + 3:object_qpos + 7]
    mujoco.mju_quat2Mat(rot, quat / np.linalg.norm(quat))
    out[w] = (d.site_xpos[tip_sites] - q[object_qpos:object_qpos + 3]) @ rot.reshape(3, 3)
  return out
