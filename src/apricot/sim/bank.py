"""Initial-state banks: generation in the batched simulator, and the file format.

A bank is an .npz of per-state rows (qpos, qvel, ctrl, shape_id, friction, contacts, and
for states part-way through a crossing the crossing's start sides and stage) plus a format
tag and version; it is written atomically (temp file + rename) and read
with allow_pickle=False, so a bank file can never run code.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import mujoco
import numpy as np

from apricot.errors import ApricotError
from apricot.files import atomic_write
from apricot.sim.grasp import Grasp, HoldCriteria, load_grasp, noisy_starts, settle_and_hold
from apricot.sim.scene import compile_scene
from apricot.sim.shapes import ALL_SHAPES, shape_ids
from apricot.sim.worlds import NLINKS, Sim, SimConfig

BANK_FORMAT = "apricot-bank"
BANK_VERSION = 2
"""2: banks of the upright grasp (grasp file version 2). Version-1 banks hold the old grasp,
whose fingers point far from −z."""


class BankError(ApricotError):
  """A bank file that is missing, malformed, or of another format or version."""


@dataclasses.dataclass
class Bank:
  qpos: np.ndarray  # (n, nq)
  qvel: np.ndarray  # (n, nv)
  ctrl: np.ndarray  # (n, nu)
  shape_id: np.ndarray  # (n,) int32, index into ALL_SHAPES
  friction: np.ndarray  # (n,)
  contacts: np.ndarray  # (n, 12) per-link contact flags at the stored state
  source: str = "sim"
  """What made the states: 'sim' (generated), or 'task@checkpoint' for chained banks."""
  start_side: np.ndarray | None = None
  """(n, 4) float32: each finger's side of the mid-plane when its crossing began (±1), for
  states part-way through a crossing; 0 (the default) = the side where the state has it."""
  stage: np.ndarray | None = None
  """(n,) int8: the crossing progress the state starts with (0, 1 over the top, 2 down the far side)."""

  def __post_init__(self):
    n = len(self.qpos)
    if self.start_side is None:
      self.start_side = np.zeros((n, 4), dtype=np.float32)
    if self.stage is None:
      self.stage = np.zeros(n, dtype=np.int8)

  def __len__(self) -> int:
    return len(self.qpos)

  def select(self, rows) -> "Bank":
    return dataclasses.replace(self, **{k: getattr(self, k)[rows] for k in _ARRAYS})


_ARRAYS = ("qpos", "qvel", "ctrl", "shape_id", "friction", "contacts", "start_side", "stage")
_LAYOUT = {"qpos": ("f", 2), "qvel": ("f", 2), "ctrl": ("f", 2), "shape_id": ("iu", 1), "friction": ("f", 1),
           "contacts": ("iub", 2), "start_side": ("f", 2), "stage": ("iu", 1)}
"""(numpy dtype kinds, rank) of each array: float states, integer shape ids and stages (a float
or bool shape id would be truncated or misread in the kernels), 0/1 contact flags."""
_KIND_WORDS = {"f": "floats", "iu": "integers", "iub": "integers or booleans"}
_OPTIONAL = ("start_side", "stage")
"""Written since crossing starts exist; a bank without them starts every crossing afresh."""


def concat_banks(banks: list[Bank], source: str) -> Bank:
  """The banks' rows one after the other."""
  return Bank(**{k: np.concatenate([getattr(b, k) for b in banks]) for k in _ARRAYS}, source=source)


def save_bank(path: str | Path, bank: Bank) -> None:
  path = Path(path)
  if not path.parent.is_dir():
    raise BankError(f"output folder does not exist: {path.parent}")

  def write(tmp):
    with open(tmp, "wb") as f:
      np.savez(f, format=np.array(BANK_FORMAT), version=np.array(BANK_VERSION), source=np.array(bank.source),
               **{k: getattr(bank, k) for k in _ARRAYS})

  atomic_write(path, write)


def load_bank(path: str | Path, nq: int | None = None, nv: int | None = None, nu: int | None = None) -> Bank:
  """Read and validate a bank; sizes are checked against a model when given."""
  path = Path(path)
  if not path.is_file():
    raise BankError(f"bank file not found: {path}")
  try:
    with np.load(path, allow_pickle=False) as z:
      data = {k: z[k] for k in z.files}
  except Exception as exc:
    raise BankError(f"bank file {path} is not a readable .npz: {exc}") from None
  if str(data.get("format", "")) != BANK_FORMAT:
    raise BankError(f"{path} is not an apricot bank (format tag missing or wrong)")
  if int(data.get("version", -1)) == 1:
    raise BankError(f"{path} is out of date: the bank was made before the upright grasp (bank version 1); "
                    f"rebuild it with `apricot states --out {path}`")
  if int(data.get("version", -1)) != BANK_VERSION:
    raise BankError(f"{path} has bank version {int(data.get('version', -1))}; this apricot reads version {BANK_VERSION}")
  missing = [k for k in _ARRAYS if k not in data and k not in _OPTIONAL]
  if missing:
    raise BankError(f"{path} lacks {', '.join(missing)}")
  for k, (kinds, ndim) in _LAYOUT.items():
    if k in data:
      a = data[k]
      if a.dtype.kind not in kinds or a.ndim != ndim:
        raise BankError(f"{path}: {k} is a {a.ndim}-D {a.dtype} array; a bank holds a {ndim}-D array of "
                        f"{_KIND_WORDS[kinds]}")
      if a.dtype.kind == "f" and not np.isfinite(a).all():
        rows = np.flatnonzero(~np.isfinite(a).reshape(len(a), -1).all(axis=1))
        raise BankError(f"{path}: {k} holds non-finite values (NaN or inf) in {len(rows)} row(s), first row {rows[0]}")
  n = len(data["qpos"])
  for k in _ARRAYS:
    if k in data and len(data[k]) != n:
      raise BankError(f"{path}: {k} has {len(data[k])} rows, qpos has {n}")
  for k, want in (("qpos", nq), ("qvel", nv), ("ctrl", nu), ("contacts", NLINKS)):
    if want is not None and (data[k].ndim != 2 or data[k].shape[1] != want):
      raise BankError(f"{path}: {k} has shape {data[k].shape}, the model needs (n, {want})")
  side = data.get("start_side")
  if side is not None and (side.shape != (n, 4) or not np.isin(side, (-1, 0, 1)).all()):
    raise BankError(f"{path}: start_side must be (n, 4) with values -1, 0 or 1")
  if "stage" in data and (data["stage"].shape != (n,) or not np.isin(data["stage"], (0, 1, 2)).all()):
    raise BankError(f"{path}: stage must be (n,) with values 0, 1 or 2")
  if not np.isin(data["contacts"], (0, 1)).all():
    raise BankError(f"{path}: contacts must hold 0/1 flags")
  sid = data["shape_id"]
  if n and (sid.min() < 0 or sid.max() >= len(ALL_SHAPES)):
    raise BankError(f"{path}: shape ids outside 0..{len(ALL_SHAPES) - 1}")
  if n == 0:
    raise BankError(f"{path} holds no states")
  return Bank(**{k: data[k] for k in _ARRAYS if k in data}, source=str(data.get("source", "sim")))


JOINT_MARGIN = 0.15
"""rad (or m) a stored hand joint may lie beyond its range: settled grasps and crossing starts
press a little past their limits (soft constraints); a state further out is not one the hand
reached."""
CTRL_MARGIN = 0.15
"""rad a stored joint command may lie beyond its actuator's control range."""
OBJECT_REACH = 0.10
"""m the object may be from where the scene puts it at the grasp: chained banks move it by
less than a primitive's drop distance (4 cm) per primitive; a state further away has dropped it."""
QUAT_TOLERANCE = 1e-3
"""|‖q‖ − 1| of the object's orientation (float32 banks hold ~1e-7)."""
MAX_FRICTION = 10.0
MAX_SPEED = 200.0
"""rad/s or m/s: EnvConfig.max_speed, above which the env resets a world as blown up."""


@functools.lru_cache(maxsize=1)
def scene_model() -> mujoco.MjModel:
  """The compiled scene the banks' states belong to (compiled once per process)."""
  return compile_scene()[1]


def validate_bank(bank: Bank, model: mujoco.MjModel | None = None, shape_set: str | None = "train",
                  max_speed: float = MAX_SPEED, where: str = "the bank") -> None:
  """A bank's contents against the model before any world starts from it: sizes, finite
  values, hand joints within their ranges (plus JOINT_MARGIN), commands within the control
  ranges, a unit quaternion and the object near the hand, speeds below max_speed, sane
  friction, 0/1 contact flags, and (shape_set given) only that set's shapes — training uses the
  train shapes, the grid's are held out for evaluation."""
  model = model if model is not None else scene_model()
  n = len(bank)
  if n == 0:
    raise BankError(f"{where} holds no states")
  for k, want in (("qpos", model.nq), ("qvel", model.nv), ("ctrl", model.nu), ("contacts", NLINKS),
                  ("start_side", 4)):
    a = np.asarray(getattr(bank, k))
    if a.ndim != 2 or a.shape != (n, want):
      raise BankError(f"{where}: {k} has shape {a.shape}, the model needs ({n}, {want})")
  for k in ("shape_id", "friction", "stage"):
    if np.asarray(getattr(bank, k)).shape != (n,):
      raise BankError(f"{where}: {k} has shape {np.asarray(getattr(bank, k)).shape}, expected ({n},)")
  for k in ("qpos", "qvel", "ctrl", "friction", "start_side"):
    _rows(where, k, ~np.isfinite(np.asarray(getattr(bank, k), float)), "holds non-finite values (NaN or inf)")
  qpos = np.asarray(bank.qpos, float)
  for j in range(model.njnt):
    adr = int(model.jnt_qposadr[j])
    kind = int(model.jnt_type[j])
    if kind == int(mujoco.mjtJoint.mjJNT_FREE):
      pos, quat = qpos[:, adr:adr + 3], qpos[:, adr + 3:adr + 7]
      far = np.linalg.norm(pos - model.qpos0[adr:adr + 3], axis=1) > OBJECT_REACH
      _rows(where, "qpos", far, f"puts the object more than {100 * OBJECT_REACH:g} cm from the hand's grasp")
      _rows(where, "qpos", np.abs(np.linalg.norm(quat, axis=1) - 1.0) > QUAT_TOLERANCE,
            "holds an object orientation that is not a unit quaternion")
    elif model.jnt_limited[j] and kind in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
      lo, hi = model.jnt_range[j]
      out = (qpos[:, adr] < lo - JOINT_MARGIN) | (qpos[:, adr] > hi + JOINT_MARGIN)
      name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
      _rows(where, "qpos", out, f"puts joint {name} outside its range [{lo:.3f}, {hi:.3f}] (+{JOINT_MARGIN} margin)")
  ctrl = np.asarray(bank.ctrl, float)
  lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
  limited = model.actuator_ctrllimited.astype(bool)
  out = ((ctrl < lo - CTRL_MARGIN) | (ctrl > hi + CTRL_MARGIN)) & limited
  _rows(where, "ctrl", out, f"holds joint commands outside the actuators' ranges (+{CTRL_MARGIN} margin)")
  _rows(where, "qvel", np.abs(np.asarray(bank.qvel, float)) > max_speed,
        f"holds speeds above {max_speed:g} (rad/s or m/s): a blown-up state")
  friction = np.asarray(bank.friction, float)
  _rows(where, "friction", (friction <= 0) | (friction > MAX_FRICTION), f"outside (0, {MAX_FRICTION:g}]")
  _rows(where, "contacts", ~np.isin(np.asarray(bank.contacts), (0, 1)), "holds contact flags other than 0 and 1")
  _rows(where, "start_side", ~np.isin(np.asarray(bank.start_side), (-1, 0, 1)), "holds values other than -1, 0, 1")
  _rows(where, "stage", ~np.isin(np.asarray(bank.stage), (0, 1, 2)), "holds stages other than 0, 1, 2")
  sid = np.asarray(bank.shape_id)
  if sid.dtype.kind not in "iu":
    raise BankError(f"{where}: shape_id is {sid.dtype}; shape ids are integers")
  _rows(where, "shape_id", (sid < 0) | (sid >= len(ALL_SHAPES)), f"holds shape ids outside 0..{len(ALL_SHAPES) - 1}")
  if shape_set is not None:
    allowed = shape_ids(shape_set)
    foreign = ~np.isin(sid, allowed)
    if foreign.any():
      others = sorted({int(s) for s in sid[foreign]})
      raise BankError(f"{where} holds shapes outside the {shape_set} set (ids {', '.join(map(str, others[:8]))}"
                      f"{' …' if len(others) > 8 else ''} in {int(foreign.sum())} rows); a {shape_set} run takes "
                      f"only the {shape_set} shapes ({', '.join(map(str, allowed))})")


def _rows(where: str, field: str, bad: np.ndarray, what: str) -> None:
  """Refuse when any row is flagged: one line naming the field, the count and the first row."""
  bad = np.asarray(bad)
  rows = bad.reshape(len(bad), -1).any(axis=1) if bad.ndim > 1 else bad
  if rows.any():
    first = int(np.flatnonzero(rows)[0])
    raise BankError(f"{where}: {field} {what} in {int(rows.sum())} row(s), first row {first}")


@dataclasses.dataclass(frozen=True)
class BankConfig:
  num_envs: int = 64
  device: str | None = None
  seed: int = 0
  shape_set: str = "train"
  control_iters: int = 50
  pos_noise: float = 0.002
  """Uniform noise on the object position [m]."""
  yaw_noise: float = np.radians(3.0)
  """Uniform noise on the object yaw [rad]."""
  ctrl_noise: float = 0.05
  """Uniform noise on the joint commands [rad]."""
  criteria: HoldCriteria = HoldCriteria()


@dataclasses.dataclass
class BankReport:
  bank: Bank
  tried: np.ndarray  # per shape of the set
  kept: np.ndarray
  shapes: np.ndarray  # shape ids of the set
  seconds: float
  theta: np.ndarray | None = None
  """(len(bank), 4) pointing angles θ of T, I, M, R at each kept state [rad] (docs/design.md §5)."""


def generate_bank(cfg: BankConfig, grasp: Grasp | None = None) -> BankReport:
  """Noisy grasps settled and held in N worlds; keep the ones that hold (docs/design.md §7)."""
  start_time = time.time()
  grasp = grasp or load_grasp()
  ids = shape_ids(cfg.shape_set)
  world_shapes = ids[np.arange(cfg.num_envs) % len(ids)]
  sim = Sim(SimConfig(num_envs=cfg.num_envs, device=cfg.device, shape_set=cfg.shape_set, seed=cfg.seed),
            world_shapes=world_shapes)
  if grasp.start_qpos.shape != (len(ALL_SHAPES), sim.nhand):
    raise BankError(f"grasp start poses have shape {grasp.start_qpos.shape}, "
                    f"expected ({len(ALL_SHAPES)}, {sim.nhand})")
  rng = np.random.default_rng(cfg.seed)
  qpos = noisy_starts(grasp, sim, world_shapes, rng, cfg.pos_noise, cfg.yaw_noise)
  lo, hi = sim.mjm.actuator_ctrlrange[:, 0], sim.mjm.actuator_ctrlrange[:, 1]
  target = np.clip(grasp.ctrl + rng.uniform(-cfg.ctrl_noise, cfg.ctrl_noise, (cfg.num_envs, sim.mjm.nu)), lo, hi)
  hold = settle_and_hold(sim, qpos, target, cfg.control_iters, cfg.criteria)
  held = hold.held
  bank = Bank(qpos=sim.qpos.cpu().numpy(), qvel=sim.qvel.cpu().numpy(), ctrl=sim.ctrl.cpu().numpy(),
              shape_id=world_shapes.astype(np.int32), friction=sim.world_friction.astype(np.float32),
              contacts=sim.contacts.cpu().numpy().astype(np.int8)).select(held)
  tried = np.array([(world_shapes == s).sum() for s in ids])
  kept = np.array([(world_shapes[held] == s).sum() for s in ids])
  return BankReport(bank=bank, tried=tried, kept=kept, shapes=ids, seconds=time.time() - start_time,
                    theta=hold.theta[held])


def format_report(report: BankReport) -> str:
  """Keep rate and mean Σθ of the holding fingers T, I, M per shape, then each finger's mean θ."""
  theta = report.theta
  if theta is None:
    theta = np.full((len(report.bank), 4), np.nan)
  theta = np.degrees(theta)
  tim = theta[:, :3].sum(axis=1)
  ids = report.bank.shape_id

  def mean(x) -> str:
    return f"{np.mean(x):.1f}" if len(x) else "-"

  lines = [f"{'shape':<14}{'kept':>8}{'tried':>8}{'rate':>8}{'sum T+I+M':>12}"]
  for sid, t, k in zip(report.shapes, report.tried, report.kept):
    rate = k / t if t else float("nan")
    lines.append(f"{ALL_SHAPES[sid].name:<14}{k:>8d}{t:>8d}{rate:>8.1%}{mean(tim[ids == sid]) + ' deg':>12}")
  total_t, total_k = report.tried.sum(), report.kept.sum()
  lines.append(f"{'all':<14}{total_k:>8d}{total_t:>8d}{total_k / max(total_t, 1):>8.1%}{mean(tim) + ' deg':>12}")
  lines.append("mean pointing angle over the bank: "
               + ", ".join(f"{f} {mean(theta[:, i])} deg" for i, f in enumerate("TIMR")))
  return "\n".join(lines)
