"""`apricot play`: record chosen worlds of a rollout (one policy or a chain) as a time-sampled
USD stage that any USD viewer plays.

MuJoCo's own exporter (`mujoco.usd.exporter.USDExporter`, which runs on usd-core) writes the
scene of one MjModel/MjData. Each chosen world gets a host copy of the model with that world's
object mesh (and the fields that follow from it), a host MjData filled from the batched state
at every control step, and its own exporter; the per-world stages are then copied side by side
(SPACING apart along x) into one stage under /World/world_<w>. One time code per control step
and timeCodesPerSecond = the control rate, so it plays in real time. A world whose episode has
ended holds its final state (the env would restart it); in a chain it goes on with the next
primitive if it succeeded and stays where it stopped otherwise.
"""

from __future__ import annotations

import copy
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from apricot.errors import ApricotError
from apricot.shapes import ALL_SHAPES

SPACING = 0.3
"""m between neighbouring worlds in the stage."""
USD_SUFFIXES = (".usd", ".usda", ".usdc")
_SHAPE_FIELDS = ("geom_size", "geom_rbound", "geom_aabb", "geom_pos", "geom_quat", "body_mass", "body_subtreemass",
                 "body_inertia", "body_invweight0", "body_ipos", "body_iquat", "dof_invweight0")


class Recorder:
  """on_step hook of run_chain: one qpos frame per control step for the chosen worlds."""

  def __init__(self, worlds, start_qpos: np.ndarray, max_steps: int | None = None):
    self.worlds = np.asarray(worlds)
    self.held = start_qpos[self.worlds].astype(np.float64).copy()
    self.frames = [self.held.copy()]
    self.max_steps = max_steps
    self.stage_starts: list[int] = []
    self.dt: float | None = None
    """Seconds per control step (physics timestep × decimation)."""
    self._env, self._local, self._ended = None, None, None

  def __call__(self, env, ids: np.ndarray, new) -> bool:
    if env is not self._env:  # a new primitive: the surviving chosen worlds move again
      self._env = env
      self.dt = float(env.sim.mjm.opt.timestep) * env.sim.cfg.decimation
      where = {int(w): j for j, w in enumerate(ids)}
      self._local = [where.get(int(w), -1) for w in self.worlds]
      self._ended = np.array([j < 0 for j in self._local])
      self.stage_starts.append(len(self.frames) - 1)
    idx = [j for j in self._local if j >= 0]
    if idx:
      live, final = env.sim.qpos[idx].cpu().numpy(), env.final_qpos[idx].cpu().numpy()
      ended_now = new[idx].cpu().numpy()
      row = 0
      for k, j in enumerate(self._local):
        if j < 0:
          continue
        if not self._ended[k]:
          self.held[k] = final[row] if ended_now[row] else live[row]
          self._ended[k] = bool(ended_now[row])
        row += 1
    self.frames.append(self.held.copy())
    return self.max_steps is not None and len(self.frames) > self.max_steps

  @property
  def trajectory(self) -> np.ndarray:
    """(frames, worlds, nq), frame 0 = the initial state."""
    return np.stack(self.frames)


def world_model(mjm, shape_id: int):
  """A host model whose object is the given shape (mesh and every mesh-dependent field)."""
  from apricot.scene import SceneConfig, cached_shape_fields

  fields = cached_shape_fields(SceneConfig())
  m = copy.copy(mjm)
  m.geom_dataid[:] = fields.dataid[shape_id]
  for name in _SHAPE_FIELDS:
    getattr(m, name)[:] = getattr(fields, name)[shape_id].reshape(getattr(m, name).shape)
  return m


def object_prim_name(mjm) -> str:
  """Where MuJoCo's exporter puts the object geom's transform (below /World)."""
  from pxr import Tf

  from apricot.scene import OBJECT_GEOM

  gid = mjm.geom(OBJECT_GEOM).id
  return f"Mesh_Xform_{Tf.MakeValidIdentifier(f'{OBJECT_GEOM}_id{gid}_geom')}"


def write_usd(path: Path, mjm, worlds, shape_ids, trajectory: np.ndarray, fps: float, info: dict) -> dict:
  """One stage with every chosen world's hand and object animated over the trajectory;
  written atomically. Returns the per-world prim paths, also stored (with `info`) as JSON in the
  layer's customLayerData["apricot"]."""
  import mujoco
  from mujoco.usd.exporter import USDExporter
  from pxr import Gf, Sdf, Usd, UsdGeom

  path = Path(path)
  layer = Sdf.Layer.CreateAnonymous(".usda")
  stage = Usd.Stage.Open(layer)
  UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
  UsdGeom.SetStageMetersPerUnit(stage, 1.0)
  stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
  stage.SetStartTimeCode(0)
  stage.SetEndTimeCode(len(trajectory) - 1)
  stage.SetTimeCodesPerSecond(fps)
  prims = {}
  with tempfile.TemporaryDirectory() as tmp:  # the exporter insists on a package folder
    for k, (w, s) in enumerate(zip(worlds, shape_ids)):
      m = world_model(mjm, int(s))
      d = mujoco.MjData(m)
      exporter = USDExporter(m, output_directory="pkg", output_directory_root=tmp, verbose=False)
      for frame in trajectory[:, k]:
        d.qpos[:] = frame
        mujoco.mj_forward(m, d)
        exporter.update_scene(d)
      root = f"/World/world_{int(w)}"
      UsdGeom.Xform.Define(stage, root)
      if not Sdf.CopySpec(exporter.stage.GetRootLayer(), "/World", layer, root):
        raise ApricotError(f"could not copy world {w} into the USD stage")
      UsdGeom.Xformable(stage.GetPrimAtPath(root)).AddTranslateOp().Set(Gf.Vec3d(SPACING * k, 0.0, 0.0))
      prims[str(int(w))] = {"root": root, "object": f"{root}/{object_prim_name(mjm)}",
                            "shape": ALL_SHAPES[int(s)].name}
  layer.customLayerData = {"apricot": json.dumps({**info, "worlds": prims})}
  folder = path.parent if str(path.parent) else Path(".")
  fd, tmp_path = tempfile.mkstemp(dir=folder, prefix=f".{path.stem}.", suffix=path.suffix)
  os.close(fd)
  try:
    if not layer.Export(tmp_path):
      raise ApricotError(f"could not write {path}")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp's 0600 would hide the file from a viewer run by others
    os.replace(tmp_path, path)
  except BaseException:
    Path(tmp_path).unlink(missing_ok=True)
    raise
  return prims


def parse_worlds(text: str) -> list[int]:
  from apricot.cli import UsageError

  try:
    worlds = [int(t) for t in text.split(",")]
  except ValueError:
    raise UsageError(f"--worlds needs comma-separated world indices, got {text!r}") from None
  if any(w < 0 for w in worlds) or len(set(worlds)) != len(worlds):
    raise UsageError(f"--worlds needs distinct non-negative indices, got {text!r}")
  return worlds


def play(policies, bank, worlds, path: Path, device, seed: int, steps: int | None = None, source: str = ""):
  """Run the policies in sequence over the worlds of `bank`, record `worlds`, write the stage.
  Returns (the recorder, whose trajectory went into the stage; the ChainRun)."""
  from apricot.evaluate import model_info, run_chain

  rec = Recorder(worlds, bank.qpos, steps)
  run = run_chain(policies, bank, device, seed, on_step=rec)
  info = {"checkpoints": [str(p.path) for p in policies], "source": source, "seed": seed,
          "primitive_start_frames": {p.task: f for p, f in zip(policies, rec.stage_starts)}}
  write_usd(path, model_info()[0], worlds, bank.shape_id[worlds], rec.trajectory, 1.0 / rec.dt, info)
  return rec, run


def _cmd_play(args) -> None:
  from apricot.cli import UsageError
  from apricot.evaluate import _policies, eval_setup

  if args.usd.suffix not in USD_SUFFIXES:
    raise UsageError(f"--usd must end in {', '.join(USD_SUFFIXES)}, got {args.usd.name}")
  worlds = parse_worlds(args.worlds)
  policies = _policies(args)
  if args.num_envs is None:
    args.num_envs = max(worlds) + 1
  if max(worlds) >= args.num_envs:
    raise UsageError(f"--worlds {args.worlds} needs at least {max(worlds) + 1} worlds, --num-envs is {args.num_envs}")
  bank, source = eval_setup(args, policies)
  if max(worlds) >= len(bank):
    raise UsageError(f"only {len(bank)} initial states are available; --worlds must be below {len(bank)}")
  print(f"apricot play: {' → '.join(p.task for p in policies)} in {len(bank)} worlds, recording {worlds} ...",
        flush=True)
  rec, run = play(policies, bank, worlds, args.usd, args.device, args.seed, args.steps, source)
  steps = len(rec.frames) - 1
  for w in worlds:
    done = [p.task for i, p in enumerate(policies) if run.started[i, w] and run.success[i, w]]
    print(f"world {w} ({ALL_SHAPES[bank.shape_id[w]].name}): {len(done)}/{len(policies)} primitives succeeded"
          + (f" ({', '.join(done)})" if done else ""))
  if args.steps is not None and steps >= args.steps:
    print(f"recording stopped after --steps {args.steps}")
  print(f"wrote {args.usd}: {len(worlds)} worlds, {steps + 1} frames at {1.0 / rec.dt:g} fps")


def register(subparsers) -> None:
  from apricot.cli import _add_device, non_negative_int, output_path, positive_int

  p = subparsers.add_parser("play", help="record a rollout (one policy or a chain) of chosen worlds to USD")
  p.add_argument("--checkpoint", default=None, help="one policy checkpoint")
  p.add_argument("--chain", default=None, help="comma-separated checkpoints played in sequence")
  p.add_argument("--usd", type=output_path, required=True, help="the stage to write (.usd, .usda or .usdc)")
  p.add_argument("--worlds", default="0", help="comma-separated world indices to record (default 0)")
  p.add_argument("--steps", type=positive_int, default=None, help="record at most this many control steps")
  p.add_argument("--num-envs", type=positive_int, default=None, help="worlds simulated (default: largest index + 1)")
  p.add_argument("--shapes", default="train", help="shape set of the generated initial states: train or grid")
  p.add_argument("--bank", default=None, help="initial states of the first policy (.npz)")
  p.add_argument("--seed", type=non_negative_int, default=0)
  _add_device(p)
  p.set_defaults(run=_cmd_play)
