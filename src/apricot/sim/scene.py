"""The scene: the authored hand plus a free superquadric object, one mesh per shape."""

from __future__ import annotations

import dataclasses
import functools
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from apricot.errors import ApricotError
from apricot.files import save_text
from apricot.kernels.superquadric import surface_points
from apricot.sim.shapes import ALL_SHAPES, Shape

OBJECT_BODY = "object"
OBJECT_GEOM = "object"
FINGERS = ("th", "ff", "mf", "rf")
"""Finger order used everywhere: T, I, M, R."""
FINGER_LINKS = ("proximal", "middle", "distal")
TIP_SITES = tuple(f"{f}tip" for f in FINGERS)


def finger_actuators(model: mujoco.MjModel, finger: int) -> list[int]:
  """Indices of the actuators that move finger 0..3 (T, I, M, R): those named A_<FINGER>J…."""
  prefix = f"A_{FINGERS[finger].upper()}J"
  ids = [i for i in range(model.nu) if (model.actuator(i).name or "").startswith(prefix)]
  if not ids:
    raise ApricotError(f"the hand model has no actuator named {prefix}…")
  return ids


@dataclasses.dataclass(frozen=True)
class SceneConfig:
  hand_xml: str | None = None
  """MJCF of the hand; None: the authored Shadow Hand Lite shipped with apricot."""
  object_pos: tuple[float, float, float] = (0.0175, 0.015, -0.028)
  """Object centre in the world frame at the grasp (the palm hangs above it)."""
  object_density: float = 500.0
  """kg/m^3 (wood-like): a 27.5 mm deep shape weighs about 0.15 kg."""
  object_condim: int = 3
  """MuJoCo contact dimension of the object's contacts: 3 (point contacts, what every shipped
  policy was trained under) or 4 / 6, which add torsional (and rolling) friction, as a soft
  fingertip's contact patch has (docs/training.md, run B13)."""
  object_torsional_friction: float = 0.01
  """m: torsional friction coefficient of the object's contacts where object_condim >= 4
  (Menagerie's Shadow Hand scene uses 0.01 for its object); the sliding one is drawn per world."""
  lifted_finger: int | None = None
  """0..3 = T, I, M, R: that finger's links collide with nothing, as if it were lifted off, so that
  a zero-action episode shows what the three others hold on their own (`apricot states`' hold
  check); None (default): every finger collides."""


def default_hand_xml() -> Path:
  return Path(str(resources.files("apricot.robots") / "shadow_hand_lite" / "shadow_hand_lite.xml"))


class SceneError(ApricotError):
  """The hand MJCF is missing or malformed."""


def load_hand_spec(path: str | Path | None) -> mujoco.MjSpec:
  path = Path(path) if path is not None else default_hand_xml()
  if not path.is_file():
    raise SceneError(f"hand MJCF not found: {path}")
  try:
    spec = mujoco.MjSpec.from_file(str(path))
    spec.compile()
  except Exception as exc:  # mujoco raises ValueError with the parser's message
    raise SceneError(f"hand MJCF {path} is malformed: {str(exc).splitlines()[0]}") from None
  return spec


def build_spec(cfg: SceneConfig = SceneConfig(), shapes: tuple[Shape, ...] = ALL_SHAPES) -> mujoco.MjSpec:
  """Hand + object. The object geom uses mesh 0; each world picks its own mesh later."""
  spec = load_hand_spec(cfg.hand_xml)
  if cfg.lifted_finger is not None:
    for link in FINGER_LINKS:
      geom = spec.geom(f"{FINGERS[cfg.lifted_finger]}{link}")
      geom.contype, geom.conaffinity = 0, 0
  for i, shape in enumerate(shapes):
    mesh = spec.add_mesh()
    mesh.name = f"shape{i}"
    mesh.uservert = surface_points(shape.half_extents, shape.eps1, shape.eps2).astype(np.float32).ravel()
  body = spec.worldbody.add_body()
  body.name = OBJECT_BODY
  body.pos = cfg.object_pos
  body.add_freejoint().name = "object_free"
  geom = body.add_geom()
  geom.name = OBJECT_GEOM
  geom.type = mujoco.mjtGeom.mjGEOM_MESH
  geom.meshname = "shape0"
  geom.density = cfg.object_density
  geom.contype = 1
  geom.conaffinity = 2
  geom.condim = cfg.object_condim
  geom.friction = (1.0, cfg.object_torsional_friction, 0.0001)
  geom.priority = 1  # hand-object contacts take the object's friction (drawn per world), not max() of both
  geom.rgba = (0.85, 0.55, 0.25, 1.0)
  return spec


@dataclasses.dataclass(frozen=True)
class ShapeFields:
  """Model fields that depend on the object's mesh, one row per shape (for batching)."""

  dataid: np.ndarray
  geom_size: np.ndarray
  geom_rbound: np.ndarray
  geom_aabb: np.ndarray
  geom_pos: np.ndarray
  geom_quat: np.ndarray
  body_mass: np.ndarray
  body_subtreemass: np.ndarray
  body_inertia: np.ndarray
  body_invweight0: np.ndarray
  body_ipos: np.ndarray
  body_iquat: np.ndarray
  dof_invweight0: np.ndarray


def shape_fields(spec: mujoco.MjSpec, nshape: int) -> ShapeFields:
  """Compile the scene once per shape and read every mesh-dependent field.

  Returns whole-model rows (ngeom / nbody / nv wide) so a world's row replaces the
  shared one without index bookkeeping.
  """
  geom = spec.geom(OBJECT_GEOM)
  keep = geom.meshname
  rows: dict[str, list[np.ndarray]] = {f.name: [] for f in dataclasses.fields(ShapeFields)}
  try:
    for i in range(nshape):
      geom.meshname = f"shape{i}"
      m = spec.compile()
      rows["dataid"].append(m.geom_dataid.copy())
      for name in ("geom_size", "geom_rbound", "geom_aabb", "geom_pos", "geom_quat", "body_mass",
                   "body_subtreemass", "body_inertia", "body_invweight0", "body_ipos", "body_iquat",
                   "dof_invweight0"):
        rows[name].append(getattr(m, name).copy())
  finally:
    geom.meshname = keep
  return ShapeFields(**{k: np.stack(v) for k, v in rows.items()})


@functools.lru_cache(maxsize=4)
def cached_shape_fields(cfg: SceneConfig) -> ShapeFields:
  """shape_fields of a scene, compiled once per process (33 compiles take about a second)."""
  return shape_fields(build_spec(cfg), len(ALL_SHAPES))


def compile_scene(cfg: SceneConfig = SceneConfig()) -> tuple[mujoco.MjSpec, mujoco.MjModel]:
  spec = build_spec(cfg)
  return spec, spec.compile()


def write_scene_xml(path: str | Path, cfg: SceneConfig = SceneConfig(),
                    keyframe: tuple[np.ndarray, np.ndarray] | None = None) -> None:
  """The whole scene as one self-contained MJCF (meshes inline), e.g. for mjwarp-testspeed
  or MuJoCo's viewer; `keyframe` = (qpos, ctrl) of a state to start from (key 0)."""
  spec = build_spec(cfg)
  if keyframe is not None:
    spec.add_key(name="grasp", qpos=np.asarray(keyframe[0], float), ctrl=np.asarray(keyframe[1], float))
  spec.compile()
  save_text(path, spec.to_xml())  # atomic: a full disk leaves the previous file whole
