"""The environment's settings: one `EnvConfig` that holds the simulator's `SimConfig`, and the
one place that rebuilds it from what a checkpoint stored."""

from __future__ import annotations

import dataclasses

from apricot.errors import ApricotError
from apricot.kernels import reward as rw
from apricot.sim.scene import SceneConfig
from apricot.sim.worlds import SimConfig


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  sim: SimConfig = SimConfig()
  """Worlds, device, seed, friction range, physics substeps and buffer sizes."""
  crossing_finger: int = 3
  """0..3 = T, I, M, R: the finger this primitive moves to the other side."""
  reward_kind: str = "apricot"
  """'apricot' (contact-state transition reward, kernels/reward.py) or 'rotation' (baselines)."""
  reward: dict = dataclasses.field(default_factory=lambda: rw.params_to_dict(rw.params_abc()))
  """Reward parameters as a dict of RewardParams fields (default: Table II row A–C)."""
  episode_length: int = 100
  action_scale: float = 0.05
  """rad of target change per control step at |a| = 1."""
  joint_noise: float = 0.05
  """rad: U[−noise, noise] on the measured joint angles."""
  history: int = 3
  """frames of o_t kept (3 for the teacher, 30 for the student)."""
  teacher_frames: int = 3
  max_speed: float = 200.0
  """rad/s or m/s: a world faster than this is treated as blown up and reset."""

  def with_sim(self, **changes) -> "EnvConfig":
    """The same env with SimConfig fields replaced (num_envs=, device=, seed=, nconmax= …)."""
    return dataclasses.replace(self, sim=dataclasses.replace(self.sim, **changes))

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  @classmethod
  def from_dict(cls, stored: dict, **sim_changes) -> "EnvConfig":
    """An EnvConfig from `to_dict()` output (as checkpoints store it), then SimConfig fields
    replaced as given. Checkpoints written before the config held a SimConfig kept its fields
    (num_envs, device, seed, friction_range, nconmax, njmax) at the top level; those load too."""
    if not isinstance(stored, dict):
      raise ApricotError("the stored env config is not a mapping")
    env_fields = {f.name for f in dataclasses.fields(cls)} - {"sim"}
    sim_fields = {f.name for f in dataclasses.fields(SimConfig)}
    sim = dict(stored.get("sim") or {})
    for key in sim_fields & stored.keys():  # the flat layout of older checkpoints
      sim.setdefault(key, stored[key])
    sim = {k: v for k, v in sim.items() if k in sim_fields}
    if isinstance(sim.get("scene"), dict):
      sim["scene"] = SceneConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in sim["scene"].items()})
    if "friction_range" in sim:
      sim["friction_range"] = tuple(sim["friction_range"])
    fields = {k: v for k, v in stored.items() if k in env_fields}
    try:
      return cls(sim=dataclasses.replace(SimConfig(**sim), **sim_changes), **fields)
    except TypeError as exc:
      raise ApricotError(f"the stored env config does not fit this apricot: {exc}") from None
