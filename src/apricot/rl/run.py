"""What every training run shares, teacher or student: its configuration, its initial states,
the fault policy, the wall-clock budget and the distributed rank."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import torch

from apricot.env.stats import CAUSES
from apricot.env.task import TaskSpec
from apricot.env.vec_env import ApricotEnv
from apricot.kernels.contact_state import FINGER_NAMES
from apricot.errors import ApricotError, Interrupted
from apricot.rl import interrupts
from apricot.rl.checkpoint import save_checkpoint
from apricot.rl.validate import nonfinite_state
from apricot.sim.bank import Bank, BankConfig, format_report, generate_bank, load_bank, validate_bank
from apricot.sim.scene import SceneConfig
from apricot.sim.shapes import ALL_SHAPES
from apricot.sim.worlds import SimConfig


@dataclasses.dataclass(kw_only=True)
class RunConfig:
  """What one training run is asked to do; stored in its checkpoints. The student's run adds
  its own fields on top (apricot.rl.student.StudentRunConfig)."""

  task: str
  num_envs: int
  device: str | None = None
  max_iterations: int = 1000
  seed: int = 0
  log_dir: str | None = None
  resume: str | None = None
  bank: str | None = None
  max_minutes: float | None = None
  """Stop (and save) after the iteration that passes this wall-clock budget."""
  nconmax: int | None = None
  """Contacts per world; None: SimConfig's default (a student: its teacher's, or this when larger)."""
  njmax: int | None = None
  """Constraint rows per world; None as for nconmax."""
  overrides: tuple[str, ...] = ()
  """`--set KEY=VALUE` hyperparameter changes (see apricot.env.overrides)."""
  matmul: str = "tf32"
  """Float32 matmul precision of the learner's update on a GPU (see apricot.rl.precision)."""
  curriculum: bool = True
  """A teacher of a primitive trains with the start-state curriculum (apricot.rl.curriculum)."""
  own_share: float = 0.5
  """With the curriculum: the share of episodes that start from the task's own bank, in (0, 1]."""
  crossing_seeds: int = 256
  """With the curriculum and a bank without crossing starts: this many of the bank's states are
  posed part-way through the crossing (over the top past the mid-plane, down the far side) to
  seed the archive, so that the far side is in the data from the first iteration; 0: the archive
  starts empty and holds only what the policy reaches."""
  eval_interval: int = 25
  """A teacher: iterations between same-start evaluations of its deterministic policy from the
  task's own bank, once it succeeds in training (eval_from); the best is kept as model_best.pt,
  since the training figure is of a stochastic policy and, over few worlds, noisy. 0: never."""
  eval_from: float = 0.05
  """A teacher is evaluated from the first iteration whose training success from the task's own
  starts reaches this on (the training figure comes and goes while the policy learns)."""

  eval_envs: int | None = None
  """Worlds of a teacher's same-start evaluation; None: half the training worlds, 64 to 4,096."""
  stop_at: float | None = None
  """Stop (and save) after the same-start evaluation that reaches this: a teacher's success from
  its own starts, or a student's as a share of its teacher's from the same starts; a policy that
  is done need not spend the rest of the budget. None: the budget alone ends the run."""

  def eval_worlds(self) -> int:
    return self.eval_envs or min(4096, max(64, self.num_envs // 2))

  def deadline(self) -> float | None:
    return time.time() + 60 * self.max_minutes if self.max_minutes else None

  def sim_config(self) -> SimConfig:
    """The worlds this run simulates (buffer sizes: as given, else SimConfig's defaults)."""
    return SimConfig(num_envs=self.num_envs, device=self.device, seed=self.seed,
                     nconmax=self.nconmax or SimConfig.nconmax, njmax=self.njmax or SimConfig.njmax)


def resumed_overrides(stored, given, log=print) -> tuple[str, ...]:
  """A resumed run keeps the `--set` changes it was trained with; `--set` given on resume is
  applied on top of them (a later change of a key wins), and the run says which it uses."""
  stored, given = tuple(stored or ()), tuple(given or ())
  extra = tuple(g for g in given if g not in stored)
  if not extra:
    if stored:
      log(f"resuming with the checkpoint's --set {' '.join(stored)}")
    return stored
  if stored:
    log(f"resuming with the checkpoint's --set {' '.join(stored)}, then --set {' '.join(extra)} on top")
  else:
    log(f"resuming with --set {' '.join(extra)} (the checkpoint was trained without --set)")
  return stored + extra


class StopTraining(Exception):
  """Raised after a finished iteration when the wall-clock budget is spent."""


class TargetReached(StopTraining):
  """Raised after the same-start evaluation that reached RunConfig.stop_at."""


class PersistentOverflow(StopTraining):
  """Contact/constraint buffers overflow in many worlds, iteration after iteration."""


class FaultMonitor:
  """The fault policy of every runner, once per iteration (one host read): report the worlds
  reset for a NaN/blown-up state or a full buffer; stop when buffers overflow in many worlds,
  iteration after iteration (the message names nconmax/njmax and the observed peaks)."""

  patience = 3
  """Iterations in a row with overflowing worlds above `fraction` before the run stops."""
  fraction = 0.01
  """Of the iteration's world-steps."""

  def __init__(self, env: ApricotEnv, steps_per_iteration: int):
    self.env, self.samples, self.streak = env, env.num_envs * steps_per_iteration, 0

  def check(self) -> None:
    stats = self.env.episode_stats
    nan, over = (int(v) for v in stats.faults.tolist())
    stats.faults.zero_()
    if nan or over:
      print(f"faults this iteration: {nan} worlds reset for a NaN/blown-up state, {over} for a buffer overflow",
            flush=True)
    self.streak = self.streak + 1 if over > self.fraction * self.samples else 0
    if self.streak >= self.patience:
      raise PersistentOverflow(self.env.overflow_report())


def save_final(checkpoint, path, what: str) -> None:
  """Write a run's final checkpoint (`checkpoint()` builds it) while further SIGINT/SIGTERM wait
  for the save; a state that is no longer finite is not written, and the run says it diverged."""
  with interrupts.held():  # a second Ctrl-C (or a SIGTERM) now waits for the save
    ckpt = checkpoint()
    diverged = nonfinite_state(ckpt)
    if diverged is None:
      save_checkpoint(path, ckpt)
  if diverged is not None:
    raise ApricotError(f"{what} diverged: {diverged}; {path} not written")


def end_run(stopped: str | None, iteration: int, final) -> None:
  """After the final save: a persistent fault ends the run as bad input (exit 2), a signal as
  interrupted (130/143), naming where the last finished iteration is saved."""
  if stopped:
    raise ApricotError(stopped)
  signum = interrupts.received()
  if signum is not None:
    raise Interrupted(signum, f"the last finished iteration, {iteration}, is saved in {final}")


def budget_line(deadline: float) -> str:
  """The wall-clock budget's own ETA (rsl-rl's ETA counts to --max-iterations)."""
  left = max(0, int(deadline - time.time()))
  return f"time budget: {left // 60}:{left % 60:02d} left; stops after the iteration that passes it"


def generated_bank_worlds(num_envs: int) -> int:
  """Grasps generated for a run without a bank file: as many as its worlds, 64 to 8,192."""
  return max(64, min(num_envs, 8192))


def obtain_bank(task: TaskSpec, path: str | None, num_envs: int, device: str | None, seed: int, log=print) -> Bank:
  """The task's initial states: a given bank file, or (for tasks that start from the grasp)
  a bank generated now."""
  if path is not None:
    bank = load_bank(path)
    validate_bank(bank, shape_set="train", where=str(path))  # training draws only the train shapes
    origin = bank_origin(bank)
    if origin != task.initial_states:
      log(f"note: {task.name} starts from {_origin_words(task.initial_states)}, but {path} holds "
          f"{_origin_words(origin)} (source {bank.source!r})")
    return bank
  if task.initial_states != "sim":
    raise ApricotError(f"{task.name} starts from {task.initial_states}'s final states: make them with "
                       f"`apricot states --from-checkpoint {task.initial_states.upper()}.pt --task {task.name} "
                       f"--out FILE` and pass --bank FILE")
  worlds = generated_bank_worlds(num_envs)
  log(f"no --bank given: generating {worlds} grasps for {task.name} ...")
  report = generate_bank(BankConfig(num_envs=worlds, device=device, seed=seed))
  log(format_report(report))
  return report.bank


def _holding_env(task: TaskSpec, bank: Bank, device: str | None, seed: int, worlds: int,
                 scene: SceneConfig = SceneConfig()):
  """An env on up to `worlds` of the bank's starts, and the zero actions that hold its targets."""
  sim = SimConfig(num_envs=max(1, min(worlds, len(bank))), device=device, seed=seed, scene=scene)
  env = ApricotEnv(task.env_config(sim), bank)
  return env, torch.zeros(env.num_envs, env.num_actions, device=env.device)


def holding_reward(task: TaskSpec, bank: Bank, device: str | None, seed: int = 0, worlds: int = 64,
                   steps: int = 5) -> dict[str, float]:
  """The task's reward per step for holding still (zero actions: the targets stay where the
  start states put them), averaged over `steps` steps of up to `worlds` of its starts: the
  total and each weighted term (env.term_names). Where the total is not positive, ending an
  episode pays more than holding the object."""
  env, zeros = _holding_env(task, bank, device, seed, worlds)
  total, terms = torch.zeros((), device=env.device), torch.zeros(len(env.term_names), device=env.device)
  for _ in range(steps):
    total += env.step(zeros)[1].mean()
    terms += env.terms.mean(dim=0)
  return {"total": float(total) / steps, **{k: float(v) / steps for k, v in zip(env.term_names, terms)}}


def report_holding_reward(task: TaskSpec, bank: Bank, device: str | None, seed: int, log=print) -> float:
  """Print the reward of holding still; warn where it does not pay. The detach term r_det is
  told apart: it charges the crossing finger for staying down and ends once the finger is lifted
  to the top, so a loss from it alone is the pressure to detach, not a reason to end episodes."""
  r = holding_reward(task, bank, device, seed)
  value, det = r["total"], r.get("det", 0.0)
  if det < 0.0:
    log(f"holding still earns {value:+.4f} per step under {task.name}'s reward: {value - det:+.4f}, and r_det "
        f"{det:+.4f} until the crossing finger is lifted to the top")
  else:
    log(f"holding still earns {value:+.4f} per step under {task.name}'s reward")
  if value - det <= 0:
    log(f"warning: holding still does not pay under {task.name}'s reward ({value - det:+.4f} per step besides "
        "r_det): ending an episode is cheaper than holding the object; check the grasp bank (apricot states) and "
        "the reward settings")
  return value


def holding_episode(task: TaskSpec, bank: Bank, device: str | None, seed: int = 0, worlds: int = 64,
                    lifted: bool = False) -> dict:
  """One episode of zero actions from up to `worlds` of the task's starts: the worlds that end
  early, per cause (a world may have several), and the median step at which they end; per
  object depth (mm), (ended, worlds). Starts the policy cannot simply hold (a chained bank whose
  last finger barely presses, or presses the object's end) show here, before training spends
  iterations finding out. lifted: the crossing finger collides with nothing (SceneConfig.
  lifted_finger), so what ends early is what the three others cannot hold while it crosses."""
  scene = SceneConfig(lifted_finger=task.crossing_finger) if lifted else SceneConfig()
  env, zeros = _holding_env(task, bank, device, seed, worlds, scene)
  open_ = torch.ones(env.num_envs, dtype=torch.bool, device=env.device)
  cause = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
  step = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
  for t in range(env.cfg.episode_length):
    env.step(zeros)
    ended = open_ & (env.terminated != 0)
    cause[ended], step[ended] = env.cause[ended].long(), t + 1
    open_ &= env.dones == 0
  early = cause != 0
  depth = np.array([ALL_SHAPES[i].depth for i in env.sim.world_shapes])
  ended = early.cpu().numpy()
  return {"worlds": env.num_envs, "steps": env.cfg.episode_length, "ended": int(early.sum()),
          **{name: int(((cause & (1 << i)) != 0).sum()) for i, name in enumerate(CAUSES)},
          "median_step": float(step[early].float().median()) if bool(early.any()) else None,
          "by_depth": {round(1000 * d, 1): (int(ended[depth == d].sum()), int((depth == d).sum()))
                       for d in np.unique(depth)}}


def _ended_words(h: dict) -> str:
  causes = ", ".join(f"{name.replace('_', ' ')} {h[name]}" for name in CAUSES if h[name])
  depths = ", ".join(f"{d:g} mm {e}/{n}" for d, (e, n) in h["by_depth"].items())
  return f" ({causes}; median step {h['median_step']:g}; by depth {depths})" if h["ended"] else ""


def report_holding_episode(task: TaskSpec, bank: Bank, device: str | None, seed: int, log=print) -> dict:
  """Print how many starts a zero-action episode keeps, and (for a primitive) how many the three
  other fingers keep with the crossing finger lifted; warn where most end early with all four."""
  h = holding_episode(task, bank, device, seed)
  log(f"holding still for an episode ({h['steps']} steps): {h['ended']} of {h['worlds']} starts end early"
      + _ended_words(h))
  if task.crossing_finger is not None:
    off = holding_episode(task, bank, device, seed, lifted=True)
    log(f"  with {FINGER_NAMES[task.crossing_finger]} lifted (colliding with nothing): {off['ended']} of "
        f"{off['worlds']} end early" + _ended_words(off))
  if 2 * h["ended"] > h["worlds"]:
    top = max(CAUSES, key=lambda name: h[name]).replace("_", " ")
    log(f"warning: most of {task.name}'s starts cannot be held still ({top} ends them): its policy has to steady "
        "the object before the finger crosses, and the episodes of early training will end that way")
  return h


def bank_origin(bank: Bank) -> str:
  """What a bank's states are: 'sim' (grasps, possibly with crossing starts or a policy's steps
  from them) or the primitive whose final states they are ('primitive_a@A.pt:iteration7')."""
  return bank.source.split("@")[0] if "@" in bank.source else "sim"


def _origin_words(origin: str) -> str:
  return "grasps" if origin == "sim" else f"{origin}'s final states"


def distributed_rank() -> tuple[int, int, int]:
  """(rank, local rank, world size) under torchrun; (0, 0, 1) otherwise."""
  return int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0")), int(os.getenv("WORLD_SIZE", "1"))


