"""Where a crossing finger's tip can go from a bank's grasps with only that finger's joints moving.

A kinematic check on the CPU (MuJoCo, no dynamics): a grid over the finger's joint ranges from
each chosen bank state, the rest of the hand and the object left where the state has them. It
counts the poses with the tip over the top face (at least a tip radius above it, inside the
outline) and down the far side (opposite the finger's start side, below the top, beside the long
face rather than around an end), the ones among them in which no link of the finger penetrates
the object, and of those down the far side the ones that keep the four tips clockwise T, I, M, R
(the desired contact-state's order); and how close to the object the tip gets down the far side.
It tells a crossing the policy has not found from one the hand cannot make from these grasps
without moving the others.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools

import mujoco
import numpy as np

from apricot.errors import ApricotError
from apricot.eval.halfturn import clockwise_order
from apricot.sim.bank import Bank
from apricot.sim.scene import FINGER_LINKS, FINGERS, OBJECT_BODY, OBJECT_GEOM, TIP_SITES, build_spec
from apricot.sim.shapes import shape_params

CROSSING_FINGERS = {"T": "th", "I": "ff", "M": "mf", "R": "rf"}
"""The crossing fingers by letter (primitives B, D, C, A) and their body prefix."""
FINGER_JOINTS = {"th": (5, 4, 2, 1), "ff": (4, 3, 2, 1), "mf": (4, 3, 2, 1), "rf": (4, 3, 2, 1)}
"""The joint numbers gridded per finger, four each on the Lite: J4 (abduction), J3, J2, J1 for
I, M, R; J5 (base rotation), J4, J2, J1 for the thumb, whose J3 is welded."""


@dataclasses.dataclass
class RowReach:
  row: int
  shape_id: int
  start_side: float
  poses: int
  over_top: int
  over_top_free: int
  far_side: int
  far_side_free: int
  far_side_in_order: int
  """collision-free far-side poses with the four tips clockwise T, I, M, R (as the desired
  contact-state needs): only these can end the primitive."""
  far_gap_min: float
  """m: the smallest gap between the tip sphere and the object's far outline over the
  collision-free far-side poses (nan when there are none)."""
  far_flexion_min: float
  """rad: the smallest angle of the finger's second gridded joint (J3, proximal flexion, for I, M,
  R; J4 for the thumb) among the far-side poses (nan when there are none)."""


def outline_x_edge(y: np.ndarray, a1: float, a2: float, e2: float) -> np.ndarray:
  """|x| of the superquadric's top outline at width y (0 beyond the ends)."""
  v = np.abs(y) / a2
  return np.where(v < 1.0, a1 * np.maximum(1.0 - np.minimum(v, 1.0) ** (2.0 / e2), 0.0) ** (e2 / 2.0), 0.0)


def finger_reach(bank: Bank, rows, finger: str = "R", points: int = 10, penetration: float = 1e-3) -> list[RowReach]:
  """RowReach for each bank row; `points` grid values per joint, `penetration` (m) the depth a
  contact may have before it counts as the finger passing through the object."""
  if finger not in CROSSING_FINGERS:
    raise ApricotError(f"--finger {finger!r}: one of {', '.join(CROSSING_FINGERS)}")
  if points < 2:
    raise ApricotError(f"--points {points}: need at least 2 values per joint")
  prefix = CROSSING_FINGERS[finger]
  out = []
  for row in rows:
    if not 0 <= row < len(bank.qpos):
      raise ApricotError(f"bank row {row} out of range (the bank has {len(bank.qpos)} states)")
    shape = int(bank.shape_id[row])
    out.append(_row_reach(shape_model(shape), bank, row, shape, prefix, points, penetration))
  return out


@functools.lru_cache(maxsize=None)
def shape_model(shape: int) -> mujoco.MjModel:
  """The scene compiled with one object shape (cached per process: the grids' MuJoCo model)."""
  spec = build_spec()
  spec.geom(OBJECT_GEOM).meshname = f"shape{shape}"
  return spec.compile()


@dataclasses.dataclass
class GridPose:
  kind: str
  """'over_top' or 'far_side'."""
  q: np.ndarray
  """(4,) the finger's gridded joints (FINGER_JOINTS order)."""
  free: bool
  """No link of the finger enters the object by more than the penetration allowance."""
  gap: float
  """m, far-side poses: the tip sphere's gap to the object's far outline (nan over the top)."""
  theta: float
  """rad: the finger's pointing angle from the object's −z (θ_F of the reward and termination)."""
  across: float
  """how far across the top the tip is: -x·start_side / x_edge at its width, −1 at the near rim,
  0 at the mid-plane, +1 at the far rim (nan down the far side)."""
  order_ok: bool
  """Seen from above, the four tips (the others where the state has them) sit clockwise T, I, M,
  R: a far-side pose out of this order can never become the desired contact-state."""


@dataclasses.dataclass
class FingerGrid:
  start_side: float
  """the finger's side of the mid-plane in the bank state (±1)."""
  joint_adr: list[int]
  """qpos addresses of the gridded joints (FINGER_JOINTS order)."""
  poses: int
  """grid poses tried."""
  found: list[GridPose]
  """the ones with the tip over the top or down the far side."""


def finger_grid(m, qpos: np.ndarray, shape: int, prefix: str, points: int, penetration: float,
                start_side: float | None = None) -> FingerGrid:
  """Grid the finger's joints from one state (`m` compiled with that state's shape); the far side
  is the one opposite to start_side, by default the side the tip is on in the state."""
  d = mujoco.MjData(m)
  joints = [m.joint(f"{prefix.upper()}J{k}") for k in FINGER_JOINTS[prefix]]
  adr = [int(j.qposadr[0]) for j in joints]
  grids = [np.linspace(*m.jnt_range[j.id], points) for j in joints]
  obj = m.body(OBJECT_BODY).id
  links = {m.body(f"{prefix}{link}").id for link in FINGER_LINKS}
  site = m.site(f"{prefix}tip").id
  radius = float(m.geom_size[m.geom(f"{prefix}distal").id][0])
  a1, a2, a3, _, e2 = shape_params([shape])[0]

  d.qpos[:] = qpos
  mujoco.mj_kinematics(m, d)
  rot, pos = d.xmat[obj].reshape(3, 3).copy(), d.xpos[obj].copy()
  start = start_side or (1.0 if (rot.T @ (d.site_xpos[site] - pos))[0] >= 0 else -1.0)
  tips = np.array([rot.T @ (d.site_xpos[m.site(s).id] - pos) for s in TIP_SITES])
  finger = FINGERS.index(prefix)
  found, poses = [], 0
  for q in itertools.product(*grids):  # kinematics leaves qpos as it is: only the finger's joints change
    d.qpos[adr] = q
    mujoco.mj_kinematics(m, d)
    poses += 1
    tip = rot.T @ (d.site_xpos[site] - pos)
    x_edge = float(outline_x_edge(tip[1], a1, a2, e2))
    over = tip[2] > a3 + radius and abs(tip[0]) < x_edge
    far = tip[0] * start < 0 and tip[2] < a3 and abs(tip[1]) < a2  # beside the long face, not around an end
    if not (over or far):
      continue
    mujoco.mj_forward(m, d)  # the contacts, only for the poses that count
    free = not any(c.dist < -penetration and {m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]} & links
                   and obj in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]) for c in d.contact[: d.ncon])
    gap = abs(tip[0]) - x_edge - radius if far else float("nan")
    point = d.site_xmat[site].reshape(3, 3)[:, 2]
    theta = float(np.arctan2(np.linalg.norm(np.cross(point, -rot[:, 2])), point @ -rot[:, 2]))
    across = -tip[0] * start / x_edge if over else float("nan")
    tips[finger] = tip
    found.append(GridPose("over_top" if over else "far_side", np.array(q), free, gap, theta, across,
                          bool(clockwise_order(tips))))
  return FingerGrid(start_side=start, joint_adr=adr, poses=poses, found=found)


def _row_reach(m, bank: Bank, row: int, shape: int, prefix: str, points: int, penetration: float) -> RowReach:
  grid = finger_grid(m, bank.qpos[row], shape, prefix, points, penetration)
  counts = dict(poses=grid.poses, over_top=0, over_top_free=0, far_side=0, far_side_free=0, far_side_in_order=0)
  for g in grid.found:
    counts[g.kind] += 1
    counts[f"{g.kind}_free"] += int(g.free)
    counts["far_side_in_order"] += int(g.kind == "far_side" and g.free and g.order_ok)
  far = [g for g in grid.found if g.kind == "far_side"]
  gaps = [g.gap for g in far if g.free]
  nan = float("nan")
  return RowReach(row=row, shape_id=shape, start_side=grid.start_side, **counts,
                  far_gap_min=min(gaps) if gaps else nan,
                  far_flexion_min=min(g.q[1] for g in far) if far else nan)


def format_reach(results: list[RowReach], finger: str, points: int) -> str:
  second = f"{CROSSING_FINGERS[finger].upper()}J{FINGER_JOINTS[CROSSING_FINGERS[finger]][1]}"
  lines = [f"finger {finger}, {points}^4 poses per state (only its joints move); counts: all / without penetrating "
           "the object (/ of those, with the tips clockwise T, I, M, R)",
           f"row    shape  over the top   down the far side        closest far-side gap [mm]   smallest {second} "
           "there [rad]"]
  for r in results:
    gap = "—" if np.isnan(r.far_gap_min) else f"{1000 * r.far_gap_min:.1f}"
    flex = "—" if np.isnan(r.far_flexion_min) else f"{r.far_flexion_min:.2f}"
    far = f"{r.far_side:>6d} / {r.far_side_free} / {r.far_side_in_order}"
    lines.append(f"{r.row:<6d} {r.shape_id:<6d} {r.over_top:>5d} / {r.over_top_free:<5d}  {far:<22}  {gap:>12}"
                 f"                {flex:>8}")
  return "\n".join(lines)
