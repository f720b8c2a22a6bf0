"""Teacher training with rsl-rl-lib's OnPolicyRunner and PPO, and apricot's checkpoints.

A checkpoint is a plain dict of tensors, numbers and strings (loadable with
torch.load(weights_only=True)): the task, the full config, library versions, the iteration,
model/optimizer/normaliser state, and the RNG streams, written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from rsl_rl.runners import OnPolicyRunner

from apricot.bank import Bank, BankConfig, atomic_write, format_report, generate_bank, load_bank
from apricot.env import ApricotEnv, EnvConfig
from apricot.errors import ApricotError
from apricot.overrides import apply_to_task
from apricot.precision import set_matmul
from apricot.task import TaskSpec, get_task

CHECKPOINT_FORMAT = "apricot-checkpoint"
CHECKPOINT_VERSION = 1


def versions() -> dict[str, str]:
  import mujoco
  import warp

  import apricot

  from importlib.metadata import version

  out = {"apricot": apricot.__version__, "torch": str(torch.__version__), "warp": str(warp.__version__),
         "mujoco": str(mujoco.__version__)}
  for dist in ("mujoco-warp", "rsl-rl-lib"):
    out[dist] = version(dist)
  return out


def load_checkpoint(path: str | Path) -> dict:
  """Read an apricot checkpoint without running any code from it (weights_only=True)."""
  path = Path(path)
  if not path.is_file():
    raise ApricotError(f"checkpoint not found: {path}")
  try:
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
  except Exception as exc:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    reason = next((ln for ln in lines if "Unsupported global" in ln or "WeightsUnpickler" in ln),
                  lines[0] if lines else type(exc).__name__)
    raise ApricotError(f"checkpoint {path} cannot be read safely (it is corrupt or holds code): {reason[:300]}") from None
  if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
    raise ApricotError(f"{path} is not an apricot checkpoint")
  if ckpt.get("version") != CHECKPOINT_VERSION:
    raise ApricotError(f"{path} has checkpoint version {ckpt.get('version')}; this apricot reads {CHECKPOINT_VERSION}")
  return ckpt


def save_checkpoint(path: str | Path, ckpt: dict) -> None:
  atomic_write(path, lambda tmp: torch.save(ckpt, tmp))


def run_state(stage: str, task: str, iteration: int, meta: dict, env: ApricotEnv) -> dict:
  """The checkpoint fields every runner writes: format, what made it, and the RNG streams."""
  return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "stage": stage, "task": task,
          "iteration": iteration, "config": json.dumps(meta), "versions": versions(),
          "rng_torch": torch.get_rng_state(), "env_counter": int(env._counter.numpy()[0])}


def restore_run_state(ckpt: dict, env: ApricotEnv) -> int:
  """Put the RNG streams back; returns the iteration to continue from."""
  torch.set_rng_state(ckpt["rng_torch"])
  env._counter.assign(np.array([ckpt["env_counter"]], dtype=np.int32))
  return int(ckpt["iteration"]) + 1


class StopTraining(Exception):
  """Raised after a finished iteration when the wall-clock budget is spent."""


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
    stats = self.env._episode
    nan, over = (int(v) for v in stats.faults.tolist())
    stats.faults.zero_()
    if nan or over:
      print(f"faults this iteration: {nan} worlds reset for a NaN/blown-up state, {over} for a buffer overflow",
            flush=True)
    self.streak = self.streak + 1 if over > self.fraction * self.samples else 0
    if self.streak >= self.patience:
      raise PersistentOverflow(self.env.overflow_report())


def budget_line(deadline: float) -> str:
  """The wall-clock budget's own ETA (rsl-rl's ETA counts to --max-iterations)."""
  left = max(0, int(deadline - time.time()))
  return f"time budget: {left // 60}:{left % 60:02d} left; stops after the iteration that passes it"


class ApricotRunner(OnPolicyRunner):
  """rsl-rl's runner with apricot checkpoints (atomic, weights-only, carrying the task) and
  an optional wall-clock budget checked after every iteration."""

  def __init__(self, env: ApricotEnv, train_cfg: dict, task: TaskSpec, meta: dict, log_dir: str | None,
               device: str, deadline: float | None = None):
    self.task, self.meta, self.deadline = task, meta, deadline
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
      log_iteration(**kwargs)
      self.check_faults()
      if self.deadline is not None:
        if time.time() > self.deadline:
          raise StopTraining()
        if self.gpu_global_rank == 0:
          print(budget_line(self.deadline), flush=True)

    self.logger.log = log_and_check

  def check_faults(self) -> None:
    self.faults.check()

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
    return {**run_state("teacher", self.task.name, self.current_learning_iteration, self.meta, self.env),
            **self.alg.save()}

  def save(self, path: str, infos: dict | None = None) -> None:
    save_checkpoint(path, self.checkpoint())

  def load_checkpoint(self, ckpt: dict) -> None:
    if ckpt.get("stage") != "teacher":
      raise ApricotError(f"--resume needs a teacher checkpoint; this one is a {ckpt.get('stage')} checkpoint")
    if ckpt.get("task") != self.task.name:
      raise ApricotError(f"checkpoint is of task {ckpt.get('task')!r}, not {self.task.name!r}")
    self.alg.load(ckpt, None, strict=True)
    self.current_learning_iteration = restore_run_state(ckpt, self.env)


@dataclasses.dataclass
class TrainArgs:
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
  nconmax: int = EnvConfig.nconmax
  njmax: int = EnvConfig.njmax
  overrides: tuple[str, ...] = ()
  """`--set KEY=VALUE` hyperparameter changes (see apricot.overrides)."""
  matmul: str = "tf32"
  """Float32 matmul precision of the PPO update on a GPU (see apricot.precision)."""


def obtain_bank(task: TaskSpec, path: str | None, num_envs: int, device: str | None, seed: int, log=print) -> Bank:
  """The task's initial states: a given bank file, or (for tasks that start from the grasp)
  a bank generated now."""
  if path is not None:
    bank = load_bank(path)  # sizes are checked against the model by ApricotEnv
    origin = bank_origin(bank)
    if origin != task.initial_states:
      log(f"note: {task.name} starts from {_origin_words(task.initial_states)}, but {path} holds "
          f"{_origin_words(origin)} (source {bank.source!r})")
    return bank
  if task.initial_states != "sim":
    raise ApricotError(f"{task.name} starts from {task.initial_states}'s final states: make them with "
                       f"`apricot states --from-checkpoint {task.initial_states.upper()}.pt --task {task.name} "
                       f"--out FILE` and pass --bank FILE")
  worlds = max(64, min(num_envs, 8192))
  log(f"no --bank given: generating {worlds} grasps for {task.name} ...")
  report = generate_bank(BankConfig(num_envs=worlds, device=device, seed=seed))
  log(format_report(report))
  return report.bank


def bank_origin(bank: Bank) -> str:
  """What a bank's states are: 'sim' (grasps, possibly with crossing starts or a policy's steps
  from them) or the primitive whose final states they are ('primitive_a@A.pt:iteration7')."""
  return bank.source.split("@")[0] if "@" in bank.source else "sim"


def _origin_words(origin: str) -> str:
  return "grasps" if origin == "sim" else f"{origin}'s final states"


def task_env_config(task: TaskSpec, **overrides) -> EnvConfig:
  """The environment a task trains in."""
  return EnvConfig(crossing_finger=task.crossing_finger or 0, reward=task.reward, reward_kind=task.reward_kind,
                   episode_length=task.episode_length, **overrides)


def distributed_rank() -> tuple[int, int, int]:
  """(rank, local rank, world size) under torchrun; (0, 0, 1) otherwise."""
  return int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0")), int(os.getenv("WORLD_SIZE", "1"))


def train(args: TrainArgs, log=print) -> Path | None:
  """Train a teacher. Under torchrun every rank runs this with its own worlds (num_envs per
  rank, seed + rank, its own GPU); gradients and normaliser statistics are all-reduced by
  rsl-rl; rank 0 alone logs and writes checkpoints."""
  task = apply_to_task(get_task(args.task), args.overrides)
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
  if resume is not None and resume.get("task") != task.name:
    raise ApricotError(f"--resume checkpoint is of task {resume.get('task')!r}, not {task.name!r}")
  if resume is not None:
    before = tuple(json.loads(resume.get("config", "{}")).get("args", {}).get("overrides", ()))
    if before != tuple(args.overrides):
      log(f"note: the checkpoint was trained with --set {list(before)}; this run uses --set {list(args.overrides)}")
  bank = obtain_bank(task, args.bank, args.num_envs, args.device, args.seed, log)
  env_cfg = task_env_config(task, num_envs=args.num_envs, device=args.device, seed=args.seed,
                            nconmax=args.nconmax, njmax=args.njmax)
  env = ApricotEnv(env_cfg, bank)
  set_matmul(args.matmul, str(env.device))
  cfg = task.ppo_config()
  log_dir = Path(args.log_dir or f"runs/{task.name}/{time.strftime('%Y%m%d-%H%M%S')}")
  log_dir.mkdir(parents=True, exist_ok=True)
  meta = {"task": task.name, "train": cfg, "env": dataclasses.asdict(env_cfg), "args": dataclasses.asdict(args)}
  deadline = time.time() + 60 * args.max_minutes if args.max_minutes else None
  runner = ApricotRunner(env, cfg, task, meta, str(log_dir), str(env.device), deadline)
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
  except StopTraining:
    log(f"time budget of {args.max_minutes} min spent after iteration {runner.current_learning_iteration}")
  except KeyboardInterrupt:
    if runner.completed is None:
      raise
    log(f"interrupted: saving the last finished iteration, {runner.completed}")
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
  runner.save(str(final))
  log(f"wrote {final} (iteration {runner.current_learning_iteration})")
  if stopped:
    raise ApricotError(stopped)
  return final
