"""Batched simulation: one MuJoCo-Warp Model/Data for N worlds of hand + superquadric.

Each world carries its own object shape (batched geom_dataid and every field that
depends on the mesh) and its own friction. `step()` is one control step: the physics
substeps plus the per-link contact flags, captured once as a graph (CUDA graph on GPU,
warp's CPU capture on CPU) and replayed with no host synchronisation.
"""

from __future__ import annotations

import dataclasses

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from apricot import init_warp
from apricot.errors import ApricotError
from apricot.kernels.contact_state import contact_flags, finger_forces
from apricot.sim.scene import FINGER_LINKS, FINGERS, OBJECT_BODY, OBJECT_GEOM, TIP_SITES, SceneConfig
from apricot.sim.scene import build_spec, cached_shape_fields
from apricot.sim.shapes import ALL_SHAPES, shape_ids

NLINKS = len(FINGERS) * len(FINGER_LINKS)
TOUCH_DIST = 0.002
"""m: a finger link closer than this to the object counts as touching it."""
init_warp()


class SimError(ApricotError):
  """Bad simulation settings (sizes, device, shapes)."""


def resolve_device(device: str | None) -> str:
  """'cpu' or 'cuda' (the preferred CUDA device); None picks CUDA when present."""
  if device is None:
    return "cuda" if wp.is_cuda_available() else "cpu"
  if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
    raise SimError(f"unknown device {device!r}; use 'cpu' or 'cuda'")
  if device.startswith("cuda") and not wp.is_cuda_available():
    raise SimError(f"--device {device} requested but no CUDA device is available; use --device cpu")
  return device


DEFAULT_NUM_ENVS = {"cuda": 4096, "cpu": 64}
"""Worlds when none are asked for: a GPU's worth, or a laptop CPU's."""


def default_num_envs(device: str | None) -> int:
  return DEFAULT_NUM_ENVS["cuda" if resolve_device(device).startswith("cuda") else "cpu"]


@dataclasses.dataclass(frozen=True)
class SimConfig:
  num_envs: int = 16
  device: str | None = None
  """'cpu', 'cuda' or 'cuda:N'; None picks CUDA when present."""
  shape_set: str = "train"
  """Shapes drawn for worlds that are given none (see apricot.sim.shapes)."""
  friction_range: tuple[float, float] = (0.7, 1.3)
  """U[low, high] of the object's friction coefficient, drawn per world."""
  decimation: int = 6
  """Physics steps per control step (120 Hz physics, 20 Hz control)."""
  nconmax: int = 24
  """Contacts allocated per world (a shared pool of num_envs × nconmax)."""
  njmax: int = 64
  """Constraint rows per world."""
  seed: int = 0
  scene: SceneConfig = SceneConfig()


@wp.kernel
def _reset_worlds(
  # Data in:
  mask: wp.array(dtype=int),
  src: wp.array(dtype=int),
  bank_qpos: wp.array2d(dtype=float),
  bank_qvel: wp.array2d(dtype=float),
  bank_ctrl: wp.array2d(dtype=float),
  bank_contacts: wp.array2d(dtype=int),
  # Out:
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  ctrl: wp.array2d(dtype=float),
  qacc_warmstart: wp.array2d(dtype=float),
  time: wp.array(dtype=float),
  link_contact: wp.array2d(dtype=int),
):
  """Copy bank state src[w] into world w where mask[w] != 0 (pure copies, no kinematics;
  the stored contact flags stand in until the next physics step recomputes them)."""
  w = wp.tid()
  if mask[w] == 0:
    return
  s = src[w]
  for i in range(qpos.shape[1]):
    qpos[w, i] = bank_qpos[s, i]
  for i in range(qvel.shape[1]):
    qvel[w, i] = bank_qvel[s, i]
    qacc_warmstart[w, i] = 0.0
  for i in range(ctrl.shape[1]):
    ctrl[w, i] = bank_ctrl[s, i]
  for i in range(link_contact.shape[1]):
    link_contact[w, i] = bank_contacts[s, i]
  time[w] = 0.0


def reset_worlds(
  *,
  # Data in:
  mask: wp.array,
  src: wp.array,
  bank_qpos: wp.array,
  bank_qvel: wp.array,
  bank_ctrl: wp.array,
  bank_contacts: wp.array,
  # Out:
  qpos: wp.array,
  qvel: wp.array,
  ctrl: wp.array,
  qacc_warmstart: wp.array,
  time: wp.array,
  link_contact: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
) -> None:
  """Restarts the worlds with mask != 0 from stored states on the device, so that resets need
  no host round trip and fit in a captured step. One thread per world (the rows of qpos)."""
  wp.launch(
    _reset_worlds,
    dim=qpos.shape[0],
    inputs=[mask, src, bank_qpos, bank_qvel, bank_ctrl, bank_contacts],
    outputs=[qpos, qvel, ctrl, qacc_warmstart, time, link_contact],
    device=device,
  )


class Sim:
  """N worlds of hand + object on one device. All state is exposed as zero-copy torch views."""

  def __init__(self, cfg: SimConfig, world_shapes: np.ndarray | None = None,
               world_friction: np.ndarray | None = None):
    if not isinstance(cfg.num_envs, int) or cfg.num_envs <= 0:
      raise SimError(f"num_envs must be a positive integer, got {cfg.num_envs!r}")
    if cfg.decimation <= 0:
      raise SimError(f"decimation must be a positive integer, got {cfg.decimation!r}")
    lo, hi = cfg.friction_range
    if not 0 < lo <= hi:
      raise SimError(f"friction_range must satisfy 0 < low <= high, got {cfg.friction_range}")
    self.cfg = cfg
    self.device = resolve_device(cfg.device)
    self.torch_device = torch.device("cuda" if self.device.startswith("cuda") else "cpu")
    n = cfg.num_envs
    rng = np.random.default_rng(cfg.seed)

    self.spec = build_spec(cfg.scene)
    self.mjm = self.spec.compile()
    self.object_body = self.mjm.body(OBJECT_BODY).id
    self.object_geom = self.mjm.geom(OBJECT_GEOM).id
    self.object_qpos = int(self.mjm.jnt_qposadr[self.mjm.body_jntadr[self.object_body]])
    self.object_dof = int(self.mjm.jnt_dofadr[self.mjm.body_jntadr[self.object_body]])
    self.nhand = self.object_qpos  # hand joints come first
    self.tip_sites = np.array([self.mjm.site(s).id for s in TIP_SITES], dtype=np.int32)
    self.tip_radius = np.array([self.mjm.geom_size[self.mjm.geom(f"{f}distal").id][0] for f in FINGERS],
                               dtype=np.float32)
    geom_link = np.full(self.mjm.ngeom, -1, dtype=np.int32)
    for fi, finger in enumerate(FINGERS):
      for li, link in enumerate(FINGER_LINKS):
        geom_link[self.mjm.geom(f"{finger}{link}").id] = fi * len(FINGER_LINKS) + li

    if world_shapes is None:
      world_shapes = rng.choice(shape_ids(cfg.shape_set), size=n)
    world_shapes = np.asarray(world_shapes, dtype=np.int32)
    if world_shapes.shape != (n,):
      raise SimError(f"world_shapes must have shape ({n},), got {world_shapes.shape}")
    bad = world_shapes[(world_shapes < 0) | (world_shapes >= len(ALL_SHAPES))]
    if bad.size:
      raise SimError(f"unknown shape id {int(bad[0])}; valid ids are 0..{len(ALL_SHAPES) - 1}")
    if world_friction is None:
      world_friction = rng.uniform(lo, hi, size=n)
    world_friction = np.asarray(world_friction, dtype=np.float32)
    if world_friction.shape != (n,) or not np.all(np.isfinite(world_friction)) or np.any(world_friction <= 0):
      raise SimError(f"world_friction must be ({n},) positive finite values")
    self.world_shapes = world_shapes
    self.world_friction = world_friction

    with wp.ScopedDevice(self.device):
      self.model = mjw.put_model(self.mjm)
      # the Newton solver runs a fixed, small iteration count by design: not a warning here
      quiet = int(mjw.OverflowType.ITERATIONS) | int(mjw.OverflowType.LS_ITERATIONS)
      self.model.opt.warn_overflow = int(self.model.opt.warn_overflow) & ~quiet
      self._batch_shapes(world_shapes, world_friction)
      self.data = mjw.make_data(self.mjm, nworld=n, nconmax=cfg.nconmax, njmax=cfg.njmax)
      self.geom_link = wp.array(geom_link, dtype=int)
      self.link_contact = wp.zeros((n, NLINKS), dtype=int)
      slots = self.data.contact.dist.shape[0]
      self.contact_ids = wp.array(np.arange(slots, dtype=np.int32), dtype=int)
      self.contact_wrench = wp.zeros(slots, dtype=wp.spatial_vector)
      self.finger_force = wp.zeros((n, len(FINGERS)), dtype=float)
    self._graph = None

    t = wp.to_torch
    d = self.data
    self.qpos, self.qvel, self.ctrl = t(d.qpos), t(d.qvel), t(d.ctrl)
    self.xpos, self.xquat, self.xmat = t(d.xpos), t(d.xquat), t(d.xmat)
    self.site_xpos, self.site_xmat = t(d.site_xpos), t(d.site_xmat)
    self.contacts = t(self.link_contact)
    self.forces = t(self.finger_force)
    self.overflow = t(d.overflow)
    self.nefc = t(d.nefc)
    self.nacon = t(d.nacon)

  def _batch_shapes(self, world_shapes: np.ndarray, world_friction: np.ndarray) -> None:
    """Give every world its own mesh (and the fields that follow from it) and friction."""
    fields = cached_shape_fields(self.cfg.scene)
    m = self.model
    for name, dtype in (("geom_size", wp.vec3), ("geom_rbound", float), ("geom_aabb", wp.vec3),
                        ("geom_pos", wp.vec3), ("geom_quat", wp.quat), ("body_mass", float),
                        ("body_subtreemass", float), ("body_inertia", wp.vec3), ("body_invweight0", wp.vec2),
                        ("body_ipos", wp.vec3), ("body_iquat", wp.quat), ("dof_invweight0", float)):
      rows = getattr(fields, name)[world_shapes]
      if name == "geom_aabb":
        rows = rows.reshape(len(world_shapes), -1, 2, 3)
      setattr(m, name, wp.array(rows.astype(np.float32), dtype=dtype))
    m.geom_dataid = wp.array(fields.dataid[world_shapes].astype(np.int32), dtype=int)
    friction = np.tile(self.mjm.geom_friction.astype(np.float32), (len(world_shapes), 1, 1))
    friction[:, self.object_geom, 0] = world_friction
    m.geom_friction = wp.array(friction, dtype=wp.vec3)

  # -- stepping --------------------------------------------------------------------------

  def physics_step(self) -> None:
    """Launch one control step (decimation physics steps, then the link contact flags) without
    capturing it; callers that capture a larger step include this in their graph."""
    for _ in range(self.cfg.decimation):
      mjw.step(self.model, self.data)
    self.link_contact.zero_()
    d = self.data
    contact_flags(geom_link=self.geom_link, object_geom=self.object_geom, touch_dist=TOUCH_DIST, nacon=d.nacon,
                  contact_geom=d.contact.geom, contact_worldid=d.contact.worldid, contact_dist=d.contact.dist,
                  link_contact=self.link_contact)

  def finger_forces_step(self) -> None:
    """Launch the per-finger normal forces on the object (`finger_force`, `forces`) of the contacts
    the last physics step solved; capturable. Only a reward that charges a finger's load needs them."""
    d = self.data
    mjw.contact_force(self.model, d, self.contact_ids, False, self.contact_wrench)
    self.finger_force.zero_()
    finger_forces(geom_link=self.geom_link, object_geom=self.object_geom, nacon=d.nacon, contact_geom=d.contact.geom,
                  contact_worldid=d.contact.worldid, contact_wrench=self.contact_wrench, finger_force=self.finger_force)

  def step(self, graph: bool = True) -> None:
    """One control step with the targets in `self.ctrl`, replayed from a captured graph."""
    with wp.ScopedDevice(self.device):
      if not graph:
        self.physics_step()
        return
      if self._graph is None:
        self.physics_step()  # compile every kernel before capture
        with wp.ScopedCapture() as capture:
          self.physics_step()
        self._graph = capture.graph
        return
      wp.capture_launch(self._graph)

  def forward(self) -> None:
    """Recompute derived quantities (poses, contacts) of the current state."""
    with wp.ScopedDevice(self.device):
      mjw.forward(self.model, self.data)

  def reset_wp(self, mask: wp.array, src: wp.array, bank: "DeviceBank") -> None:
    """Worlds with mask != 0 take bank state src[w]; warp arrays in, capturable."""
    d = self.data
    reset_worlds(mask=mask, src=src, bank_qpos=bank.qpos, bank_qvel=bank.qvel, bank_ctrl=bank.ctrl,
                 bank_contacts=bank.contacts, qpos=d.qpos, qvel=d.qvel, ctrl=d.ctrl, qacc_warmstart=d.qacc_warmstart,
                 time=d.time, link_contact=self.link_contact, device=self.device)

  def reset(self, mask: torch.Tensor, src: torch.Tensor, bank: "DeviceBank") -> None:
    """Worlds with mask != 0 take bank state src[w] (torch tensors on the sim device)."""
    with wp.ScopedDevice(self.device):
      self.reset_wp(wp.from_torch(mask.to(torch.int32).contiguous()),
                    wp.from_torch(src.to(torch.int32).contiguous()), bank)

  def synchronize(self) -> None:
    wp.synchronize_device(self.device)


@dataclasses.dataclass
class DeviceBank:
  """Stored states on the simulation device (rows index states)."""

  qpos: wp.array
  qvel: wp.array
  ctrl: wp.array
  contacts: wp.array

  @classmethod
  def from_numpy(cls, qpos, qvel, ctrl, device: str, contacts=None) -> "DeviceBank":
    if contacts is None:
      contacts = np.zeros((len(qpos), NLINKS), dtype=np.int32)
    with wp.ScopedDevice(device):
      arrays = [wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=float) for a in (qpos, qvel, ctrl)]
      return cls(*arrays, wp.array(np.ascontiguousarray(contacts, dtype=np.int32), dtype=int))
