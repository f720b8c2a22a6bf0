"""Teacher training: rsl-rl-lib's OnPolicyRunner and PPO with apricot's checkpoints, its fault
policy and a wall-clock budget."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from rsl_rl.runners import OnPolicyRunner

from apricot.env.config import EnvConfig
from apricot.env.overrides import apply_to_task
from apricot.env.task import TaskSpec
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.rl import interrupts
from apricot.rl.checkpoint import checkpoint_meta, load_checkpoint, run_state, restore_run_state, save_checkpoint
from apricot.rl.curriculum import Curriculum, CurriculumConfig
from apricot.rl.handover import next_task
from apricot.rl.precision import set_matmul
from apricot.rl.run import (FaultMonitor, PersistentOverflow, RunConfig, StopTraining, TargetReached, budget_line,
                            distributed_rank, end_run, obtain_bank, report_holding_reward, resumed_overrides,
                            save_final)
from apricot.rl.run_folder import RunFolder, claim_run_folder, create_folder
from apricot.rl.same_start import same_start_eval
from apricot.rl.validate import validate_distributed_env, validate_task
from apricot.sim.bank import Bank, save_bank
from apricot.sim.scene import finger_actuators
from apricot.tasks import get_task


class ApricotRunner(OnPolicyRunner):
  """rsl-rl's runner with apricot checkpoints (atomic, weights-only, carrying the task), an
  optional start-state curriculum refreshed between iterations, and an optional wall-clock
  budget checked after every iteration."""

  def __init__(self, env: ApricotEnv, train_cfg: dict, task: TaskSpec, meta: dict, log_dir: str | None,
               device: str, deadline: float | None = None, curriculum: Curriculum | None = None,
               best: BestCheckpoint | None = None):
    self.task, self.meta, self.deadline, self.curriculum, self.best = task, meta, deadline, curriculum, best
    self.completed: int | None = None
    """The last iteration whose update finished in this process."""
    self.iteration_split: tuple[float, float] | None = None
    """rsl-rl's (collection, update) seconds of the last iteration."""
    super().__init__(env, train_cfg, log_dir=log_dir, device=device)
    self.faults = FaultMonitor(env, self.cfg["num_steps_per_env"])
    log_iteration = self.logger.log

    def log_and_check(**kwargs):
      self.completed = kwargs["it"]
      self.iteration_split = (kwargs["collect_time"], kwargs["learn_time"])
      judge = self.best is not None and self.gpu_global_rank == 0
      if judge and not self.best.started:  # read before the logger clears the extras
        self.best.started = self.training_success() >= self.best.start_at
      log_iteration(**kwargs)
      self.check_faults()
      self.refresh_curriculum(kwargs["it"])
      if judge and self.best.started and self.best.due(kwargs["it"]):
        self.evaluate(kwargs["it"])
      if self.target_reached():
        raise TargetReached()
      if self.deadline is not None:
        if time.time() > self.deadline:
          raise StopTraining()
        if self.gpu_global_rank == 0:
          print(budget_line(self.deadline), flush=True)

    self.logger.log = log_and_check

  def check_faults(self) -> None:
    self.faults.check()

  def target_reached(self) -> bool:
    """Has this run's same-start evaluation reached RunConfig.stop_at? Rank 0 judges; with
    several ranks its answer is broadcast, so that all of them stop after the same iteration."""
    if self.best is None or self.best.stop_at is None:
      return False
    reached = self.best.reached
    if self.is_distributed:
      flag = torch.tensor([int(reached)], device=self.device)
      torch.distributed.broadcast(flag, src=0)
      reached = bool(flag.item())
    return reached

  def refresh_curriculum(self, it: int) -> None:
    if self.curriculum is None:
      return
    figures = self.curriculum.after_iteration()
    if figures is None or self.gpu_global_rank != 0:
      return
    if self.logger.writer is not None:
      for key, value in figures.items():
        self.logger.writer.add_scalar(key, value, it)
    print(f"curriculum: {figures['Curriculum/archive_size']:.0f} archived starts "
          f"({100 * figures['Curriculum/over_top_share']:.0f} % over the top, "
          f"{100 * figures['Curriculum/far_side_share']:.0f} % down the far side; {figures['Curriculum/harvested']:.0f} "
          f"new), success from them {100 * figures['Curriculum/start_success_mean']:.0f} %; "
          f"{100 * figures['Curriculum/own_share']:.0f} % of episodes start from the task's own bank", flush=True)

  def training_success(self) -> float:
    """This iteration's success from the task's own starts in training (the logged Episode/success_rate)."""
    values = [e["Episode/success_rate"] for e in self.logger.ep_extras if "Episode/success_rate" in e]
    return float(torch.stack([torch.as_tensor(v).float().reshape(()) for v in values]).mean()) if values else 0.0

  def evaluate(self, it: int) -> None:
    """A same-start evaluation of the deterministic policy; the best so far is model_best.pt."""
    policy = self.alg.get_policy()
    self.alg.eval_mode()
    try:
      result = same_start_eval(self.best.env_cfg, self.best.bank, policy, handover=self.best.handover)
    finally:
      self.alg.train_mode()
    if self.logger.writer is not None:
      for key, value in result.items():
        self.logger.writer.add_scalar(f"Eval/{key}", value, it)
    improved = result[self.best.figure] > self.best.score
    self.best.reached = self.best.stop_at is not None and result[self.best.figure] >= self.best.stop_at
    if improved:
      self.best.iteration, self.best.result = it, result
      if self.logger.log_dir is not None:
        self.save(os.path.join(self.logger.log_dir, "model_best.pt"))
    handed = ""
    if self.best.handover:
      handed = (f"; handed over {100 * result['handed_over']:.1f} % (of {result['tested']:.0f} successful ends, "
                f"{100 * result['held']:.0f} % hold with the next primitive's finger lifted)")
    print(f"evaluation from {self.best.env_cfg.sim.num_envs} of the task's own starts: success "
          f"{100 * result['success']:.1f} %, mean final stage {result['stage']:.2f}" + handed
          + (" (best so far: model_best.pt)" if improved else
             f" (best {100 * self.best.score:.1f} % at iteration {self.best.iteration})"), flush=True)

  def _configure_multi_gpu(self) -> None:
    """rsl-rl's torch.distributed set-up (torchrun's RANK / LOCAL_RANK / WORLD_SIZE), with the
    backend chosen by device: NCCL between GPUs, gloo between CPU processes (for tests)."""
    self.gpu_world_size = int(os.getenv("WORLD_SIZE", "1"))
    self.is_distributed = self.gpu_world_size > 1
    self.gpu_local_rank = int(os.getenv("LOCAL_RANK", "0"))
    self.gpu_global_rank = int(os.getenv("RANK", "0"))
    if not self.is_distributed:
      self.cfg["multi_gpu"] = None
      return
    self.cfg["multi_gpu"] = {"global_rank": self.gpu_global_rank, "local_rank": self.gpu_local_rank,
                             "world_size": self.gpu_world_size}
    cuda = str(self.device).startswith("cuda")
    if cuda and str(self.device) != f"cuda:{self.gpu_local_rank}":
      raise ApricotError(f"rank {self.gpu_local_rank} must run on cuda:{self.gpu_local_rank}, not {self.device}")
    if not torch.distributed.is_initialized():
      torch.distributed.init_process_group(backend="nccl" if cuda else "gloo", rank=self.gpu_global_rank,
                                           world_size=self.gpu_world_size)
    if cuda:
      torch.cuda.set_device(self.gpu_local_rank)

  def ranks_agree(self) -> bool:
    """After distributed training: does every rank hold rank 0's policy weights?"""
    flat = torch.cat([p.detach().flatten() for p in self.alg.get_policy().parameters()])
    ref = flat.clone()
    torch.distributed.broadcast(ref, src=0)
    same = torch.tensor([int(torch.equal(flat, ref))], device=flat.device)
    torch.distributed.all_reduce(same, op=torch.distributed.ReduceOp.MIN)
    return bool(same.item())

  def checkpoint(self) -> dict:
    ckpt = {**run_state("teacher", self.task.name, self.current_learning_iteration, self.meta, self.env),
            **self.alg.save()}
    if self.curriculum is not None:
      ckpt["curriculum"] = self.curriculum.state_dict()
    if self.best is not None and self.best.iteration is not None:
      ckpt["best_eval"] = {**self.best.result, "iteration": self.best.iteration, "starts": self.best.starts}
    return ckpt

  def save(self, path: str, infos: dict | None = None) -> None:
    save_checkpoint(path, self.checkpoint())

  def load_checkpoint(self, ckpt: dict) -> None:
    if ckpt.get("stage") != "teacher":
      raise ApricotError(f"--resume needs a teacher checkpoint; this one is a {ckpt.get('stage')} checkpoint")
    if ckpt.get("task") != self.task.name:
      raise ApricotError(f"checkpoint is of task {ckpt.get('task')!r}, not {self.task.name!r}")
    self.alg.load(ckpt, None, strict=True)
    self.current_learning_iteration = restore_run_state(ckpt, self.env)
    if self.curriculum is not None:
      if "curriculum" in ckpt:
        self.curriculum.load_state_dict(ckpt["curriculum"])
        print(f"curriculum: resumed with {len(self.curriculum.archive['qpos'])} archived starts", flush=True)
      else:
        print("curriculum: the checkpoint holds no curriculum state; starting a fresh archive", flush=True)
    if self.best is not None and "best_eval" in ckpt:
      self.best.resume(ckpt["best_eval"])


@dataclasses.dataclass
class BestCheckpoint:
  """The teacher's same-start evaluations (RunConfig.eval_interval) and the best one so far."""

  env_cfg: EnvConfig
  """The eval worlds: the training env's, under the task's default rules."""
  bank: Bank
  """The task's own starts."""
  interval: int
  start_at: float
  """Evaluations run once the training success from the task's own starts has reached this."""
  stop_at: float | None = None
  """RunConfig.stop_at, judged on `figure`."""
  handover: str | None = None
  """The task's name where another primitive starts from its final states: the best is then the
  one that hands on most (same_start_eval's handed_over), not the one that succeeds most."""
  reached: bool = False
  """Whether an evaluation of this run (not a resumed checkpoint's best) reached stop_at."""
  started: bool = False
  iteration: int | None = None
  result: dict = dataclasses.field(default_factory=dict)
  """The best evaluation's figures (success, final stage, return)."""

  @property
  def figure(self) -> str:
    """What the evaluations are ranked (and --stop-at judged) by."""
    return "handed_over" if self.handover else "success"

  @property
  def score(self) -> float:
    """The best figure so far; −1 before any evaluation, so that the first one is kept."""
    return self.result.get(self.figure, -1.0)

  @property
  def success(self) -> float:
    """The best evaluation's success; −1 before any evaluation."""
    return self.result.get("success", -1.0)

  def words(self) -> str:
    """The best evaluation, in words."""
    handed = f", handed over {100 * self.score:.1f} %" if self.handover else ""
    return f"{100 * self.success:.1f} %{handed} from {self.env_cfg.sim.num_envs} of the task's own starts"

  def due(self, it: int) -> bool:
    return (it + 1) % self.interval == 0

  @functools.cached_property
  def starts(self) -> str:
    """A digest of the evaluation's starts (the bank, the worlds, the seed), hashed once per run:
    two bests compare only where it matches."""
    h = hashlib.sha1(f"{self.env_cfg.sim.num_envs} {self.env_cfg.sim.seed}".encode())
    for name in ("qpos", "qvel", "ctrl", "shape_id", "friction", "stage", "start_side"):
      h.update(np.ascontiguousarray(getattr(self.bank, name)).tobytes())
    return h.hexdigest()

  def resume(self, saved: dict) -> None:
    """A resumed run keeps the checkpoint's best where it was judged from the same starts; from
    other starts (another bank) it is no bar to clear, and this run's first evaluation is kept."""
    if saved.get("starts") != self.starts:
      print(f"same-start evaluation: the checkpoint's best ({100 * float(saved['success']):.1f} % at iteration "
            f"{int(saved['iteration'])}) was judged from other starts; this run keeps its own model_best.pt",
            flush=True)
      return
    if self.figure not in saved:
      print(f"same-start evaluation: the checkpoint's best ({100 * float(saved['success']):.1f} % at iteration "
            f"{int(saved['iteration'])}) was not ranked by {self.figure}; this run keeps its own model_best.pt",
            flush=True)
      return
    self.result = {k: float(v) for k, v in saved.items() if k not in ("iteration", "starts")}
    self.iteration = int(saved["iteration"])
    self.started = True

  @classmethod
  def of_run(cls, args: RunConfig, task: TaskSpec, env_cfg: EnvConfig, bank: Bank) -> "BestCheckpoint | None":
    if not args.eval_interval:
      return None
    rules = get_task(task.name)
    cfg = dataclasses.replace(env_cfg.with_sim(num_envs=args.eval_worlds()), reward=dict(rules.reward),
                              episode_length=rules.episode_length)
    handover = task.name if task.crossing_finger is not None and next_task(task.name) is not None else None
    return cls(cfg, bank, args.eval_interval, args.eval_from, args.stop_at, handover=handover)


def _posed_seeds(pose_crossings, bank: Bank, count: int, log) -> Bank | None:
  """Crossing starts posed from `count` of the bank's states, or None (with a note) where none holds."""
  t0 = time.time()
  log(f"curriculum: posing crossing starts from {min(count, len(bank))} of the bank's {len(bank)} states to seed "
      "the archive ...")
  try:
    seeds = pose_crossings(bank, count)
  except ApricotError as exc:
    log(f"curriculum: {exc}; the archive starts empty")
    return None
  over, far = int((seeds.stage == 1).sum()), int((seeds.stage == 2).sum())
  log(f"curriculum: posed {over} over the top and {far} down the far side in {time.time() - t0:.0f} s")
  if not len(seeds):
    log("curriculum: no posed state held; the archive starts empty")
  return seeds


def curriculum_for(task: TaskSpec, args: RunConfig, log=print) -> CurriculumConfig | None:
  """The run's curriculum settings, or None: switched off, or a task without a crossing finger."""
  if not args.curriculum:
    return None
  if task.crossing_finger is None:
    log(f"note: {task.name} has no crossing finger; it trains without the start-state curriculum")
    return None
  return CurriculumConfig(own_share=args.own_share)


def task_ppo_config(task, env) -> dict:
  """The task's PPO config for this env: a quiet start (holding_init_std) learns which actions
  are the crossing finger's, which keep the initial std."""
  cfg = task.ppo_config()
  if cfg["actor"].get("holding_init_std") is not None:
    cfg["actor"]["crossing_actions"] = finger_actuators(env.sim.mjm, task.crossing_finger)
  return cfg


def train(args: RunConfig, log=print, overwrite: bool = False,
          pose_crossings: Callable[[Bank, int], Bank] | None = None,
          make_starts: Callable[[], Bank] | None = None) -> Path | None:
  """Train a teacher. Under torchrun every rank runs this with its own worlds (num_envs per
  rank, seed + rank, its own GPU); gradients and normaliser statistics are all-reduced by
  rsl-rl; rank 0 alone logs and writes checkpoints. Every input is checked and the log dir
  created and locked (refused if it holds another run, unless `overwrite`) before anything is
  simulated. SIGINT/SIGTERM save the last finished iteration, then raise Interrupted.
  `pose_crossings(bank, n)` returns crossing starts posed from n of the bank's states (the
  seeds of a fresh curriculum, args.crossing_seeds); without it the archive starts empty.
  `make_starts()` makes the task's starts when no bank file is given (B–D: chained from the
  shipped policies); they are saved in the log dir as bank_TASK.npz."""
  validate_distributed_env()
  if args.stop_at is not None and not args.eval_interval:
    raise ApricotError("--stop-at is judged by the same-start evaluations, which --eval-interval 0 turns off")
  rank, local_rank, world = distributed_rank()
  if world > 1:
    if args.device is not None and args.device.startswith("cuda"):
      args = dataclasses.replace(args, device=f"cuda:{local_rank}")
    args = dataclasses.replace(args, seed=args.seed + rank)
    print(f"rank {rank}/{world}: {args.num_envs} worlds on {args.device or 'the default device'}, seed {args.seed} "
          f"({world * args.num_envs} worlds in all)", flush=True)
    if rank != 0:
      log = lambda s: None  # noqa: E731
  torch.manual_seed(args.seed)
  np.random.seed(args.seed)
  resume = load_checkpoint(args.resume) if args.resume else None
  if resume is not None:
    if resume.get("task") != args.task:
      raise ApricotError(f"--resume checkpoint is of task {resume.get('task')!r}, not {args.task!r}")
    stored = checkpoint_meta(resume).get("args", {}).get("overrides", ())
    args = dataclasses.replace(args, overrides=resumed_overrides(stored, args.overrides, log))
    if int(resume["iteration"]) + 1 >= args.max_iterations:
      raise ApricotError(f"the checkpoint is at iteration {resume['iteration']}; "
                         f"--max-iterations {args.max_iterations} leaves nothing to train")
  task = apply_to_task(get_task(args.task), args.overrides)
  validate_task(task, args.num_envs)
  # a bank file is read and checked before the log dir is touched; a generated one is simulation
  bank = obtain_bank(task, args.bank, args.num_envs, args.device, args.seed, log) if args.bank else None
  log_dir = Path(args.log_dir or f"runs/{task.name}/{time.strftime('%Y%m%d-%H%M%S')}")
  if rank == 0:
    folder = claim_run_folder(log_dir, overwrite, {"--resume": args.resume, "--bank": args.bank}, log)
  else:
    folder = RunFolder(create_folder(log_dir), None)
  with folder, interrupts.catching():
    if bank is None and make_starts is not None:
      bank = make_starts()
      if rank == 0:
        save_bank(log_dir / f"bank_{task.name}.npz", bank)
        log(f"{len(bank)} starts for {task.name}, saved as {log_dir / f'bank_{task.name}.npz'} (pass it as --bank "
            "to train from them again)")
    elif bank is None:
      bank = obtain_bank(task, None, args.num_envs, args.device, args.seed, log)
    env_cfg = task.env_config(args.sim_config())
    curriculum_cfg = curriculum_for(task, args, log)
    crossing = bank.stage > 0
    if curriculum_cfg is not None and crossing.any():
      if crossing.all():
        raise ApricotError("the bank holds only crossing starts; with the curriculum the task's own bank must hold "
                           "states it starts from (or pass --curriculum off)")
      seeds, bank = bank.select(np.flatnonzero(crossing)), bank.select(np.flatnonzero(~crossing))
    elif curriculum_cfg is not None and args.crossing_seeds and pose_crossings and "curriculum" not in (resume or {}):
      seeds = _posed_seeds(pose_crossings, bank, args.crossing_seeds, log)
    else:
      seeds = None
    env = ApricotEnv(env_cfg, bank, archive_capacity=curriculum_cfg.capacity if curriculum_cfg else 0)
    curriculum = Curriculum(env, curriculum_cfg, args.seed) if curriculum_cfg else None
    if seeds is not None and len(seeds):
      added = curriculum.seed(seeds)
      log(f"curriculum: {added} crossing starts seed the archive; the task's own bank is its other "
          f"{len(bank)} states")
    if task.reward_kind == "apricot":
      report_holding_reward(task, bank, args.device, args.seed, log)  # at the task's own starts
    set_matmul(args.matmul, str(env.device))
    cfg = task_ppo_config(task, env)
    meta = {"task": task.name, "train": cfg, "env": env_cfg.to_dict(), "args": dataclasses.asdict(args)}
    best = BestCheckpoint.of_run(args, task, env_cfg, bank)
    runner = ApricotRunner(env, cfg, task, meta, str(log_dir), str(env.device), args.deadline(), curriculum, best)
    if resume is not None:
      runner.load_checkpoint(resume)
      log(f"resumed {args.resume} at iteration {runner.current_learning_iteration}")
    remaining = args.max_iterations - runner.current_learning_iteration
    if remaining <= 0:
      raise ApricotError(f"the checkpoint is at iteration {runner.current_learning_iteration - 1}; "
                         f"--max-iterations {args.max_iterations} leaves nothing to train")
    stopped = None
    try:
      runner.learn(num_learning_iterations=remaining)
    except PersistentOverflow as exc:
      stopped = str(exc)
    except TargetReached:
      log(f"--stop-at {100 * args.stop_at:g} % reached after iteration {runner.current_learning_iteration}: "
          f"{best.words()}")
    except StopTraining:
      log(f"time budget of {args.max_minutes} min spent after iteration {runner.current_learning_iteration}")
    except KeyboardInterrupt as exc:
      if runner.completed is None:
        raise
      log(f"interrupted ({interrupts.name(interrupts.signal_of(exc))}): saving the last finished iteration, "
          f"{runner.completed}")
    if runner.completed is None:
      raise ApricotError("training stopped before finishing an iteration; nothing to save")
    runner.current_learning_iteration = runner.completed
    if world > 1:
      agree = runner.ranks_agree()
      log(f"all {world} ranks hold the same policy weights: {agree}")
      # leave the group together: a rank exiting with live gloo/NCCL threads aborts the process
      torch.distributed.barrier()
      torch.distributed.destroy_process_group()
      if rank != 0:
        return None
    final = log_dir / "model_final.pt"
    save_final(runner.checkpoint, final, "training")
    log(f"wrote {final} (iteration {runner.current_learning_iteration})")
    if best is not None and best.iteration is not None:
      kept = "model_best.pt" if (log_dir / "model_best.pt").exists() else "model_best.pt of the resumed run"
      log(f"{kept}: iteration {best.iteration}, the best same-start {best.figure.replace('_', '-')} so far "
          f"({best.words()})")
    end_run(stopped, runner.current_learning_iteration, final)
  return final
