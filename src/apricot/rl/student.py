"""The student policy and its latent-matching distillation (docs/design.md §6, Hora's stage 2).

Student = φ + the teacher's π. φ is a temporal conv net over o_{t−29:t} → ẑ_t; π, its
proprio normaliser and the teacher's μ stay frozen (with train_pi, the student's π is a trained
copy of the teacher's and the teacher's own stays frozen as the target). The student acts in the
environment (deterministic, on-policy) and φ is fit to the teacher's latent: L = ‖z_t − ẑ_t‖², Adam.

The runner is built on rsl-rl's parts, not on its `Distillation` (that one clones actions):
its RolloutStorage ("distillation": `actions` = ẑ the student acted with, `privileged_actions`
= z), its Logger (tensorboard + the console block) and its "module:Class" resolution of the
teacher's actor. Each iteration collects K steps with the student acting, then runs a few
epochs of shuffled minibatch MSE over the rollout. We chose that over Hora's per-step update
because shuffling across time and worlds decorrelates the minibatches, each sample is used
several times (which matters with the few worlds of a CPU run), and checkpoints and logs
then fall on the same iteration boundaries as the teacher's.

"Teacher success on the same states": every `eval_interval` iterations the student plays one
episode in a freshly built env with the training env's config, seed and bank
(apricot.rl.same_start), so every evaluation — of the student or of the teacher — starts from
the same states. Each evaluation logs success, the crossing stage at the episode's end and the return.
The frozen, deterministic teacher on those fixed starts gives one set of numbers, so it is
measured once per run and logged beside every student evaluation.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_nn_activation
from rsl_rl.utils.logger import Logger
from tensordict import TensorDict
from torch import nn

from apricot.env.config import EnvConfig
from apricot.env.overrides import apply_to_dataclass
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.rl import interrupts
from apricot.rl.checkpoint import load_checkpoint, restore_run_state, run_state, save_checkpoint
from apricot.rl.models import TeacherActor, resolve_actor_class
from apricot.rl.precision import set_matmul
from apricot.rl.run import (FaultMonitor, PersistentOverflow, RunConfig, budget_line, end_run, obtain_bank,
                            save_final)
from apricot.rl.run_folder import claim_run_folder
from apricot.rl.same_start import same_start_eval
from apricot.rl.validate import validate_student_config
from apricot.tasks import get_task


@dataclasses.dataclass(frozen=True)
class StudentConfig:
  """The student's architecture and distillation hyperparameters, stored in its checkpoints."""

  history: int = 30
  """frames of o_t that φ sees (l2 = 29 → 30)."""
  frame_dims: tuple[int, ...] = (32, 32)
  """per-step MLP before the temporal convolutions (Hora)."""
  channels: int = 32
  kernels: tuple[int, ...] = (9, 5, 5)
  strides: tuple[int, ...] = (2, 1, 1)
  activation: str = "elu"
  num_steps_per_env: int = 24
  num_learning_epochs: int = 5
  num_mini_batches: int = 4
  learning_rate: float = 5e-4
  max_grad_norm: float = 1.0
  loss: str = "latent"
  """latent: φ fit to the teacher's latent, ‖z − ẑ‖² (the paper's L); action: φ fit through the
  frozen π to the teacher's deterministic actions, ‖π(ẑ, o) − π(z, o)‖², so that ẑ's errors count
  by what they do to the action (for teachers that steer by z: docs/training.md point 51); both:
  the sum of the two."""
  train_pi: bool = False
  """also fit the student's own copy of π (started from the teacher's) through the action loss
  (loss action or both): a student that may act on what φ can tell from o where the teacher
  steered by z."""
  eval_interval: int = 50
  """iterations between same-start evaluations (0: none)."""
  save_interval: int = 50

  @classmethod
  def from_dict(cls, d: dict) -> "StudentConfig":
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def task_student_config(task: str, overrides=()) -> StudentConfig:
  """A task's student hyperparameters: its defaults (TaskSpec.student) with the --set pairs
  applied, checked to be values φ's layers and Adam can take."""
  cfg = apply_to_dataclass(StudentConfig.from_dict(get_task(task).student), overrides, "the student config")
  validate_student_config(dataclasses.asdict(cfg))
  return cfg


class TemporalEncoder(nn.Module):
  """φ: per-step MLP, Conv1d over time (kernels 9/5/5, strides 2/1/1), flatten, linear, tanh."""

  def __init__(self, frame_dim: int, history: int, latent_dim: int, cfg: StudentConfig):
    super().__init__()
    layers, width = [], frame_dim
    for d in cfg.frame_dims:
      layers += [nn.Linear(width, d), resolve_nn_activation(cfg.activation)]
      width = d
    self.frame_mlp = nn.Sequential(*layers)
    convs, length = [], history
    for k, s in zip(cfg.kernels, cfg.strides, strict=True):
      convs += [nn.Conv1d(width, cfg.channels, k, stride=s), resolve_nn_activation(cfg.activation)]
      width, length = cfg.channels, (length - k) // s + 1
    if length < 1:
      raise ApricotError(f"a history of {history} frames is too short for conv kernels {cfg.kernels}")
    self.temporal = nn.Sequential(*convs)
    self.proj = nn.Linear(width * length, latent_dim)

  def forward(self, frames: torch.Tensor) -> torch.Tensor:
    """frames (n, H, frame_dim), oldest first → ẑ (n, latent_dim) in (−1, 1)."""
    x = self.frame_mlp(frames).transpose(1, 2)
    return torch.tanh(self.proj(self.temporal(x).flatten(1)))


class StudentPolicy(nn.Module):
  """φ + the teacher's frozen π on {ẑ_t, o_{t−2:t}}; input: the flat H-frame history.

  The history is normalised with the teacher's own o_{t−2:t} normaliser, applied to each
  group of `teacher_frames` frames, so the last group is exactly what the teacher's π saw and
  φ gets the same scaling for free (H must be a multiple of teacher_frames)."""

  def __init__(self, teacher: TeacherActor, encoder: TemporalEncoder, history: int, frame_dim: int,
               train_pi: bool = False):
    super().__init__()
    self.teacher, self.encoder = teacher, encoder
    self.history, self.frame_dim = history, frame_dim
    self.teacher_frames = teacher.proprio_dim // frame_dim
    if self.teacher_frames * frame_dim != teacher.proprio_dim or history % self.teacher_frames:
      raise ApricotError(f"a {history}-frame history of {frame_dim} floats cannot feed a teacher that reads "
                         f"{teacher.proprio_dim} proprio floats")
    dist = teacher.distribution
    self.deterministic = dist.as_deterministic_output_module() if dist is not None else nn.Identity()
    teacher.requires_grad_(False)
    teacher.eval()
    self.pi = copy.deepcopy(teacher.mlp).requires_grad_(True) if train_pi else None
    """the student's own π (train_pi), else None: the teacher's."""

  def trained_parameters(self) -> list[nn.Parameter]:
    """What distillation fits: φ, and the student's π with train_pi."""
    return [*self.encoder.parameters(), *(self.pi.parameters() if self.pi is not None else ())]

  def train(self, mode: bool = True) -> "StudentPolicy":
    super().train(mode)
    self.teacher.eval()  # frozen: its normalisers never update
    return self

  def normalized_frames(self, history: torch.Tensor) -> torch.Tensor:
    k = self.teacher_frames
    x = self.teacher.proprio_normalizer(history.reshape(-1, self.history // k, k * self.frame_dim))
    return x.reshape(-1, self.history, self.frame_dim)

  def act(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(ẑ, deterministic actions)."""
    frames = self.normalized_frames(history)
    z_hat = self.encoder(frames)
    return z_hat, self._pi(z_hat, frames, self.acting_mlp)

  def actions_with(self, history: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """The student's π's deterministic actions on the history's o_{t−2:t} with the latent z."""
    return self._pi(z, self.normalized_frames(history), self.acting_mlp)

  def teacher_actions(self, history: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """The teacher's π on the history's o_{t−2:t} with z (its own z gives the teacher's actions)."""
    return self._pi(z, self.normalized_frames(history), self.teacher.mlp)

  @property
  def acting_mlp(self) -> nn.Module:
    """The π the student acts with: its own (train_pi) or the teacher's."""
    return self.pi if self.pi is not None else self.teacher.mlp

  def _pi(self, z: torch.Tensor, frames: torch.Tensor, mlp: nn.Module) -> torch.Tensor:
    o = frames[:, -self.teacher_frames:].reshape(-1, self.teacher.proprio_dim)
    return self.deterministic(mlp(torch.cat([z, o], dim=-1)))

  def latent(self, history: torch.Tensor) -> torch.Tensor:
    return self.encoder(self.normalized_frames(history))

  def forward(self, history: torch.Tensor) -> torch.Tensor:
    return self.act(history)[1]


# -- teacher and student from checkpoints -----------------------------------------------------

def _teacher_meta(ckpt: dict, path) -> dict:
  try:
    meta = json.loads(ckpt["config"])
    ok = isinstance(meta["train"]["actor"], dict) and isinstance(meta["env"], dict)
  except (KeyError, TypeError, ValueError):
    ok = False
  if not ok:
    raise ApricotError(f"teacher checkpoint {path} lacks its actor or env config")
  return meta


def _teacher_class(actor_cfg: dict):
  cls, kwargs = resolve_actor_class(actor_cfg)
  if not (isinstance(cls, type) and issubclass(cls, TeacherActor)):
    raise ApricotError(f"teacher actor {actor_cfg.get('class_name')!r} is not a TeacherActor: it has no latent "
                       f"encoder to distil")
  return cls, kwargs


def teacher_latent_dim(teacher_meta: dict) -> int:
  """The teacher's latent size, from its config (the class default when the config omits it)."""
  cls, kwargs = _teacher_class(teacher_meta["train"]["actor"])
  return int(kwargs.get("latent_dim", inspect.signature(cls).parameters["latent_dim"].default))


def build_teacher(teacher_meta: dict, state_dict: dict, dims: dict, device) -> TeacherActor:
  """The teacher's actor from its config ("module:Class") and weights, frozen."""
  cls, kwargs = _teacher_class(teacher_meta["train"]["actor"])
  groups = teacher_meta["train"].get("obs_groups", {}).get("actor", ["policy", "privileged"])
  obs = TensorDict({"policy": torch.zeros(1, dims["teacher_frames"] * dims["frame"]),
                    "privileged": torch.zeros(1, dims["privileged"])}, batch_size=[1])
  try:
    teacher = cls(obs, {"actor": groups}, "actor", dims["actions"], **kwargs)
    teacher.load_state_dict(state_dict, strict=True)
  except (RuntimeError, ValueError, KeyError, TypeError) as exc:
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    raise ApricotError(f"the teacher's weights do not fit this environment: {first[:300]}") from None
  return teacher.to(device).requires_grad_(False).eval()


def load_student(ckpt: dict, device="cpu") -> StudentPolicy:
  """A student checkpoint alone → the policy (it carries the teacher's config and weights)."""
  if ckpt.get("stage") != "student":
    raise ApricotError(f"this is a {ckpt.get('stage')} checkpoint, not a student one")
  meta = json.loads(ckpt["config"])
  cfg, dims = StudentConfig.from_dict(meta["student"]), ckpt["dims"]
  teacher = build_teacher(json.loads(ckpt["teacher_config"]), ckpt["teacher_actor_state_dict"], dims, device)
  encoder = TemporalEncoder(dims["frame"], dims["history"], teacher.latent_dim, cfg)
  encoder.load_state_dict(ckpt["encoder_state_dict"], strict=True)
  policy = StudentPolicy(teacher, encoder.to(device), dims["history"], dims["frame"], cfg.train_pi)
  if cfg.train_pi and not ckpt.get("pi_folded", False):
    _load_pi(policy, ckpt)
  return policy.eval()


def _load_pi(policy: StudentPolicy, ckpt: dict) -> None:
  if "pi_state_dict" not in ckpt:
    raise ApricotError("this student was distilled with train_pi but its checkpoint holds no pi_state_dict")
  try:
    policy.pi.load_state_dict(ckpt["pi_state_dict"], strict=True)
  except RuntimeError as exc:
    raise ApricotError(f"the student's π does not fit its teacher's: {str(exc).strip().splitlines()[0][:300]}") \
      from None


# -- the distillation runner ----------------------------------------------------------------

class StudentRunner:
  """Collect K student steps, then fit φ to the teacher's latent over the rollout."""

  def __init__(self, env: ApricotEnv, policy: StudentPolicy, cfg: StudentConfig, bank, meta: dict,
               log_dir: str, device):
    self.env, self.policy, self.cfg, self.bank, self.meta = env, policy, cfg, bank, meta
    self.device, self.log_dir = device, log_dir
    self.teacher = policy.teacher
    self.optimizer = torch.optim.Adam(policy.trained_parameters(), lr=cfg.learning_rate)
    obs = env.get_observations()
    self.storage = RolloutStorage("distillation", env.num_envs, cfg.num_steps_per_env, obs.select("student"),
                                  [self.teacher.latent_dim], str(device))
    self.logger = Logger(log_dir, {"num_steps_per_env": cfg.num_steps_per_env, "algorithm": {},
                                   "logger": "tensorboard"}, meta["env"], env.num_envs, False, 1, 0, str(device))
    self.current_learning_iteration = 0
    self.completed: int | None = None
    self.teacher_eval: dict[str, float] | None = None
    self.best_success = -1.0
    """the highest same-start student success so far (model_best.pt holds that φ)."""
    self.reached: tuple[int, float, float] | None = None
    """(iteration, student success, teacher success) of the evaluation that reached stop_at."""
    self.faults = FaultMonitor(env, cfg.num_steps_per_env)

  def rollout(self) -> None:
    obs = self.env.get_observations()
    tr = RolloutStorage.Transition()
    with torch.inference_mode():
      for _ in range(self.cfg.num_steps_per_env):
        tr.observations = obs.select("student")
        tr.actions, actions = self.policy.act(obs["student"])
        tr.privileged_actions = self.teacher.encode(obs)
        obs, tr.rewards, tr.dones, extras = self.env.step(actions)
        self.storage.add_transition(tr)
        self.logger.process_env_step(tr.rewards, tr.dones, extras)
        tr.clear()

  def update(self) -> dict[str, float]:
    """Minibatch epochs on φ (and the student's π with train_pi) of the configured loss: the
    latent MSE (‖z − ẑ‖² / latent size: the paper's L up to a constant, which Adam does not see),
    the action MSE against the teacher's deterministic actions, or their sum. Returns the
    rollout's latent and action MSE (the student that acted, before this update) and the mean
    minibatch latent MSE (and action MSE) of the fit."""
    s = self.storage
    hist, z = s.observations["student"].flatten(0, 1), s.privileged_actions.flatten(0, 1)
    z_acted = s.actions.flatten(0, 1)  # the ẑ the student acted with
    with torch.no_grad():
      target = self.policy.teacher_actions(hist, z)  # the teacher's deterministic actions
      rollout = {"latent_mse": (z_acted - z).square().mean().item(),
                 "action_mse": (self.policy.actions_with(hist, z_acted) - target).square().mean().item()}
    size = len(z) // self.cfg.num_mini_batches
    latent_total, action_total, count = torch.zeros((), device=z.device), torch.zeros((), device=z.device), 0
    self.policy.train()
    for _ in range(self.cfg.num_learning_epochs):
      order = torch.randperm(len(z)).to(z.device)  # the CPU stream, saved in checkpoints
      for i in range(self.cfg.num_mini_batches):
        idx = order[i * size:(i + 1) * size]
        z_hat, actions = self.policy.act(hist[idx])
        latent_loss = (z_hat - z[idx]).square().mean()
        action_loss = (actions - target[idx]).square().mean()
        loss = {"latent": latent_loss, "action": action_loss, "both": latent_loss + action_loss}[self.cfg.loss]
        self.optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.policy.trained_parameters(), self.cfg.max_grad_norm)
        self.optimizer.step()
        latent_total, action_total = latent_total + latent_loss.detach(), action_total + action_loss.detach()
        count += 1  # no host sync per minibatch
    self.policy.eval()
    s.clear()
    return {**rollout, "latent_mse_fit": latent_total.item() / max(count, 1),
            "action_mse_fit": action_total.item() / max(count, 1)}

  def evaluate(self) -> dict[str, float]:
    eval_cfg = self.env.cfg
    if self.teacher_eval is None:
      self.teacher_eval = same_start_eval(eval_cfg, self.bank, lambda obs: self.teacher(obs))
    student = same_start_eval(eval_cfg, self.bank, lambda obs: self.policy(obs["student"]))
    return {**{f"Eval/student_{k}": v for k, v in student.items()},
            **{f"Eval/teacher_{k}": v for k, v in self.teacher_eval.items()}}

  def learn(self, num_iterations: int, deadline: float | None = None, stop_at: float | None = None) -> list[dict]:
    """Run iterations until `num_iterations`, the deadline or an evaluation whose student
    success reaches `stop_at` × the teacher's; returns each one's losses (and evaluation, when
    there was one)."""
    if self.logger.writer is None:
      self.logger.init_logging_writer()
    records = []
    start_it = self.current_learning_iteration
    total_it = start_it + num_iterations
    try:
      self._iterations(start_it, total_it, deadline, stop_at, records)
    finally:
      self.logger.writer.flush()
    return records

  def _iterations(self, start_it: int, total_it: int, deadline: float | None, stop_at: float | None,
                  records: list) -> None:
    for it in range(start_it, total_it):
      start = time.time()
      self.rollout()
      collect_time, start = time.time() - start, time.time()
      losses = self.update()
      learn_time = time.time() - start
      self.current_learning_iteration = it
      record = {"iteration": it, **losses}
      if self.cfg.eval_interval and (it % self.cfg.eval_interval == 0 or it == total_it - 1):
        record.update(self.evaluate())
        self.logger.ep_extras.append({k: v for k, v in record.items() if k.startswith("Eval/")})
        if record["Eval/student_success"] > self.best_success:
          self.best_success = record["Eval/student_success"]
          self.save(os.path.join(self.log_dir, "model_best.pt"))
        student, teacher = record["Eval/student_success"], record["Eval/teacher_success"]
        if stop_at is not None and teacher > 0 and student >= stop_at * teacher:
          self.reached = (it, student, teacher)
      records.append(record)
      self.logger.log(it=it, start_it=start_it, total_it=total_it, collect_time=collect_time, learn_time=learn_time,
                      loss_dict=losses, learning_rate=self.cfg.learning_rate, action_std=torch.zeros(1),
                      rnd_weight=None)
      self.completed = it
      if self.cfg.save_interval and it % self.cfg.save_interval == 0:
        self.save(os.path.join(self.log_dir, f"model_{it}.pt"))
      self.faults.check()
      if self.reached is not None:
        break
      if deadline is not None:
        if time.time() > deadline:
          break
        print(budget_line(deadline), flush=True)

  def checkpoint(self) -> dict:
    env = self.env
    dims = {"frame": env.frame_dim, "history": self.cfg.history, "teacher_frames": self.policy.teacher_frames,
            "privileged": int(env.privileged.shape[1]), "actions": env.num_actions}
    return {**run_state("student", self.meta["task"], self.current_learning_iteration, self.meta, env),
            "dims": dims, "teacher_config": self.meta["teacher_config"],
            "teacher_iteration": self.meta["teacher_iteration"],
            "teacher_actor_state_dict": self.teacher.state_dict(),
            "encoder_state_dict": self.policy.encoder.state_dict(),
            **({"pi_state_dict": self.policy.pi.state_dict()} if self.policy.pi is not None else {}),
            "optimizer_state_dict": self.optimizer.state_dict(),
            "best_student_success": self.best_success}

  def save(self, path: str) -> None:
    save_checkpoint(path, self.checkpoint())

  def load(self, ckpt: dict) -> None:
    self.policy.encoder.load_state_dict(ckpt["encoder_state_dict"], strict=True)
    if self.policy.pi is not None:
      _load_pi(self.policy, ckpt)
    self.optimizer.load_state_dict(ckpt["optimizer_state_dict"])
    self.best_success = float(ckpt.get("best_student_success", -1.0))  # a resumed run keeps the better best
    self.current_learning_iteration = restore_run_state(ckpt, self.env)


# -- entry point ------------------------------------------------------------------------------

@dataclasses.dataclass(kw_only=True)
class StudentRunConfig(RunConfig):
  """A distillation run: the run's fields, plus the teacher and the student's hyperparameters."""

  teacher: str
  config: StudentConfig = StudentConfig()
  """Hyperparameters of a new run; a resumed run keeps its checkpoint's."""


def _check_teacher(ckpt: dict, path, task: str) -> dict:
  if ckpt.get("stage") != "teacher":
    raise ApricotError(f"--teacher needs a teacher checkpoint; {path} is a {ckpt.get('stage')} checkpoint")
  if ckpt.get("task") != task:
    raise ApricotError(f"--teacher checkpoint is of task {ckpt.get('task')!r}, not {task!r}")
  if "actor_state_dict" not in ckpt:
    raise ApricotError(f"teacher checkpoint {path} holds no actor weights")
  meta = _teacher_meta(ckpt, path)
  teacher_latent_dim(meta)  # the class resolves and is a TeacherActor
  return meta


def _check_resume(resume: dict, path, task: str, teacher: dict, latent: int) -> StudentConfig:
  if resume.get("stage") != "student":
    raise ApricotError(f"--resume with --stage student needs a student checkpoint; {path} is a "
                       f"{resume.get('stage')} checkpoint")
  if resume.get("task") != task:
    raise ApricotError(f"--resume checkpoint is of task {resume.get('task')!r}, not {task!r}")
  try:
    cfg = StudentConfig.from_dict(json.loads(resume["config"])["student"])
    out = resume["encoder_state_dict"]["proj.weight"].shape[0]
    stored = resume["teacher_actor_state_dict"]
  except (KeyError, TypeError, ValueError):
    raise ApricotError(f"{path} is not a complete student checkpoint") from None
  if out != latent:
    raise ApricotError(f"the resumed student's φ outputs {out} latents but the teacher's latent size is {latent}")
  given = teacher["actor_state_dict"]
  if stored.keys() != given.keys() or any(not torch.equal(stored[k], given[k]) for k in stored):
    raise ApricotError(f"--teacher is not the teacher {path} was distilled from")
  return cfg


def student_env_config(teacher_meta: dict, args: StudentRunConfig, history: int) -> EnvConfig:
  """The teacher's env (rewards, scales, noise, buffers) with the student's worlds and history;
  buffers are the teacher's, or the run's when larger."""
  stored = EnvConfig.from_dict(teacher_meta["env"])
  env = EnvConfig.from_dict(teacher_meta["env"], num_envs=args.num_envs, device=args.device, seed=args.seed,
                            nconmax=max(stored.sim.nconmax, args.nconmax or 0),
                            njmax=max(stored.sim.njmax, args.njmax or 0))
  return dataclasses.replace(env, history=history)


def build_runner(args: StudentRunConfig, log=print, overwrite: bool = False) -> StudentRunner:
  """Check the inputs and claim the log dir (before any heavy work), then the env, the student
  and its runner, resumed when asked. The runner holds the log dir's lock (`run_folder`)."""
  task = get_task(args.task)
  torch.manual_seed(args.seed)
  np.random.seed(args.seed)
  teacher_ckpt = load_checkpoint(args.teacher)
  teacher_meta = _check_teacher(teacher_ckpt, args.teacher, task.name)
  latent = teacher_latent_dim(teacher_meta)
  resume = load_checkpoint(args.resume) if args.resume else None
  cfg = args.config
  if resume is not None:
    cfg = _check_resume(resume, args.resume, task.name, teacher_ckpt, latent)
    if int(resume["iteration"]) + 1 >= args.max_iterations:
      raise ApricotError(f"the checkpoint is at iteration {resume['iteration']}; --max-iterations "
                         f"{args.max_iterations} leaves nothing to train")
  validate_student_config(dataclasses.asdict(cfg))
  if args.stop_at is not None and not cfg.eval_interval:
    raise ApricotError("--stop-at is judged by the same-start evaluations, which eval_interval=0 turns off")
  bank = obtain_bank(task, args.bank, args.num_envs, args.device, args.seed, log) if args.bank else None
  log_dir = Path(args.log_dir or f"runs/{task.name}_student/{time.strftime('%Y%m%d-%H%M%S')}")
  folder = claim_run_folder(log_dir, overwrite, {"--resume": args.resume, "--teacher": args.teacher,
                                                 "--bank": args.bank}, log)
  try:
    if bank is None:
      bank = obtain_bank(task, None, args.num_envs, args.device, args.seed, log)
    runner = _build(args, task, bank, teacher_ckpt, teacher_meta, resume, cfg, log_dir, log)
  except BaseException:
    folder.release()
    raise
  runner.run_folder = folder
  return runner


def _build(args: StudentRunConfig, task, bank, teacher_ckpt: dict, teacher_meta: dict, resume: dict | None,
           cfg: StudentConfig, log_dir: Path, log=print) -> StudentRunner:
  env_cfg = student_env_config(teacher_meta, args, cfg.history)
  env = ApricotEnv(env_cfg, bank)
  set_matmul(args.matmul, str(env.device))
  dims = {"frame": env.frame_dim, "teacher_frames": env_cfg.teacher_frames, "privileged": int(env.privileged.shape[1]),
          "actions": env.num_actions}
  teacher = build_teacher(teacher_meta, teacher_ckpt["actor_state_dict"], dims, env.device)
  encoder = TemporalEncoder(env.frame_dim, cfg.history, teacher.latent_dim, cfg).to(env.device)
  policy = StudentPolicy(teacher, encoder, cfg.history, env.frame_dim, cfg.train_pi).eval()
  meta = {"task": task.name, "student": dataclasses.asdict(cfg), "env": env_cfg.to_dict(),
          "args": dataclasses.asdict(args), "teacher_config": teacher_ckpt["config"],
          "teacher_iteration": int(teacher_ckpt.get("iteration", -1))}
  runner = StudentRunner(env, policy, cfg, bank, meta, str(log_dir), env.device)
  if resume is not None:
    runner.load(resume)
    log(f"resumed {args.resume} at iteration {runner.current_learning_iteration}")
  return runner


def train_student(args: StudentRunConfig, log=print, overwrite: bool = False) -> Path:
  """Distil a student into a fresh (or, with `overwrite`, a cleared) log dir; SIGINT/SIGTERM
  save the last finished iteration, then raise Interrupted (see train())."""
  runner = build_runner(args, log, overwrite)
  with runner.run_folder, interrupts.catching():
    deadline = args.deadline()
    stopped = None
    try:
      runner.learn(args.max_iterations - runner.current_learning_iteration, deadline, args.stop_at)
    except PersistentOverflow as exc:
      stopped = str(exc)
    except KeyboardInterrupt as exc:
      if runner.completed is None:
        raise
      log(f"interrupted ({interrupts.name(interrupts.signal_of(exc))}): saving the last finished iteration, "
          f"{runner.completed}")
    if runner.completed is None:
      raise ApricotError("training stopped before finishing an iteration; nothing to save")
    if runner.reached is not None:
      it, student, teacher = runner.reached
      log(f"--stop-at {100 * args.stop_at:g} % reached after iteration {it}: the student {100 * student:.1f} %, "
          f"the teacher {100 * teacher:.1f} % from the same starts (ratio {student / teacher:.2f})")
    elif runner.completed < args.max_iterations - 1 and deadline is not None and time.time() > deadline:
      log(f"time budget of {args.max_minutes} min spent after iteration {runner.completed}")
    runner.current_learning_iteration = runner.completed
    final = Path(runner.log_dir) / "model_final.pt"
    save_final(runner.checkpoint, final, "distillation")
    log(f"wrote {final} (iteration {runner.current_learning_iteration})")
    if (Path(runner.log_dir) / "model_best.pt").exists():
      log(f"model_best.pt: the student of the best same-start success so far ({100 * runner.best_success:.1f} %)")
    end_run(stopped, runner.current_learning_iteration, final)
  return final
