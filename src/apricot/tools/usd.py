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

import mujoco
import numpy as np

from apricot.errors import ApricotError
from apricot.eval.chain import model_info, run_chain
from apricot.sim.scene import OBJECT_GEOM, SceneConfig, cached_shape_fields
from apricot.sim.shapes import ALL_SHAPES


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
  fields = cached_shape_fields(SceneConfig())
  m = copy.copy(mjm)
  m.geom_dataid[:] = fields.dataid[shape_id]
  for name in _SHAPE_FIELDS:
    getattr(m, name)[:] = getattr(fields, name)[shape_id].reshape(getattr(m, name).shape)
  return m


def object_prim_name(mjm) -> str:
  """Where MuJoCo's exporter puts the object geom's transform (below /World)."""
  from pxr import Tf

  gid = mjm.geom(OBJECT_GEOM).id
  return f"Mesh_Xform_{Tf.MakeValidIdentifier(f'{OBJECT_GEOM}_id{gid}_geom')}"


def write_usd(path: Path, mjm, worlds, shape_ids, trajectory: np.ndarray, fps: float, info: dict) -> dict:
  """One stage with every chosen world's hand and object animated over the trajectory;
  written atomically. Returns the per-world prim paths, also stored (with `info`) as JSON in the
  layer's customLayerData["apricot"]."""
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


def play(policies, bank, worlds, path: Path, device, seed: int, steps: int | None = None, source: str = ""):
  """Run the policies in sequence over the worlds of `bank`, record `worlds`, write the stage.
  Returns (the recorder, whose trajectory went into the stage; the ChainRun)."""
  rec = Recorder(worlds, bank.qpos, steps)
  run = run_chain(policies, bank, device, seed, on_step=rec, lift_worlds=0)
  info = {"checkpoints": [str(p.path) for p in policies], "source": source, "seed": seed,
          "primitive_start_frames": {p.task: f for p, f in zip(policies, rec.stage_starts)}}
  write_usd(path, model_info()[0], worlds, bank.shape_id[worlds], rec.trajectory, 1.0 / rec.dt, info)
  return rec, run
