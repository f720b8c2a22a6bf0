"""Start states part-way through a crossing: the crossing finger over the top or down the far side.

From bank states, the crossing finger's four joints are set to a collision-free pose of
apricot.reach's grid (the tip over the top face, at random, or below the top beside the far
long face, among the ones pointing most downward, since from stage 2 on θ_F counts towards the
finger-angle termination, and that keep the four tips clockwise T, I, M, R, without which no
attach completes the primitive) and its targets to hold that pose; the other fingers keep the
state's targets. The worlds are then simulated under constant targets and kept where the object
is still held (it moved and tilted less than the hold criteria allow, and each of the other three
fingers that touched it before still does) and the tip is still over the top or down the far
side (there, still in that order). Each kept state carries the finger's start side and its stage
(1 or 2), so that an env starts those worlds mid-crossing: a training bank with them shows the
policy the far side and the attach from the first iteration, which a policy that has to find them
from the grasp alone has not (docs/training.md). Evaluate on a plain bank: success from
mid-crossing starts is not the task's success.

The states to pose from are the bank's grasps, or (policy_states) where a trained policy has the
hand a few steps into its episodes: a policy's holding fingers point more nearly down than the
grasp's, which leaves the crossing finger more of the finger-angle budget Θ1 down the far side.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
from pathlib import Path

import numpy as np
import torch

from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.eval.halfturn import clockwise_order
from apricot.rl.checkpoint import env_config_of, load_checkpoint
from apricot.rl.policy import build_actor
from apricot.sim.bank import Bank, concat_banks
from apricot.sim.grasp import HoldCriteria, ctrl_from_qpos, tilt_angle
from apricot.sim.scene import FINGERS
from apricot.sim.shapes import shape_params
from apricot.sim.worlds import Sim, SimConfig
from apricot.tools.reach import CROSSING_FINGERS, finger_grid, outline_x_edge, shape_model


KINDS = ("over_top", "far_side")
FINGER_INDEX = {letter: FINGERS.index(prefix) for letter, prefix in CROSSING_FINGERS.items()}
"""T, I, M, R → 0, 1, 2, 3: the env's finger index (its crossing_finger)."""
FAR_SIDE_CHOICES = 5
"""Down the far side, a state takes one of the grid's this many poses with the smallest θ_F."""


@dataclasses.dataclass
class CrossingReport:
  states: Bank
  """the kept crossing states."""
  tried: int
  """bank rows gridded."""
  posed: dict
  """per kind: rows with a collision-free pose of that kind."""
  kept: dict
  """per stage (1, 2): settled states kept with that stage."""


def crossing_stage(tip: np.ndarray, start_side: float, a: np.ndarray, e2: float, been_over: bool = False) -> int:
  """The env's crossing progress of a tip (object frame; kernels/contact_state.py): 1 above the
  top inside the outline or, once the finger has been over the top (been_over), above the top
  past the mid-plane (rounding the far rim); 2 below the top on the side opposite to start_side;
  else 0."""
  dz = a[2] - tip[2]
  past = (1.0 if tip[0] >= 0 else -1.0) * start_side < 0
  if dz < 0 and (abs(tip[0]) <= float(outline_x_edge(tip[1], a[0], a[1], e2)) or (been_over and past)):
    return 1
  if past and dz > 0:
    return 2
  return 0


def crossing_starts(bank: Bank, rows, finger: str = "R", points: int = 10, settle_steps: int = 10,
                    seed: int = 0, device: str | None = None, criteria: HoldCriteria = HoldCriteria(),
                    penetration: float = 1e-3, workers: int = 1, min_across: float | None = None,
                    log=None) -> CrossingReport:
  """For each bank row, one collision-free pose of each kind (the grids on `workers` processes),
  over the top at least `min_across` of the way across when given (GridPose.across: 0 the
  mid-plane, 1 the far rim); settle them all in one batch; the kept states (append them to a
  training bank with with_crossing_starts)."""
  if finger not in CROSSING_FINGERS:
    raise ApricotError(f"--finger {finger!r}: one of {', '.join(CROSSING_FINGERS)}")
  if settle_steps < 1:
    raise ApricotError(f"--settle-steps {settle_steps}: need at least 1 control step")
  rows = [int(r) for r in rows]
  bad = [r for r in rows if not 0 <= r < len(bank)]
  if bad:
    raise ApricotError(f"bank row {bad[0]} out of range (the bank has {len(bank)} states)")
  prefix, fi = CROSSING_FINGERS[finger], FINGER_INDEX[finger]
  jobs = [(bank.qpos[r], bank.ctrl[r], int(bank.shape_id[r]), float(bank.start_side[r, fi]), prefix, points,
           penetration, min_across, (seed, r)) for r in rows]
  qpos, ctrl, src, side = [], [], [], []
  posed = {k: 0 for k in KINDS}
  with _pool(workers) as pool:
    for i, (row, (poses, start)) in enumerate(zip(rows, pool(_pose_row, jobs))):
      for kind, q, c in poses:
        posed[kind] += 1
        qpos.append(q)
        ctrl.append(c)
        src.append(row)
        side.append(start)
      if log and (i + 1) % 100 == 0:
        log(f"gridded {i + 1}/{len(rows)} states: {posed['over_top']} over the top, {posed['far_side']} down the far "
            "side")
  if not qpos:
    raise ApricotError("no collision-free crossing pose in the chosen states; try more --states or --points")
  stage, held, settled = _settle(bank, np.array(qpos), np.array(ctrl), np.array(src), np.array(side), fi,
                                 settle_steps, seed, device, criteria)
  start_side = np.zeros((len(src), 4), dtype=np.float32)
  start_side[:, fi] = side
  keep = held & (stage > 0)
  new = Bank(qpos=settled["qpos"][keep], qvel=settled["qvel"][keep], ctrl=settled["ctrl"][keep],
             shape_id=bank.shape_id[src][keep], friction=settled["friction"][keep],
             contacts=settled["contacts"][keep].astype(np.int8), start_side=start_side[keep],
             stage=stage[keep].astype(np.int8), source=f"{bank.source}+crossing")
  return CrossingReport(states=new, tried=len(rows), posed=posed,
                        kept={s: int((stage[keep] == s).sum()) for s in (1, 2)})


def _pose_row(job):
  """One bank row's poses: [(kind, qpos, ctrl)] (at most one per kind) and the finger's start side."""
  qpos, ctrl, shape, stored_side, prefix, points, penetration, min_across, seed = job
  m = shape_model(shape)
  rng = np.random.default_rng(seed)
  # a policy's state carries the side its crossing began on (0: where the tip is)
  grid = finger_grid(m, qpos, shape, prefix, points, penetration, start_side=stored_side or None)
  base_ctrl = ctrl_from_qpos(m, qpos)
  out = []
  for kind in KINDS:
    # down the far side only poses in the desired state's order: from the others no attach counts
    free = [g for g in grid.found if g.kind == kind and g.free and (g.order_ok or kind == "over_top")]
    if not free:
      continue
    if kind == "far_side":  # θ_F counts from stage 2 on: the most downward-pointing poses survive Θ1
      free = sorted(free, key=lambda g: g.theta)[:FAR_SIDE_CHOICES]
    elif min_across is not None:
      free = [g for g in free if g.across >= min_across]
      if not free:
        continue
    q = qpos.astype(np.float64).copy()
    q[grid.joint_adr] = free[rng.integers(len(free))].q
    # the finger's targets hold the new pose; the others keep the state's
    c = ctrl + ctrl_from_qpos(m, q) - base_ctrl
    out.append((kind, q, np.clip(c, m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1])))
  return out, grid.start_side


class _pool:
  """`with _pool(n) as map_:` the builtin map for n = 1, else a map over n spawned processes."""

  def __init__(self, workers: int):
    if workers < 1:
      raise ApricotError(f"--workers {workers}: need at least 1")
    self.workers, self.executor = workers, None

  def __enter__(self):
    if self.workers == 1:
      return map

    spawn = multiprocessing.get_context("spawn")  # no fork of a process that may hold warp/torch threads
    self.executor = concurrent.futures.ProcessPoolExecutor(self.workers, mp_context=spawn)
    return lambda fn, jobs: self.executor.map(fn, jobs, chunksize=4)

  def __exit__(self, *exc):
    if self.executor is not None:
      self.executor.shutdown(cancel_futures=True)


def seed_starts(bank: Bank, count: int, finger_index: int, seed: int = 0, device: str | None = None,
                points: int = 8, workers: int | None = None) -> Bank:
  """Crossing starts to seed a curriculum: `count` random rows of the bank posed over the top past
  the mid-plane and down the far side (`apricot crossing-starts --min-across 0`, on every core)."""
  letter = next(k for k, v in FINGER_INDEX.items() if v == finger_index)
  rows = np.random.default_rng(seed).choice(len(bank), min(count, len(bank)), replace=False)
  # spawned workers pay an import each (seconds): worth it from a few dozen rows on
  workers = workers or max(1, min(16, len(os.sched_getaffinity(0)), len(rows) // 32))
  return crossing_starts(bank, sorted(int(r) for r in rows), letter, points, seed=seed, device=device,
                         workers=workers, min_across=0.0).states


def crossing_seeder(finger_index: int, seed: int = 0, device: str | None = None):
  """`train`'s pose_crossings for a task's crossing finger: (bank, count) -> seed_starts(...)."""
  return lambda bank, count: seed_starts(bank, count, finger_index, seed, device)


def with_crossing_starts(bank: Bank, states: Bank) -> Bank:
  """A training bank: the bank's own states, then the crossing starts."""
  return concat_banks([bank, states], source=f"{bank.source}+crossing")


def policy_states(checkpoint, bank: Bank, num_envs: int, steps: int, device: str | None = None,
                  seed: int = 0) -> Bank:
  """Where the checkpoint's policy has the hand after `steps` control steps from the bank's grasps,
  for the worlds whose first episode is still running (stage 0: states to pose from, carrying each
  finger's start side)."""

  ckpt = load_checkpoint(checkpoint)
  if ckpt.get("stage") != "teacher":
    raise ApricotError(f"{checkpoint} is not a teacher checkpoint (stage {ckpt.get('stage')!r})")
  env = ApricotEnv(env_config_of(ckpt, num_envs=num_envs, device=device, seed=seed), bank)
  if not 0 < steps < env.max_episode_length:
    raise ApricotError(f"--policy-steps {steps}: must be in 1..{env.max_episode_length - 1}")
  actor = build_actor(ckpt, env)
  alive = torch.ones(num_envs, dtype=torch.bool, device=env.device)
  obs = env.get_observations()
  with torch.inference_mode():
    for _ in range(steps):
      obs, _, dones, _ = env.step(actor(obs))
      alive &= ~dones.bool()
  keep = alive.cpu().numpy()
  if not keep.any():
    raise ApricotError(f"no episode of {checkpoint} lasted {steps} steps")
  s = env.sim
  return Bank(qpos=s.qpos.cpu().numpy()[keep], qvel=s.qvel.cpu().numpy()[keep], ctrl=s.ctrl.cpu().numpy()[keep],
              shape_id=s.world_shapes[keep], friction=s.world_friction[keep],
              contacts=s.contacts.cpu().numpy()[keep].astype(np.int8),
              start_side=env.start_side.cpu().numpy()[keep], source=f"{bank.source}+{Path(checkpoint).name}")


def _settle(bank: Bank, qpos, ctrl, src, side, fi: int, steps: int, seed: int, device, criteria: HoldCriteria):
  """Simulate the posed states under constant targets; the stage and the hold test at the end."""

  n = len(qpos)
  sim = Sim(SimConfig(num_envs=n, device=device, seed=seed), world_shapes=bank.shape_id[src],
            world_friction=bank.friction[src])
  dev, oq = sim.torch_device, sim.object_qpos
  sim.qpos.copy_(torch.as_tensor(qpos, dtype=torch.float32, device=dev))
  sim.qvel.zero_()
  sim.ctrl.copy_(torch.as_tensor(ctrl, dtype=torch.float32, device=dev))
  for _ in range(steps):
    sim.step(graph=False)
  sim.forward()
  sim.synchronize()
  q = sim.qpos.cpu().numpy().astype(np.float64)
  finite = np.isfinite(q).all(axis=1) & np.isfinite(sim.qvel.cpu().numpy()).all(axis=1)
  drop = np.linalg.norm(q[:, oq:oq + 3] - qpos[:, oq:oq + 3], axis=1)
  tilt = np.abs(tilt_angle(q[:, oq + 3:oq + 7]) - tilt_angle(qpos[:, oq + 3:oq + 7]))
  touch = sim.contacts.cpu().numpy().reshape(n, 4, 3).any(axis=2)
  touched = bank.contacts[src].reshape(n, 4, 3).any(axis=2)
  # the other fingers still touch wherever they touched before the finger was posed
  others = np.delete(touch | ~touched, fi, axis=1).all(axis=1)
  held = finite & (drop < criteria.max_drop) & (tilt < criteria.max_tilt) & others
  tips, obj_pos = sim.site_xpos.cpu().numpy(), sim.xpos.cpu().numpy()[:, sim.object_body]
  obj_mat = sim.xmat.cpu().numpy()[:, sim.object_body].reshape(n, 3, 3)
  params = shape_params(bank.shape_id[src])
  stage = np.zeros(n, dtype=np.int64)
  for w in np.nonzero(finite)[0]:
    local = (tips[w, sim.tip_sites] - obj_pos[w]) @ obj_mat[w]  # the four tips in the object frame
    stage[w] = crossing_stage(local[fi], side[w], params[w, :3], params[w, 4], been_over=True)  # the env starts it at ≥ 1
    if stage[w] == 2 and not clockwise_order(local):  # settled out of the desired state's order
      stage[w] = 0
  settled = dict(qpos=q, qvel=sim.qvel.cpu().numpy(), ctrl=sim.ctrl.cpu().numpy(),
                 contacts=sim.contacts.cpu().numpy(), friction=sim.world_friction)
  return stage, held, settled


def format_crossing(report: CrossingReport) -> str:
  p, k = report.posed, report.kept
  return (f"{report.tried} bank states gridded: a collision-free pose over the top in {p['over_top']}, down the far "
          f"side in {p['far_side']}; kept after settling: {k[1]} at stage 1 (over the top), {k[2]} at stage 2 "
          f"(down the far side)")
