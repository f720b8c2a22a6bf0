"""Teacher policy for rsl-rl-lib, plugged in as "apricot.rl.models:TeacherActor" (docs/design.md §6).

μ: MLP[256, 64] ELU on the privileged h_t → z_t (size 8, tanh).
π: MLP[512, 256, 128, 64] ELU on {z_t, o_{t−2:t}} → Gaussian over Δq; with holding_init_std the
fingers that hold the object start with a smaller std than the crossing finger's; with
output_init_gain the mean starts near zero actions (orthogonal output layer of that gain).
h and o have their own running normalisers, so the student can reuse π and o's normaliser
as they are and only replace μ. hidden_privileged names terms of h_t that μ does not see (fed
their running mean): a teacher that cannot steer by what a student cannot infer from o.
"""

from __future__ import annotations

import copy
import math

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, EmpiricalNormalization, GaussianDistribution, HeteroscedasticGaussianDistribution
from tensordict import TensorDict

from apricot.errors import ApricotError
from apricot.kernels.observation import PRIV_TERMS


class TeacherActor(MLPModel):
  def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
               hidden_dims=(512, 256, 128, 64), activation: str = "elu", obs_normalization: bool = True,
               distribution_cfg: dict | None = None, encoder_dims=(256, 64), latent_dim: int = 8,
               proprio_group: str = "policy", privileged_group: str = "privileged",
               holding_init_std: float | None = None, crossing_actions: list[int] | None = None,
               output_init_gain: float | None = None, hidden_privileged: list[str] | None = None) -> None:
    if set(obs_groups[obs_set]) != {proprio_group, privileged_group}:
      raise ValueError(f"TeacherActor needs obs groups {proprio_group!r} and {privileged_group!r}, "
                       f"got {obs_groups[obs_set]}")
    self.proprio_group, self.privileged_group = proprio_group, privileged_group
    self.proprio_dim = obs[proprio_group].shape[-1]
    self.privileged_dim = obs[privileged_group].shape[-1]
    self.latent_dim = latent_dim
    super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, False, distribution_cfg)
    self.obs_normalization = obs_normalization
    self.proprio_normalizer = EmpiricalNormalization(self.proprio_dim) if obs_normalization else torch.nn.Identity()
    self.privileged_normalizer = (EmpiricalNormalization(self.privileged_dim) if obs_normalization
                                  else torch.nn.Identity())
    self.encoder = MLP(self.privileged_dim, latent_dim, list(encoder_dims), activation)
    self.register_buffer("privileged_mask", privileged_mask(hidden_privileged or [], self.privileged_dim),
                         persistent=False)
    if holding_init_std is not None:
      self._init_holding_std(float(holding_init_std), crossing_actions, output_dim)
    if output_init_gain is not None:
      last = [m for m in self.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]
      torch.nn.init.orthogonal_(last.weight, gain=float(output_init_gain))
      torch.nn.init.zeros_(last.bias)

  def _init_holding_std(self, std: float, crossing_actions: list[int] | None, output_dim: int) -> None:
    """Every action outside crossing_actions starts at `std` (the crossing finger's keep init_std)."""
    if not crossing_actions or not all(0 <= int(i) < output_dim for i in crossing_actions):
      raise ValueError(f"holding_init_std needs the crossing finger's action indices in [0, {output_dim}), "
                       f"got {crossing_actions!r}")
    if not isinstance(self.distribution, GaussianDistribution):
      raise ValueError("holding_init_std needs the GaussianDistribution (a state-independent std)")
    holding = torch.ones(output_dim, dtype=torch.bool)
    holding[torch.as_tensor([int(i) for i in crossing_actions])] = False
    with torch.no_grad():
      if self.distribution.std_type == "scalar":
        self.distribution.std_param[holding] = std
      else:
        self.distribution.log_std_param[holding] = math.log(std)

  def _get_latent_dim(self) -> int:
    return self.latent_dim + self.proprio_dim

  def encode(self, obs: TensorDict) -> torch.Tensor:
    """z_t = tanh(μ(h_t)): the latent the student learns to match."""
    h = self.privileged_normalizer(obs[self.privileged_group])
    return torch.tanh(self.encoder(h * self.privileged_mask))

  def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
    return torch.cat([self.encode(obs), self.proprio_normalizer(obs[self.proprio_group])], dim=-1)

  def update_normalization(self, obs: TensorDict) -> None:
    if self.obs_normalization:
      self.proprio_normalizer.update(obs[self.proprio_group])
      self.privileged_normalizer.update(obs[self.privileged_group])

  def as_jit(self):
    raise NotImplementedError("export the student (apricot export), not the teacher")

  def as_onnx(self, verbose: bool):
    raise NotImplementedError("export the student (apricot export), not the teacher")


def privileged_mask(hidden: list[str], dim: int) -> torch.Tensor:
  """1 where μ sees h_t, 0 on the named terms (kernels/observation.py PRIV_TERMS)."""
  mask = torch.ones(dim)
  for name in hidden:
    if name not in PRIV_TERMS:
      raise ValueError(f"hidden_privileged: unknown term {name!r}; terms: {', '.join(PRIV_TERMS)}")
    start, stop = PRIV_TERMS[name]
    mask[start:stop] = 0.0
  return mask


ACTOR_CLASSES = {"apricot.rl.models:TeacherActor": TeacherActor, "apricot.models:TeacherActor": TeacherActor}
"""The actor classes a checkpoint may name (the second is the name checkpoints were written
with before the package was split by role)."""
DISTRIBUTIONS = {"GaussianDistribution": GaussianDistribution,
                 "HeteroscedasticGaussianDistribution": HeteroscedasticGaussianDistribution}
"""The action distributions a checkpoint's actor config may name."""


def resolve_actor_class(actor_cfg: dict) -> tuple[type, dict]:
  """(class, constructor keywords) of a stored actor config, looked up in ACTOR_CLASSES: a
  checkpoint's config is data and never decides which code is imported."""
  name = actor_cfg.get("class_name") if isinstance(actor_cfg, dict) else None
  if name not in ACTOR_CLASSES:
    raise ApricotError(f"actor class {name!r} is not one of apricot's: {', '.join(ACTOR_CLASSES)}")
  kwargs = copy.deepcopy(actor_cfg)
  kwargs.pop("class_name")
  dist = kwargs.get("distribution_cfg")
  if dist is not None:
    dist_name = dist.get("class_name") if isinstance(dist, dict) else None
    if dist_name not in DISTRIBUTIONS:
      raise ApricotError(f"action distribution {dist_name!r} is not one of {', '.join(DISTRIBUTIONS)}")
    dist["class_name"] = DISTRIBUTIONS[dist_name]  # a class, so rsl-rl imports nothing by name
  return ACTOR_CLASSES[name], kwargs
