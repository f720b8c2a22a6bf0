"""`apricot train`: a teacher with PPO, or (`--stage student`) the student distilled from one;
`--gpus N` runs the same command in N processes under torchrun."""

from __future__ import annotations

import os

import torch
from torch.distributed.run import main as torchrun

from apricot.cli.args import (add_device, add_matmul, add_set, input_file, non_negative_int, positive_float,
                              positive_int, seed, share)
from apricot.env.overrides import apply_to_task
from apricot.errors import ApricotError
from apricot.rl import interrupts
from apricot.rl.run import RunConfig
from apricot.rl.student import StudentRunConfig, task_student_config, train_student
from apricot.rl.train import train
from apricot.rl.validate import validate_distributed_env, validate_task
from apricot.sim.worlds import DEFAULT_NUM_ENVS, SimConfig, default_num_envs, resolve_device
from apricot.tasks import get_task
from apricot.eval.rollout import shipped_chain_starts
from apricot.rl.shipped import shipped_chain
from apricot.tools.crossing import crossing_seeder


def run(args) -> None:
  if args.stage == "student" and args.teacher is None:
    raise ApricotError("--stage student needs --teacher CKPT (a teacher checkpoint of the same task)")
  if args.stage == "teacher" and args.teacher is not None:
    raise ApricotError("--teacher is only for --stage student")
  resolve_device(args.device)  # fail fast on --device cuda without a GPU
  validate_distributed_env()
  overrides = tuple(args.set or ())
  num_envs = args.num_envs or default_num_envs(args.device)
  if args.stage == "student":
    if overrides and args.resume:
      raise ApricotError("--set with --stage student --resume: a resumed student keeps its checkpoint's "
                         "hyperparameters")
    student_cfg = task_student_config(args.task, overrides)  # checked before anything is built
  else:
    validate_task(apply_to_task(get_task(args.task), overrides), num_envs)  # fail fast on a bad key or value
  if args.gpus > 1 and "WORLD_SIZE" not in os.environ:
    return _launch_ranks(args)
  _interrupt_on_sigterm()
  fields = dict(task=args.task, num_envs=num_envs, device=args.device, max_iterations=args.max_iterations,
                seed=args.seed, log_dir=args.log_dir, resume=args.resume, bank=args.bank,
                max_minutes=args.max_minutes, nconmax=args.nconmax, njmax=args.njmax, overrides=overrides,
                matmul=args.matmul, stop_at=args.stop_at)
  log = lambda s: print(s, flush=True)  # noqa: E731
  if args.stage == "student":
    if args.curriculum == "on" and (args.own_share != RunConfig.own_share
                                    or args.crossing_seeds != RunConfig.crossing_seeds):
      raise ApricotError("--own-share and --crossing-seeds are for a teacher's curriculum; a student distils from "
                         "its bank")
    if args.eval_interval != RunConfig.eval_interval:
      raise ApricotError("--eval-interval is for a teacher; a student's evaluations are --set eval_interval=N")
    train_student(StudentRunConfig(**fields, teacher=args.teacher, config=student_cfg), log=log,
                  overwrite=args.overwrite)
    return
  run_cfg = RunConfig(**fields, curriculum=args.curriculum == "on", own_share=args.own_share,
                      crossing_seeds=args.crossing_seeds, eval_interval=args.eval_interval)
  pose = crossing_seeder(get_task(args.task).crossing_finger, args.seed, args.device)
  starts = None
  if args.bank is None and get_task(args.task).initial_states != "sim":
    shipped_chain("teacher", through=get_task(args.task).initial_states)  # a missing policy: one line, before any work
    starts = lambda: shipped_chain_starts(args.task, num_envs, args.device, args.seed, log)  # noqa: E731
  train(run_cfg, log=log, overwrite=args.overwrite, pose_crossings=pose, make_starts=starts)


def _interrupt_on_sigterm() -> None:
  """A scheduler's SIGTERM (preemption, `kill PID`) ends training as Ctrl-C does: the last
  finished iteration is saved as model_final.pt, then the command exits with 143 (130 for
  Ctrl-C); a second signal waits for the save (apricot.rl.interrupts)."""
  interrupts.install()


def _launch_ranks(args) -> None:
  """`--gpus N`: the same command in N processes under torchrun (one per GPU; gloo on the CPU)."""
  if args.stage != "teacher":
    raise ApricotError("--gpus is for teacher training; distil the student on one GPU")
  if (args.device or "cuda").startswith("cuda") and torch.cuda.device_count() < args.gpus:
    raise ApricotError(f"--gpus {args.gpus} but only {torch.cuda.device_count()} CUDA device(s) are visible")
  argv, skip = [], False
  for a in args.argv:
    if skip:
      skip = False
    elif a == "--gpus":
      skip = True
    elif not a.startswith("--gpus="):
      argv.append(a)
  torchrun([f"--nproc-per-node={args.gpus}", "--standalone", "-m", "apricot.cli", *argv])


def register(sub) -> None:
  p = sub.add_parser("train", help="train a teacher policy with PPO (rsl-rl-lib)")
  p.add_argument("--task", required=True, help="a task name (see `apricot tasks`)")
  p.add_argument("--num-envs", type=positive_int, default=None,
                 help=f"parallel worlds (default {DEFAULT_NUM_ENVS['cuda']} on a GPU, {DEFAULT_NUM_ENVS['cpu']} on the CPU)")
  p.add_argument("--max-iterations", type=positive_int, default=1000,
                 help="train until this many PPO iterations in total (a resumed run keeps counting)")
  p.add_argument("--seed", type=seed, default=0)
  p.add_argument("--log-dir", default=None, help="tensorboard logs and checkpoints (default runs/TASK/DATE)")
  p.add_argument("--resume", type=input_file("checkpoint"), default=None,
                 help="continue from this checkpoint (a teacher keeps the checkpoint's --set changes; --set given "
                      "now is applied on top)")
  p.add_argument("--bank", type=input_file("bank file"), default=None,
                 help="initial-state bank (.npz); if omitted, primitive_a generates grasps and B–D chain them through "
                      "the shipped teachers of the primitives before (policies/)")
  p.add_argument("--overwrite", action="store_true",
                 help="train into a --log-dir that holds another run, deleting its checkpoints and event files "
                      "(without it such a folder is refused)")
  p.add_argument("--max-minutes", type=positive_float, default=None,
                 help="stop and save after the iteration that passes this wall-clock budget")
  p.add_argument("--gpus", type=positive_int, default=1,
                 help="processes (one per GPU) under torchrun; --num-envs is per process, so N x num-envs worlds "
                      "in all; rank 0 logs and writes checkpoints")
  p.add_argument("--nconmax", type=positive_int, default=None, help=f"contacts allocated per world (default {SimConfig.nconmax})")
  p.add_argument("--njmax", type=positive_int, default=None, help=f"constraint rows per world (default {SimConfig.njmax})")
  p.add_argument("--stage", choices=("teacher", "student"), default="teacher",
                 help="teacher: PPO with privileged h_t; student: distil --teacher's latent into φ")
  p.add_argument("--teacher", type=input_file("checkpoint"), default=None,
                 help="teacher checkpoint to distil (--stage student)")
  add_set(p, "change a hyperparameter (repeatable). Teacher: a path into the task's PPO config "
             "(algorithm.learning_rate=3e-4, num_steps_per_env=32, actor.distribution_cfg.init_std=0.3), "
             "reward.FIELD (reward.c_term=0.2) or episode_length=150; student: a StudentConfig field "
             "over the task's student defaults (learning_rate=1e-3, loss=latent). Unknown keys and wrong types "
             "are refused")
  p.add_argument("--curriculum", choices=("on", "off"), default="on",
                 help="teacher of a primitive: restart a share of the episodes from crossing states its own rollouts "
                      "reached (on, default), or train from the task's own bank alone (off)")
  p.add_argument("--own-share", type=share, default=RunConfig.own_share, metavar="F",
                 help=f"with the curriculum: the share of episodes that start from the task's own bank, in (0, 1] "
                      f"(default {RunConfig.own_share})")
  p.add_argument("--crossing-seeds", type=non_negative_int, default=RunConfig.crossing_seeds, metavar="N",
                 help="with the curriculum and a bank without crossing starts: pose N of the bank's states over the "
                      "top and down the far side to seed the archive (default "
                      f"{RunConfig.crossing_seeds}; 0: the archive starts empty)")
  p.add_argument("--eval-interval", type=non_negative_int, default=RunConfig.eval_interval, metavar="N",
                 help="a teacher: every N iterations, from its first success in training on, evaluate its deterministic policy "
                      "from the same starts of the task's own bank and keep the best as model_best.pt (primitives A-C: "
                      "ranked by success times the share of 64 successful ends that hold with the next primitive's "
                      "finger lifted; default "
                      f"{RunConfig.eval_interval}; 0: never)")
  p.add_argument("--stop-at", type=share, default=None, metavar="F",
                 help="stop (and save) after the same-start evaluation that reaches F in (0, 1]: a teacher's success "
                      "from its own starts (of primitives A-C: times the share of its successful ends that hold with "
                      "the next primitive's finger lifted, what model_best.pt is ranked by), a student's success as "
                      "a share of its teacher's from the same starts "
                      "(default: the budget alone)")
  add_matmul(p)
  add_device(p)
  p.set_defaults(run=run)
