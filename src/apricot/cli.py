"""The `apricot` command line. Bad input ends in one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

EXIT_USAGE = 2


class UsageError(Exception):
  """Bad command-line input: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
  def error(self, message):  # one line instead of usage + error
    raise UsageError(message)


def positive_int(text: str) -> int:
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
  if value <= 0:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
  return value


def non_negative_int(text: str) -> int:
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
  if value < 0:
    raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {value}")
  return value


def positive_float(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
  if not value > 0 or value == float("inf"):
    raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
  return value


def output_path(text: str) -> Path:
  """A file path whose folder exists and is writable (checked before any work starts)."""
  path = Path(text)
  folder = path.parent if str(path.parent) else Path(".")
  if not folder.is_dir():
    raise argparse.ArgumentTypeError(f"output folder does not exist: {folder}")
  if path.is_dir():
    raise argparse.ArgumentTypeError(f"output path is a folder: {path}")
  import os

  if not os.access(folder, os.W_OK):
    raise argparse.ArgumentTypeError(f"output folder is not writable: {folder}")
  return path


def add_matmul_arg(p: argparse.ArgumentParser) -> None:
  from apricot.precision import MATMUL

  p.add_argument("--matmul", choices=MATMUL, default="tf32",
                 help="float32 matmul precision of the learner on a GPU: tf32 tensor cores (default) or full fp32; "
                      "no effect on the CPU")


def _add_device(p: argparse.ArgumentParser) -> None:
  p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when a GPU is present, else cpu)")


def _cmd_states(args) -> None:
  from apricot.bank import BankConfig, format_report, generate_bank, save_bank
  from apricot.shapes import SHAPE_SETS

  if args.from_checkpoint:
    return _chain_states(args)
  if args.task or args.bank:
    raise UsageError("--task and --bank go with --from-checkpoint (a chained bank)")
  if args.shape_set not in SHAPE_SETS:
    raise UsageError(f"unknown shape set {args.shape_set!r}; valid: {', '.join(SHAPE_SETS)}")
  print(f"apricot states: settling {args.num_envs} noisy grasps ({args.shape_set} shapes), "
        f"then {args.control_iters} control steps of holding ...", flush=True)
  report = generate_bank(BankConfig(num_envs=args.num_envs, device=args.device, seed=args.seed,
                                    shape_set=args.shape_set, control_iters=args.control_iters))
  print(format_report(report))
  if len(report.bank) == 0:
    raise UsageError("no grasp held; nothing written")
  save_bank(args.out, report.bank)
  print(f"wrote {len(report.bank)} states to {args.out} in {report.seconds:.1f} s")


def _chain_states(args) -> None:
  """`--from-checkpoint A.pt --task primitive_b`: A's successful final states start B."""
  from apricot.bank import save_bank
  from apricot.rollout import chain_bank
  from apricot.shapes import ALL_SHAPES
  from apricot.task import get_task
  from apricot.train import load_checkpoint, obtain_bank

  if not args.task:
    raise UsageError("--from-checkpoint needs --task (the primitive that starts from these states)")
  source = get_task(load_checkpoint(args.from_checkpoint).get("task", ""))
  get_task(args.task)
  start = obtain_bank(source, args.bank, args.num_envs, args.device, args.seed, log=print)
  print(f"apricot states: rolling out {source.name} in {args.num_envs} worlds, one episode each ...", flush=True)
  bank, finals = chain_bank(args.from_checkpoint, args.task, start, args.num_envs, args.device, args.seed)
  for sid in np.unique(finals.shape_id):
    sel = finals.shape_id == sid
    print(f"{ALL_SHAPES[sid].name:<14}{int(finals.success[sel].sum()):>8d}{int(sel.sum()):>8d}"
          f"{finals.success[sel].mean():>8.1%}")
  print(f"{source.name} succeeded in {int(finals.success.sum())} of {len(finals.success)} episodes")
  if len(bank) == 0:
    raise UsageError(f"no episode of {source.name} succeeded; nothing written")
  save_bank(args.out, bank)
  print(f"wrote {len(bank)} states for {args.task} to {args.out}")


def _cmd_scene(args) -> None:
  from apricot.bank import load_bank
  from apricot.scene import write_scene_xml

  if args.bank is None:
    write_scene_xml(args.out)
    print(f"wrote {args.out} (no keyframe: pass --bank FILE to start from a held grasp)")
    return
  bank = load_bank(args.bank)
  rows = np.flatnonzero(bank.shape_id == 0)  # the scene's object geom shows shape 0
  if len(rows) == 0:
    raise UsageError(f"{args.bank} holds no state of shape 0 (the scene's default object)")
  r = int(rows[0])
  write_scene_xml(args.out, keyframe=(bank.qpos[r].astype(np.float64), bank.ctrl[r].astype(np.float64)))
  print(f"wrote {args.out} (keyframe 'grasp': bank state {r}, a held grasp of shape 0)")


def _cmd_grasp_search(args) -> None:
  from apricot.bank import atomic_write
  from apricot.grasp import load_grasp, search

  init = load_grasp(args.init) if args.init else None
  grasp = search(iterations=args.iterations, population=args.population, device=args.device,
                 seed=args.seed, init=init, log=lambda s: print(s, flush=True))
  atomic_write(args.out, lambda tmp: Path(tmp).write_text(json.dumps(grasp.to_json(), indent=1)))
  print(f"wrote {args.out}")


def _cmd_reach(args) -> None:
  from apricot.bank import load_bank
  from apricot.reach import finger_reach, format_reach
  from apricot.scene import compile_scene

  _, mjm = compile_scene()
  bank = load_bank(args.bank, mjm.nq, mjm.nv, mjm.nu)
  rows = np.random.default_rng(args.seed).choice(len(bank.qpos), min(args.states, len(bank.qpos)), replace=False)
  print(format_reach(finger_reach(bank, sorted(int(r) for r in rows), args.finger, args.points), args.finger,
                     args.points))


def _cmd_crossing_starts(args) -> None:
  from apricot.bank import load_bank, save_bank
  from apricot.crossing import (FINGER_INDEX, crossing_starts, format_crossing, policy_states,
                                with_crossing_starts)
  from apricot.rollout import checkpoint_meta
  from apricot.scene import compile_scene
  from apricot.train import load_checkpoint

  _, mjm = compile_scene()
  bank = load_bank(args.bank, mjm.nq, mjm.nv, mjm.nu)
  if (bank.stage != 0).any():
    raise UsageError(f"{args.bank} already holds crossing starts; start from a bank of grasps")
  if args.min_across is not None and not -1.0 <= args.min_across < 1.0:
    raise UsageError(f"--min-across {args.min_across:g}: must be in [-1, 1)")
  source = bank
  if args.from_checkpoint:
    crossing = checkpoint_meta(load_checkpoint(args.from_checkpoint))["env"].get("crossing_finger")
    if crossing != FINGER_INDEX[args.finger]:
      raise UsageError(f"{args.from_checkpoint} crosses finger {crossing}, not {args.finger}")
    print(f"apricot crossing-starts: {args.states} worlds of {args.from_checkpoint} for {args.policy_steps} steps "
          "...", flush=True)
    source = policy_states(args.from_checkpoint, bank, args.states, args.policy_steps, args.device, args.seed)
  rows = np.random.default_rng(args.seed).choice(len(source), min(args.states, len(source)), replace=False)
  print(f"apricot crossing-starts: gridding finger {args.finger} ({args.points}^4 poses) from {len(rows)} of "
        f"{len(source)} states, then {args.settle_steps} control steps of settling ...", flush=True)
  report = crossing_starts(source, sorted(int(r) for r in rows), args.finger, args.points, args.settle_steps,
                           args.seed, args.device, workers=args.workers, min_across=args.min_across,
                           log=lambda s: print(s, flush=True))
  print(format_crossing(report))
  if len(report.states) == 0:
    raise UsageError("no crossing state held after settling; nothing written")
  out = with_crossing_starts(bank, report.states)
  save_bank(args.out, out)
  print(f"wrote {len(out)} states to {args.out}: the {len(bank)} of {args.bank}, then {len(report.states)} "
        "crossing starts")


def _cmd_tasks(args) -> None:
  from apricot.task import tasks

  for name, spec in tasks().items():
    print(f"{name:<13} {spec.summary}")


def _cmd_train(args) -> None:
  from apricot.sim import resolve_device
  from apricot.train import TrainArgs, train

  if args.stage == "student" and args.teacher is None:
    raise UsageError("--stage student needs --teacher CKPT (a teacher checkpoint of the same task)")
  if args.stage == "teacher" and args.teacher is not None:
    raise UsageError("--teacher is only for --stage student")
  resolve_device(args.device)  # fail fast on --device cuda without a GPU
  overrides = tuple(args.set or ())
  if args.stage == "student":
    from apricot.overrides import apply_to_dataclass
    from apricot.student import StudentConfig

    if overrides and args.resume:
      raise UsageError("--set with --stage student --resume: a resumed student keeps its checkpoint's hyperparameters")
    student_cfg = apply_to_dataclass(StudentConfig(), overrides, "the student config")
  else:
    from apricot.overrides import apply_to_task
    from apricot.task import get_task

    apply_to_task(get_task(args.task), overrides)  # fail fast on a bad key or value
  num_envs = args.num_envs or (4096 if resolve_device(args.device).startswith("cuda") else 64)
  if args.gpus > 1 and "WORLD_SIZE" not in os.environ:
    return _launch_ranks(args)
  _interrupt_on_sigterm()
  if args.stage == "student":
    from apricot.student import StudentArgs, train_student

    train_student(StudentArgs(task=args.task, teacher=args.teacher, num_envs=num_envs, device=args.device,
                              max_iterations=args.max_iterations, seed=args.seed, log_dir=args.log_dir,
                              resume=args.resume, bank=args.bank, max_minutes=args.max_minutes,
                              nconmax=args.nconmax, njmax=args.njmax, config=student_cfg, matmul=args.matmul),
                  log=lambda s: print(s, flush=True))
    return
  train(TrainArgs(task=args.task, num_envs=num_envs, device=args.device, max_iterations=args.max_iterations,
                  seed=args.seed, log_dir=args.log_dir, resume=args.resume, bank=args.bank,
                  max_minutes=args.max_minutes, nconmax=args.nconmax, njmax=args.njmax, overrides=overrides,
                  matmul=args.matmul),
        log=lambda s: print(s, flush=True))


def _interrupt_on_sigterm() -> None:
  """A scheduler's SIGTERM (preemption, `kill PID`) ends training as Ctrl-C does: the last
  finished iteration is saved as model_final.pt."""
  import signal

  def interrupt(signum, frame):
    raise KeyboardInterrupt

  signal.signal(signal.SIGTERM, interrupt)


def _launch_ranks(args) -> None:
  """`--gpus N`: the same command in N processes under torchrun (one per GPU; gloo on the CPU)."""
  from torch.distributed.run import main as torchrun

  if args.stage != "teacher":
    raise UsageError("--gpus is for teacher training; distil the student on one GPU")
  if (args.device or "cuda").startswith("cuda"):
    import torch

    if torch.cuda.device_count() < args.gpus:
      raise UsageError(f"--gpus {args.gpus} but only {torch.cuda.device_count()} CUDA device(s) are visible")
  argv, skip = [], False
  for a in args.argv:
    if skip:
      skip = False
    elif a == "--gpus":
      skip = True
    elif not a.startswith("--gpus="):
      argv.append(a)
  torchrun([f"--nproc-per-node={args.gpus}", "--standalone", "-m", "apricot.cli", *argv])


def build_parser() -> argparse.ArgumentParser:
  parser = _Parser(prog="apricot", description="APriCoT in-hand tool manipulation on MuJoCo-Warp.")
  sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

  p = sub.add_parser("states", help="generate an initial-state bank (.npz) of held grasps")
  p.add_argument("--num-envs", type=positive_int, default=1024, help="worlds simulated (default 1024)")
  p.add_argument("--out", type=output_path, required=True, help="bank file to write (.npz)")
  p.add_argument("--seed", type=non_negative_int, default=0)
  p.add_argument("--shape-set", default="train", help="train or grid (default train)")
  p.add_argument("--control-iters", type=positive_int, default=50, help="hold duration in control steps")
  p.add_argument("--from-checkpoint", default=None,
                 help="chain: roll out this policy (a teacher or a student) and keep the final states of its "
                      "successful episodes")
  p.add_argument("--task", default=None, help="with --from-checkpoint: the task these states start")
  p.add_argument("--bank", default=None, help="with --from-checkpoint: the policy's own initial states")
  _add_device(p)
  p.set_defaults(run=_cmd_states)

  p = sub.add_parser("tasks", help="list the registered tasks")
  p.set_defaults(run=_cmd_tasks)

  p = sub.add_parser("train", help="train a teacher policy with PPO (rsl-rl-lib)")
  p.add_argument("--task", required=True, help="a task name (see `apricot tasks`)")
  p.add_argument("--num-envs", type=positive_int, default=None,
                 help="parallel worlds (default 4096 on a GPU, 64 on the CPU)")
  p.add_argument("--max-iterations", type=positive_int, default=1000,
                 help="train until this many PPO iterations in total (a resumed run keeps counting)")
  p.add_argument("--seed", type=non_negative_int, default=0)
  p.add_argument("--log-dir", default=None, help="tensorboard logs and checkpoints (default runs/TASK/DATE)")
  p.add_argument("--resume", default=None, help="continue from this checkpoint")
  p.add_argument("--bank", default=None, help="initial-state bank (.npz); primitive_a generates one if omitted")
  p.add_argument("--max-minutes", type=positive_float, default=None,
                 help="stop and save after the iteration that passes this wall-clock budget")
  p.add_argument("--gpus", type=positive_int, default=1,
                 help="processes (one per GPU) under torchrun; --num-envs is per process, so N x num-envs worlds "
                      "in all; rank 0 logs and writes checkpoints")
  p.add_argument("--nconmax", type=positive_int, default=24, help="contacts allocated per world (default 24)")
  p.add_argument("--njmax", type=positive_int, default=64, help="constraint rows per world (default 64)")
  p.add_argument("--stage", choices=("teacher", "student"), default="teacher",
                 help="teacher: PPO with privileged h_t; student: distil --teacher's latent into φ")
  p.add_argument("--teacher", default=None, help="teacher checkpoint to distil (--stage student)")
  p.add_argument("--set", action="append", metavar="KEY=VALUE",
                 help="change a hyperparameter (repeatable). Teacher: a path into the task's PPO config "
                      "(algorithm.learning_rate=3e-4, num_steps_per_env=32, actor.distribution_cfg.init_std=0.3), "
                      "reward.FIELD (reward.c_term=0.2) or episode_length=150; student: a StudentConfig field "
                      "(learning_rate=1e-3). Unknown keys and wrong types are refused")
  add_matmul_arg(p)
  _add_device(p)
  p.set_defaults(run=_cmd_train)

  p = sub.add_parser("scene", help="write the whole scene (hand + every object mesh) as one MJCF")
  p.add_argument("--out", type=output_path, required=True)
  p.add_argument("--bank", default=None, help="start the keyframe from this bank's first held grasp of shape 0")
  p.set_defaults(run=_cmd_scene)

  p = sub.add_parser("reach", help="where a crossing finger's tip can go from a bank's grasps (kinematic check, CPU)")
  p.add_argument("--bank", required=True, help="initial-state bank (.npz)")
  p.add_argument("--finger", default="R", choices=("T", "I", "M", "R"), help="the crossing finger (default R)")
  p.add_argument("--states", type=positive_int, default=3, help="bank states drawn at random (default 3)")
  p.add_argument("--points", type=positive_int, default=10, help="grid values per joint (default 10: 10^4 poses)")
  p.add_argument("--seed", type=non_negative_int, default=0)
  p.set_defaults(run=_cmd_reach)

  p = sub.add_parser("crossing-starts", help="add start states part-way through a crossing to a bank (for training)")
  p.add_argument("--bank", required=True, help="initial-state bank of grasps (.npz)")
  p.add_argument("--out", type=output_path, required=True, help="bank file to write: the input's states plus the new")
  p.add_argument("--finger", default="R", choices=("T", "I", "M", "R"), help="the crossing finger (default R)")
  p.add_argument("--states", type=positive_int, default=500,
                 help="bank states gridded; each gives up to one state over the top and one down the far side "
                      "(default 500)")
  p.add_argument("--points", type=positive_int, default=10, help="grid values per joint (default 10)")
  p.add_argument("--settle-steps", type=positive_int, default=10, help="control steps under constant targets")
  p.add_argument("--from-checkpoint", default=None,
                 help="pose from where this teacher has the hand after --policy-steps steps from the bank's grasps "
                      "(--states worlds) instead of from the grasps")
  p.add_argument("--policy-steps", type=positive_int, default=30, help="with --from-checkpoint (default 30)")
  p.add_argument("--workers", type=positive_int, default=1, help="processes for the grids (default 1)")
  p.add_argument("--min-across", type=float, default=None,
                 help="over the top, only poses with the tip at least this far across: -1 the near rim, 0 the "
                      "mid-plane, 1 the far rim (default: any)")
  p.add_argument("--seed", type=non_negative_int, default=0)
  _add_device(p)
  p.set_defaults(run=_cmd_crossing_starts)

  p = sub.add_parser("grasp-search", help="re-derive the initial grasp by a batched CEM search")
  p.add_argument("--out", type=output_path, required=True, help="grasp file to write (.json)")
  p.add_argument("--init", default=None, help="start the search from this grasp file")
  p.add_argument("--iterations", type=positive_int, default=8)
  p.add_argument("--population", type=positive_int, default=24)
  p.add_argument("--seed", type=non_negative_int, default=0)
  _add_device(p)
  p.set_defaults(run=_cmd_grasp_search)
  from apricot import bench; bench.register(sub)
  from apricot import export; export.register(sub)
  from apricot import evaluate; evaluate.register(sub)
  from apricot import curves; curves.register(sub)
  return parser


def main(argv: list[str] | None = None) -> int:
  from apricot.errors import ApricotError

  try:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    args.run(args)
  except (UsageError, ApricotError) as exc:
    print(f"apricot: error: {exc}", file=sys.stderr)
    return EXIT_USAGE
  except KeyboardInterrupt:
    print("apricot: interrupted", file=sys.stderr)
    return 130
  return 0


if __name__ == "__main__":
  sys.exit(main())
