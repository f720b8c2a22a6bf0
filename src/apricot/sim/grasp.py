"""Finding the initial precision grasp: inverse kinematics, then a cross-entropy search.

The pose is searched, not guessed (docs/design.md §3): fingertips are first placed on the object's
large faces by IK (I, M, R on +x, thumb on −x), pointing as close to straight down as each
finger reaches, then a CEM search over the 13 joint targets, run in batched MuJoCo-Warp worlds,
scores how many noisy grasps of every training shape stay held and how far the holding fingers
point from the object's −z at the end of the hold: r_dir charges that angle at every step, so
a grasp that holds but leans costs every episode.

Run `apricot grasp-search --out robots/shadow_hand_lite/grasp.json` to re-derive it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from apricot.errors import ApricotError
from apricot.sim.scene import TIP_SITES, SceneConfig, build_spec, default_hand_xml
from apricot.sim.shapes import ALL_SHAPES, SHAPE_SETS
from apricot.sim.worlds import Sim, SimConfig


GRASP_FILE = default_hand_xml().with_name("grasp.json")
GRASP_VERSION = 2
"""2: searched for an upright grasp (pointing angles in the objective). Files without a
version were searched for holding only and point the fingers far from −z."""


@dataclasses.dataclass
class Grasp:
  """The keyframe: one set of joint targets for every shape, and where each shape starts.

  ctrl squeezes a little past contact for the thinnest shape; start_qpos[i] is the hand at
  first contact with shape i (ALL_SHAPES order), from which the targets close the grasp.
  """

  ctrl: np.ndarray  # (nu,)
  object_pos: np.ndarray  # (3,)
  start_qpos: np.ndarray  # (nshape, nhand)

  def to_json(self) -> dict:
    return {"version": GRASP_VERSION,
            **{k: np.asarray(v).round(6).tolist() for k, v in dataclasses.asdict(self).items()}}

  @classmethod
  def from_json(cls, data: dict) -> "Grasp":
    return cls(**{k: np.asarray(data[k], dtype=np.float64) for k in ("ctrl", "object_pos", "start_qpos")})


def load_grasp(path: str | Path = GRASP_FILE) -> Grasp:
  path = Path(path)
  if not path.is_file():
    raise ApricotError(f"grasp file not found: {path}")
  try:
    data = json.loads(path.read_text())
  except ValueError as exc:
    raise ApricotError(f"grasp file {path} is malformed: {exc}") from None
  version = data.get("version") if isinstance(data, dict) else None
  if version != GRASP_VERSION:
    made = "before the upright grasp search" if version is None else f"with grasp version {version}"
    raise ApricotError(f"grasp file {path} is out of date (made {made}; this apricot reads version "
                       f"{GRASP_VERSION}); rebuild it with `apricot grasp-search --out {path}`")
  try:
    return Grasp.from_json(data)
  except (ValueError, KeyError, TypeError) as exc:
    raise ApricotError(f"grasp file {path} is malformed: {exc}") from None


def ctrl_from_qpos(m: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
  """Actuator targets that hold the given joint angles (tendon targets = J1 + J2)."""
  d = mujoco.MjData(m)
  d.qpos[:] = qpos
  mujoco.mj_fwdPosition(m, d)
  return d.actuator_length.copy()


def _ik(m, d, site: str, joints: list[str], target, down_weight: float, iters: int = 300,
        coupled: tuple[str, str] | None = None, pos_weight=(1.0, 1.0, 1.0)):
  """Damped least squares for a tip position and a downward pointing direction; returns the
  weighted residual.

  `coupled` = (J2, J1) moves both by the same amount, as the J0 tendon commands them.
  `pos_weight` weighs the x, y, z position errors: a small z weight lets the tip slide up or
  down the face where that points the finger closer to straight down.
  """
  sid = m.site(site).id
  adr = [m.joint(j).qposadr[0] for j in joints]
  dof = [m.joint(j).dofadr[0] for j in joints]
  lo = np.array([m.jnt_range[m.joint(j).id][0] for j in joints])
  hi = np.array([m.jnt_range[m.joint(j).id][1] for j in joints])
  basis = np.eye(len(joints))
  if coupled:
    i, k = joints.index(coupled[0]), joints.index(coupled[1])
    basis[:, i] += basis[:, k]
    basis = np.delete(basis, k, axis=1)
  w = np.asarray(pos_weight, dtype=np.float64)
  jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
  for _ in range(iters):
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_jacSite(m, d, jp, jr, sid)
    e_p = np.asarray(target) - d.site_xpos[sid]
    e_r = np.cross(d.site_xmat[sid].reshape(3, 3)[:, 2], (0.0, 0.0, -1.0))
    jac = np.vstack([w[:, None] * jp[:, dof], down_weight * jr[:, dof]]) @ basis
    err = np.concatenate([w * e_p, down_weight * e_r])
    step = basis @ np.linalg.solve(jac.T @ jac + 1e-5 * np.eye(jac.shape[1]), jac.T @ err)
    d.qpos[adr] = np.clip(d.qpos[adr] + 0.5 * step, lo, hi)
  mujoco.mj_kinematics(m, d)
  e_p = np.asarray(target) - d.site_xpos[sid]
  e_r = np.cross(d.site_xmat[sid].reshape(3, 3)[:, 2], (0.0, 0.0, -1.0))
  return float(np.linalg.norm(np.concatenate([w * e_p, down_weight * e_r])))


DOWN_WEIGHT = 0.1
"""IK weight of the pointing error [m/rad]: 1 rad off −z costs like 10 cm of position error
at unit weight, so the fingers arrive pointing down (r_dir charges every degree, §5)."""
HEIGHT_WEIGHT = 0.2
"""IK weight of the tip's height error: the height on the face is a preference, the depth is not."""
DEPTH_WEIGHT = 4.0
"""IK weight of the tip's error across the face: a first-contact pose must touch, not hover."""
THUMB_WEIGHT = (4.0, 0.5, 0.5, 0.03)
"""The thumb's x, y, z and pointing weights: its 4 joints cannot point it straight down on the
face, so depth comes first and the spot on the face gives way to pointing."""


def contact_pose(m: mujoco.MjModel, object_pos, depth: float, below_top: float = 0.012,
                 thumb_dy: float = 0.005, down_weight: float = DOWN_WEIGHT,
                 height_weight: float = HEIGHT_WEIGHT, thumb_weight=THUMB_WEIGHT) -> np.ndarray:
  """Hand qpos with I, M, R tips on the +x face and the thumb tip on the −x face, every
  finger pointing as close to straight down as its reach allows (`down_weight` and
  `height_weight` for I, M, R; `thumb_weight` = the thumb's x, y, z and pointing weights)."""
  d = mujoco.MjData(m)
  d.qpos[:] = m.qpos0
  d.qpos[m.joint("THJ5").qposadr[0]] = 1.0
  d.qpos[m.joint("THJ4").qposadr[0]] = 1.1
  x0, y0, z0 = object_pos
  z = z0 + ALL_SHAPES[0].height / 2 - below_top
  weight = (DEPTH_WEIGHT, 1.0, height_weight)
  for finger in ("ff", "mf", "rf"):
    sid = m.site(f"{finger}tip").id
    mujoco.mj_kinematics(m, d)
    y = d.site_xpos[sid][1]
    radius = m.geom_size[m.geom(f"{finger}distal").id][0]
    up = finger.upper()
    _ik(m, d, f"{finger}tip", [f"{up}J3", f"{up}J2", f"{up}J1"], (x0 + depth / 2 + radius, y, z), down_weight,
        coupled=(f"{up}J2", f"{up}J1"), pos_weight=weight)
  radius = m.geom_size[m.geom("thdistal").id][0]
  target = np.array((x0 - depth / 2 - radius, y0 + thumb_dy, z))
  joints = ["THJ5", "THJ4", "THJ2", "THJ1"]
  adr = [m.joint(j).qposadr[0] for j in joints]
  best, best_cost = None, np.inf
  for q in _seed_from_samples(m, d, "thtip", joints, target):
    d.qpos[adr] = q
    cost = _ik(m, d, "thtip", joints, target, thumb_weight[3], pos_weight=thumb_weight[:3])
    if cost < best_cost:
      best, best_cost = d.qpos[adr].copy(), cost
  d.qpos[adr] = best
  return d.qpos.copy()


def _seed_from_samples(m, d, site: str, joints: list[str], target, n: int = 4000, keep: int = 6,
                       tilt_weight: float = 0.05, seed: int = 0) -> np.ndarray:
  """IK starts: the `keep` best of random joint samples, by distance plus `tilt_weight` [m/rad]
  times θ. The thumb's workspace is curved enough that a fixed start lands in the wrong
  branch, and the upright branch is narrow, so several starts are refined and the best kept."""
  adr = [m.joint(j).qposadr[0] for j in joints]
  rng = np.random.default_rng(seed)
  ranges = np.array([m.jnt_range[m.joint(j).id] for j in joints])
  samples = rng.uniform(ranges[:, 0], ranges[:, 1], (n, len(joints)))
  sid = m.site(site).id
  err = np.empty(n)
  for i, q in enumerate(samples):
    d.qpos[adr] = q
    mujoco.mj_kinematics(m, d)
    tilt = np.arccos(np.clip(-d.site_xmat[sid][8], -1.0, 1.0))
    err[i] = np.linalg.norm(d.site_xpos[sid] - target) + tilt_weight * tilt
  return samples[np.argsort(err)[:keep]]


CLOSE_STEPS = 24
"""Physics steps over which the targets ramp from first contact to the squeeze."""
GRAVITY_STEPS = 24
"""Physics steps over which gravity ramps in, after the close."""


def close_schedule(step: int) -> tuple[float, float]:
  """(fraction of the squeeze commanded, fraction of gravity) at a physics step of the settle."""
  return min(1.0, step / CLOSE_STEPS), min(1.0, max(0.0, (step - CLOSE_STEPS) / GRAVITY_STEPS))


@dataclasses.dataclass(frozen=True)
class HoldCriteria:
  max_drop: float = 0.01
  """The object moved less than this during the hold [m]."""
  max_tilt: float = np.radians(10.0)
  """The object tilted less than this [rad]."""


@dataclasses.dataclass(frozen=True)
class HoldResult:
  held: np.ndarray  # (n,) bool: every criterion met
  drop: np.ndarray  # (n,) object displacement during the hold [m]
  tilt: np.ndarray  # (n,) object tilt [rad]
  fingers: np.ndarray  # (n, 4) bool: T, I, M, R touch the object at the end
  theta: np.ndarray  # (n, 4) pointing angles θ of T, I, M, R at the end [rad] (nan if not finite)


def tilt_angle(quat: np.ndarray) -> np.ndarray:
  """Angle between the body z axis and the world z axis for (w, x, y, z) quaternions."""
  q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
  cos = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
  return np.arccos(np.clip(cos, -1.0, 1.0))


def pointing_angles(mjm: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
  """θ_f of T, I, M, R for each state (n, nq) → (n, 4) [rad]: the angle between the tip site's
  z axis and the object's −z (`pointing_angle` of the contact-state kernel), by host
  kinematics. The hand is welded to the world, so the object's shape does not enter."""
  d = mujoco.MjData(mjm)
  oq = mjm.nq - 7
  sites = [mjm.site(s).id for s in TIP_SITES]
  out = np.full((len(qpos), len(sites)), np.nan)
  rot = np.zeros(9)
  for w, q in enumerate(np.asarray(qpos, dtype=np.float64)):
    if not np.all(np.isfinite(q)):
      continue
    d.qpos[:] = q
    mujoco.mj_kinematics(mjm, d)
    quat = q[oq + 3:oq + 7]
    mujoco.mju_quat2Mat(rot, quat / np.linalg.norm(quat))
    down = -rot.reshape(3, 3)[:, 2]
    axes = d.site_xmat[sites].reshape(-1, 3, 3)[:, :, 2]
    out[w] = np.arctan2(np.linalg.norm(np.cross(axes, down), axis=1), axes @ down)
  return out


def settle_and_hold(sim, qpos: np.ndarray, target: np.ndarray, control_iters: int,
                    criteria: HoldCriteria = HoldCriteria()) -> HoldResult:
  """In every world: close from `qpos` (first contact) onto `target`, ramp gravity in, then
  hold `control_iters` control steps under constant targets; report which grasps held."""

  dev, oq = sim.torch_device, sim.object_qpos
  first = np.stack([ctrl_from_qpos(sim.mjm, q) for q in qpos])
  first_t = torch.as_tensor(first, dtype=torch.float32, device=dev)
  target_t = torch.as_tensor(target, dtype=torch.float32, device=dev)
  sim.qpos.copy_(torch.as_tensor(qpos, dtype=torch.float32, device=dev))
  sim.qvel.zero_()
  gravity = sim.mjm.opt.gravity.astype(np.float32)
  with wp.ScopedDevice(sim.device):
    for step in range(CLOSE_STEPS + GRAVITY_STEPS + 1):
      a, g = close_schedule(step)
      sim.ctrl.copy_((1 - a) * first_t + a * target_t)
      sim.model.opt.gravity.assign(np.array([g * gravity], dtype=np.float32))
      mjw.step(sim.model, sim.data)
  start = sim.qpos[:, oq:oq + 3].cpu().numpy()
  for _ in range(control_iters):
    sim.step()
  sim.synchronize()
  q = sim.qpos.cpu().numpy().astype(np.float64)
  drop = np.linalg.norm(q[:, oq:oq + 3] - start, axis=1)
  tilt = tilt_angle(q[:, oq + 3:oq + 7])
  fingers = sim.contacts.cpu().numpy().reshape(len(q), 4, 3).any(axis=2)
  finite = np.isfinite(q).all(axis=1) & np.isfinite(sim.qvel.cpu().numpy()).all(axis=1)
  held = finite & (drop < criteria.max_drop) & (tilt < criteria.max_tilt) & fingers.all(axis=1)
  return HoldResult(held=held, drop=np.where(finite, drop, np.inf), tilt=tilt, fingers=fingers,
                    theta=pointing_angles(sim.mjm, q))


def noisy_starts(grasp: Grasp, sim, world_shapes: np.ndarray, rng, pos_noise: float, yaw_noise: float):
  """Start states: each world's first-contact hand pose, the object at the grasp position
  with uniform noise on its position and yaw."""
  n, nh, oq = len(world_shapes), sim.nhand, sim.object_qpos
  qpos = np.tile(sim.mjm.qpos0, (n, 1))
  qpos[:, :nh] = grasp.start_qpos[world_shapes]
  qpos[:, oq:oq + 3] = grasp.object_pos + rng.uniform(-pos_noise, pos_noise, (n, 3))
  yaw = rng.uniform(-yaw_noise, yaw_noise, n)
  qpos[:, oq + 3:oq + 7] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
  return qpos


OBJECT_POS = (0.0045, 0.015, -0.032)
"""Object centre at the grasp [m]: 13 mm further towards the thumb and 4 mm lower than the
scene's default, where the thumb reaches the −x face within 12–16° of −z (at the default it
cannot get below 22–35°) while I, M, R still reach the +x face pointing straight down."""


def _contact_poses(m, obj) -> np.ndarray:
  """First-contact hand poses for every shape (ALL_SHAPES order); the pose depends on the depth only."""
  poses = {}
  for s in ALL_SHAPES:
    if s.depth not in poses:
      poses[s.depth] = contact_pose(m, obj, s.depth)[: m.nq - 7]
  return np.stack([poses[s.depth] for s in ALL_SHAPES])


def search(iterations: int = 8, population: int = 24, repeats: int = 3, seed: int = 0,
           squeeze: float = 0.005, device: str | None = None, pos_noise: float = 0.002,
           yaw_noise: float = np.radians(3.0), ctrl_noise: float = 0.05, init: Grasp | None = None,
           object_pos=OBJECT_POS, angle_weight: float = 0.5, std: float = 0.05, log=print) -> Grasp:
  """CEM over the 13 joint targets, every candidate tried on every training shape under
  noise in parallel worlds. The score pays for holding (the fraction held plus half the worst
  shape's) and charges `angle_weight` per radian of the holding fingers' mean Σθ (T, I, M, R,
  over the grasps that held), so that the grasp is upright as well as held: r_dir charges
  every degree at every step (docs/design.md §5)."""
  spec = build_spec(SceneConfig())
  m0 = spec.compile()
  obj = np.array(object_pos, dtype=np.float64)
  train = np.array([ALL_SHAPES.index(s) for s in SHAPE_SETS["train"]])
  start = _contact_poses(m0, obj)
  thinnest = min(s.depth for s in SHAPE_SETS["train"])
  base = ctrl_from_qpos(m0, contact_pose(m0, obj, thinnest - 2 * squeeze))
  lo, hi = m0.actuator_ctrlrange[:, 0], m0.actuator_ctrlrange[:, 1]
  per = len(train) * repeats
  world_shapes = np.tile(np.repeat(train, repeats), population)
  sim = Sim(SimConfig(num_envs=population * per, device=device, seed=seed), world_shapes=world_shapes)
  rng = np.random.default_rng(seed)
  draft = Grasp(ctrl=base, object_pos=obj, start_qpos=start)
  mean = np.zeros(m0.nu) if init is None else init.ctrl - base
  sigma = np.full(m0.nu, std)
  best, best_score = mean.copy(), -np.inf
  for it in range(iterations):
    thetas = mean + sigma * rng.standard_normal((population, m0.nu))
    thetas[0] = best
    target = np.clip(base + np.repeat(thetas, per, axis=0)
                     + rng.uniform(-ctrl_noise, ctrl_noise, (len(world_shapes), m0.nu)), lo, hi)
    qpos = noisy_starts(draft, sim, world_shapes, rng, pos_noise, yaw_noise)
    r = settle_and_hold(sim, qpos, target, control_iters=50)
    held = r.held.reshape(population, per)
    worst_shape = r.held.reshape(population, len(train), repeats).mean(axis=2).min(axis=1)
    angle = np.where(r.held, r.theta.sum(axis=1), 0.0).reshape(population, per).sum(axis=1)
    angle = np.where(held.any(axis=1), angle / np.maximum(held.sum(axis=1), 1), 2 * np.pi)
    scores = held.mean(axis=1) + 0.5 * worst_shape - angle_weight * angle
    elite = thetas[np.argsort(scores)[-max(3, population // 6):]]
    mean, sigma = elite.mean(0), 0.7 * sigma + 0.3 * elite.std(0)
    i = int(np.argmax(scores))
    if scores[i] > best_score:
      best_score, best = scores[i], thetas[i].copy()
      best_stats = (held[i].mean(), worst_shape[i], np.degrees(angle[i]))
    log(f"grasp search {it + 1}/{iterations}: best {best_score:.3f} (held {best_stats[0]:.2f}, worst shape "
        f"{best_stats[1]:.2f}, mean sum of theta {best_stats[2]:.1f} deg), population mean {scores.mean():.3f}")
  return Grasp(ctrl=np.clip(base + best, lo, hi), object_pos=obj, start_qpos=start)
