"""A start-state curriculum harvested from the policy's own rollouts.

PPO learns the step down the far side once episodes start near it, and then carries it back to
crossings from the grasp. So while it trains, the crossing states its own rollouts reach with the
object held — the crossing finger over the top past the mid-plane, or down the far side — are kept
in an archive on the device, and a share of the episodes restarts from them (reverse curriculum,
Florensa et al. 2017; an archive of visited states, as Go-Explore keeps). Each archived start
tracks how often the policy succeeds from it, and starts are drawn with weight p(1 − p): the ones
it succeeds from about half the time (as SGS's balanced sampler does). The two kinds of state are
kept and drawn in set shares: a policy that lies over the top harvests that kind by the thousand
while the far side, where the attach is learnt, stays rare. For the same reason the posed seeds
(`seed`) stay for the whole run, those down the far side with a set share of its draws, and where
a refresh harvests more far-side states than it takes in it takes the deepest: such a policy
rounds the far rim by the thousand, and from the rim it goes back over the top. The rest of the
episodes, at least `own_share` of them, start from the task's own bank: those are the figures
that count.

Harvesting is torch work on the device after each env step (no host round trip in the captured
step); merging the harvest, re-weighting and handing the archive to the env happen between
iterations.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.sim.shapes import ALL_SHAPES

OVER_TOP, FAR_SIDE = 0, 1
"""The two kinds of harvested state: over the top past the mid-plane (stage 1), down the far side (stage 2)."""
KINDS = ("over_top", "far_side")


@dataclasses.dataclass(frozen=True)
class CurriculumConfig:
  capacity: int = 32768
  """Archived start states at most (kept on the device)."""
  own_share: float = 0.5
  """Share of the episodes that start from the task's own bank, in (0, 1]."""
  refresh_every: int = 2
  """Iterations between merging the harvest into the archive and re-weighting it."""
  harvest_probability: float = 0.25
  """Chance that a step's qualifying state replaces the world's slot, so that slots sample the
  whole episode rather than its last qualifying step."""
  memory: float = 8.0
  """Episodes an archived start's success estimate remembers (older outcomes fade)."""
  min_weight: float = 0.02
  """Floor of a start's weight p(1 − p), so that solved or hopeless starts are still drawn now and then."""
  far_side_share: float = 0.2
  """Of the archive's episodes, the share that starts down the far side (the rest over the top),
  in every shape whose archive holds both kinds; also the far side's share of the capacity.
  0.2 is what the archive held while the CPU's runs learnt the primitive; at 0.5 the policy
  learnt the attach from the far side but not to detach from the grasp (docs/training.md)."""
  intake: float = 0.125
  """Newly harvested states that join a kind per refresh, at most, as a share of the kind's
  capacity (beyond it a random subset over the top, the deepest down the far side). At 32,768
  worlds one refresh harvests about a third of the capacity; without a bound the archive would
  turn over before its starts' outcomes are known."""
  seed_share: float = 0.25
  """Of the far side's draws in a shape, the share of its posed seeds (where the shape has both
  seeds and harvested far-side states), in [0, 1]; the seeds over the top are drawn with that
  kind's harvest by weight. No seed is evicted: once tried and failed a seed weighs less than any
  untried harvest, and at 32,768 worlds the harvest is what the policy does most, so the far
  side's seeds lost their place (docs/training.md, run 34). At half of both kinds' draws the
  policy learnt to lie over the top first (run 37)."""

  def __post_init__(self):
    if not 0.0 < self.own_share <= 1.0:
      raise ApricotError(f"the own-bank share must be in (0, 1], got {self.own_share}")
    if self.capacity <= 0 or self.refresh_every <= 0:
      raise ApricotError("the curriculum's capacity and refresh interval must be positive")
    if not 0.0 <= self.far_side_share <= 1.0:
      raise ApricotError(f"the far-side share must be in [0, 1], got {self.far_side_share}")
    if not 0.0 < self.intake <= 1.0:
      raise ApricotError(f"the curriculum's intake must be in (0, 1], got {self.intake}")
    if not 0.0 <= self.seed_share <= 1.0:
      raise ApricotError(f"the seeds' share must be in [0, 1], got {self.seed_share}")

  def kind_share(self, kind: int) -> float:
    return self.far_side_share if kind == FAR_SIDE else 1.0 - self.far_side_share

  def part_share(self, posed: int) -> float:
    """Of the far side's draws, the posed seeds' (posed = 1) or the harvest's (0)."""
    return self.seed_share if posed else 1.0 - self.seed_share

  def kind_capacity(self, kind: int) -> int:
    """Archived states of one kind at most (the two add up to `capacity`)."""
    far = round(self.capacity * self.far_side_share)
    return far if kind == FAR_SIDE else self.capacity - far


def start_weight(successes: torch.Tensor, episodes: torch.Tensor, floor: float) -> torch.Tensor:
  """p(1 − p) with p = (s + 1) / (n + 2) (Laplace): 0.25 for an untried start, most for the
  starts succeeded from about half the time, `floor` at least."""
  p = (successes + 1.0) / (episodes + 2.0)
  return (p * (1.0 - p)).clamp(min=floor)


class Curriculum:
  """The archive of one run's env (built with archive_capacity = cfg.capacity)."""

  def __init__(self, env: ApricotEnv, cfg: CurriculumConfig, seed: int = 0):
    if env.archive_capacity < cfg.capacity:
      raise ApricotError(f"the env reserves {env.archive_capacity} archive rows, the curriculum needs {cfg.capacity}")
    self.env, self.cfg = env, cfg
    self.finger = env.cfg.crossing_finger
    self.others = [f for f in range(4) if f != self.finger]
    n, dev, m = env.num_envs, env.device, env.sim.mjm
    self.generator = torch.Generator(device=dev).manual_seed(seed + 977)
    z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype, device=dev)  # noqa: E731
    self.slots = {"qpos": z(n, 2, m.nq), "qvel": z(n, 2, m.nv), "ctrl": z(n, 2, m.nu),
                  "contacts": z(n, 2, env.sim.contacts.shape[1], dtype=torch.int32), "start_side": z(n, 2, 4),
                  "depth": z(n, 2)}
    self.slot_valid = z(n, 2, dtype=torch.bool)
    self.shape_id = torch.as_tensor(env.sim.world_shapes, dtype=torch.int64, device=dev)
    self.archive = {k: v.new_zeros((0, *v.shape[2:])) for k, v in self.slots.items()}
    self.archive.update(shape_id=z(0, dtype=torch.int64), kind=z(0, dtype=torch.int64), episodes=z(0),
                        successes=z(0), posed=z(0, dtype=torch.bool))
    """`depth`: the crossing tip's centre below the upper surface when harvested (m; NaN for a
    seed); `posed`: a seed, kept for the run."""
    self.iterations = 0
    env.step_hooks.append(self.harvest)

  # -- every step, on the device ------------------------------------------------------------

  def harvest(self, env: ApricotEnv) -> None:
    """Keep this step's crossing states with the object held: not ended this step, not
    terminated, the three other fingers touching, each on its start side (one walked around the
    object's end leaves no attach that ends the primitive); over the top past the mid-plane, or
    down the far side with the tips clockwise T, I, M, R (out of that order neither). (Done worlds
    already hold their next start; their state is not this step's.) The tip's depth below the
    upper surface goes with the state."""
    f = self.finger
    home = (env.side[:, self.others] * env.start_side[:, self.others] > 0).all(dim=1)
    held = (env.dones == 0) & (env.terminated == 0) & (env.touch[:, self.others] != 0).all(dim=1) & home
    past = env.side[:, f] * env.start_side[:, f] < 0
    kinds = torch.stack([held & (env.stage == 1) & past, held & (env.stage == 2) & (env.order_ok != 0)], dim=1)
    draw = torch.rand(kinds.shape, generator=self.generator, device=env.device) < self.cfg.harvest_probability
    take = kinds & draw
    sim = env.sim
    for name, now in (("qpos", sim.qpos), ("qvel", sim.qvel), ("ctrl", sim.ctrl), ("contacts", sim.contacts),
                      ("start_side", env.start_side), ("depth", env.dz[:, f])):
      slot = self.slots[name]
      mask = take.view(*take.shape, *([1] * (slot.dim() - 2)))
      slot.copy_(torch.where(mask, now.unsqueeze(1).to(slot.dtype), slot))
    self.slot_valid |= take

  # -- between iterations -------------------------------------------------------------------

  def after_iteration(self) -> dict[str, float] | None:
    """Every refresh_every iterations: fold the outcomes into the estimates, merge the harvest,
    re-weight and hand the archive to the env. Returns the logged figures when it refreshed."""
    self.iterations += 1
    if self.iterations % self.cfg.refresh_every:
      return None
    self._fold_outcomes()
    harvested = self._merge_harvest()
    self._publish()
    return self.figures(harvested)

  def _fold_outcomes(self) -> None:
    stats, lo = self.env.episode_stats, self.env.own_bank_size
    m = len(self.archive["episodes"])
    n = self.archive["episodes"] + stats.row_episodes[lo:lo + m]
    s = self.archive["successes"] + stats.row_successes[lo:lo + m]
    fade = (self.cfg.memory / n.clamp(min=self.cfg.memory)).clamp(max=1.0)
    self.archive["episodes"], self.archive["successes"] = n * fade, s * fade
    stats.row_episodes.zero_()
    stats.row_successes.zero_()

  def seed(self, bank) -> int:
    """Start the archive with a bank's states part-way through the crossing (`apricot
    crossing-starts`: stage 1 over the top, 2 down the far side), as untried starts kept for the
    whole run (down the far side with `seed_share` of its draws); handed to the env at once.
    Returns how many were added."""
    rows = np.flatnonzero(np.asarray(bank.stage) > 0)
    dev = self.env.device
    t = lambda a, dtype=torch.float32: torch.as_tensor(np.asarray(a)[rows], dtype=dtype, device=dev)  # noqa: E731
    new = {"qpos": t(bank.qpos), "qvel": t(bank.qvel), "ctrl": t(bank.ctrl), "contacts": t(bank.contacts, torch.int32),
           "start_side": t(bank.start_side), "shape_id": t(bank.shape_id, torch.int64),
           "kind": (t(bank.stage, torch.int64) - 1).clamp(0, 1)}
    new["depth"] = torch.full((len(rows),), float("nan"), device=dev)
    new["posed"] = torch.ones(len(rows), dtype=torch.bool, device=dev)
    self._merge(new, bounded_intake=False)
    self._publish()
    return len(rows)

  def _merge_harvest(self) -> int:
    """Append the valid slots (see _merge) and empty them."""
    valid = self.slot_valid.reshape(-1)
    new = {k: v.reshape(-1, *v.shape[2:])[valid] for k, v in self.slots.items()}
    new["shape_id"] = self.shape_id.repeat_interleave(2)[valid]
    new["kind"] = torch.arange(2, device=self.env.device).repeat(self.env.num_envs)[valid]
    new["posed"] = torch.zeros(len(new["qpos"]), dtype=torch.bool, device=self.env.device)
    self._merge(new)
    self.slot_valid.zero_()
    return len(new["qpos"])

  def _merge(self, new: dict, bounded_intake: bool = True) -> None:
    """Append untried states (weight 0.25), at most `intake` of a kind's capacity per refresh
    (all untried alike: a random subset over the top, the deepest down the far side); beyond a
    kind's capacity keep its seeds and its highest-weighted states."""
    count, dev = len(new["qpos"]), self.env.device
    new["episodes"], new["successes"] = torch.zeros(count, device=dev), torch.zeros(count, device=dev)
    if bounded_intake:
      new = self._within(new, lambda kind: max(1, int(self.cfg.intake * self.cfg.kind_capacity(kind))),
                         by_depth=True)
    self.archive = self._within({k: torch.cat([self.archive[k], new[k]]) for k in self.archive},
                                self.cfg.kind_capacity)

  def _within(self, states: dict, most, by_depth: bool = False) -> dict:
    """Of each kind, `most(kind)` states in all (all when fewer): its seeds, then its highest-weighted
    states, ties broken at random (with `by_depth` the far side's deepest instead)."""
    weight, keep = self.weights(states), []
    for kind in range(len(KINDS)):
      rows = torch.nonzero(states["kind"] == kind).squeeze(1)
      if len(rows) > most(kind):
        rank = states["depth"][rows].nan_to_num(nan=0.0) if by_depth and kind == FAR_SIDE else weight[rows]
        score = rank + 1e-4 * torch.rand(len(rows), generator=self.generator, device=rows.device)
        score = torch.where(states["posed"][rows], torch.inf, score)
        rows = rows[torch.topk(score, most(kind)).indices]
      keep.append(rows)
    rows = torch.cat(keep)
    return {k: v[rows] for k, v in states.items()}

  def weights(self, archive: dict | None = None) -> torch.Tensor:
    a = self.archive if archive is None else archive
    return start_weight(a["successes"], a["episodes"], self.cfg.min_weight)

  def draw_weights(self) -> torch.Tensor:
    """The weights the env draws by (per world shape): p(1 − p) within each kind (down the far
    side within its seeds and within its harvest, the two scaled to their shares, `seed_share`),
    the kinds scaled to their shares of the shape's draws (`far_side_share`); a part or kind the
    shape lacks leaves its share to the other."""
    a, w = self.archive, self.weights()
    if not len(w):
      return w
    part_of = (a["posed"] & (a["kind"] == FAR_SIDE)).long()  # 1: a far-side seed
    key = 4 * a["shape_id"] + 2 * a["kind"] + part_of  # (shape, kind, part)
    total = torch.zeros(4 * len(ALL_SHAPES), device=w.device).scatter_add_(0, key, w).view(-1, 2, 2)
    part = torch.tensor([self.cfg.part_share(p) for p in (0, 1)], device=w.device)
    part = (total > 0).float() * part
    part = part / part.sum(dim=2, keepdim=True).clamp(min=1e-12)
    share = torch.tensor([self.cfg.kind_share(k) for k in range(len(KINDS))], device=w.device)
    mix = (total.sum(dim=2) > 0).float() * share
    mix = mix / mix.sum(dim=1, keepdim=True).clamp(min=1e-12)
    scale = part * mix.unsqueeze(2)
    return w / total.view(-1)[key] * scale.view(-1)[key]

  def _publish(self) -> None:
    a = self.archive
    stage = (a["kind"] + 1).to(torch.int32)  # the highest stage the state has reached: 1 or 2
    self.env.set_archive(a["qpos"], a["qvel"], a["ctrl"], a["contacts"], a["shape_id"], a["start_side"], stage,
                         self.draw_weights(), share=1.0 - self.cfg.own_share)

  def figures(self, harvested: int = 0) -> dict[str, float]:
    a = self.archive
    size = len(a["qpos"])
    tried = a["episodes"] > 0.5
    p = (a["successes"] / a["episodes"].clamp(min=1e-6))[tried]
    far = a["depth"][(a["kind"] == FAR_SIDE) & ~a["posed"]]
    return {"Curriculum/archive_size": float(size), "Curriculum/harvested": float(harvested),
            "Curriculum/seeds": float(a["posed"].sum()),
            "Curriculum/far_side_depth_mm": 1000.0 * float(far.quantile(0.5)) if len(far) else 0.0,
            **{f"Curriculum/{name}_share": float((a["kind"] == k).float().mean()) if size else 0.0
               for k, name in enumerate(KINDS)},
            "Curriculum/start_success_mean": float(p.mean()) if len(p) else 0.0,
            "Curriculum/own_share": self.cfg.own_share}

  # -- checkpoints --------------------------------------------------------------------------

  def state_dict(self) -> dict:
    return {"config": dataclasses.asdict(self.cfg), "iterations": self.iterations,
            "archive": {k: v.cpu() for k, v in self.archive.items()}}

  def load_state_dict(self, state: dict) -> None:
    """The archive and its estimates as a checkpoint stored them; handed to the env at once (an
    archive stored without depths or seed marks holds no seeds, depths unknown)."""
    try:
      stored = dict(state["archive"])
      size = len(stored["qpos"])
      stored.setdefault("depth", torch.full((size,), float("nan")))
      stored.setdefault("posed", torch.zeros(size, dtype=torch.bool))
      archive = {k: stored[k].to(self.env.device) for k in self.archive}
      size = len(archive["qpos"])
      ok = all(len(v) == size for v in archive.values()) and archive["qpos"].shape[1:] == self.archive["qpos"].shape[1:]
    except (KeyError, TypeError, AttributeError):
      ok = False
    if not ok:
      raise ApricotError("the checkpoint's curriculum state is malformed")
    self.archive = self._within(archive, self.cfg.kind_capacity)
    self.iterations = int(state.get("iterations", 0))
    self._publish()
