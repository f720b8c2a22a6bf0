"""`apricot bench`: env-step and training throughput against raw MuJoCo-Warp."""

from __future__ import annotations

import argparse
from pathlib import Path

from apricot.cli.args import (add_device, add_matmul, add_set, input_file, output_path, png_path, positive_int,
                              refuse_inputs_as_outputs, seed)
from apricot.env.overrides import apply_to_task
from apricot.rl.validate import validate_task
from apricot.sim.bank import BankError, load_bank, validate_bank
from apricot.sim.worlds import resolve_device
from apricot.tasks import get_task
from apricot.tools.bench import (DEFAULT_REPEATS, DEFAULT_SIZES, DEFAULT_STEPS, DEFAULT_TRAIN_ITERATIONS, BenchConfig,
                                 format_report, run as run_bench, write_plot)


def world_counts(text: str) -> tuple[int, ...]:
  """'1024,4096' → (1024, 4096); every entry a positive integer."""
  sizes = []
  for part in text.split(","):
    try:
      value = int(part)
    except ValueError:
      value = 0
    if value <= 0:
      raise argparse.ArgumentTypeError(f"world counts must be positive integers, got {part.strip()!r} in {text!r}")
    sizes.append(value)
  return tuple(sizes)


def run(args) -> None:
  refuse_inputs_as_outputs({"--json": args.json, "--plot": args.plot}, {"--bank": args.bank})
  overrides = tuple(args.set or ())
  validate_task(apply_to_task(get_task(args.task), overrides))  # every input checked before anything is simulated
  if args.bank is not None and not Path(args.bank).is_file():
    raise BankError(f"bank file not found: {args.bank}")
  if args.bank is not None:
    validate_bank(load_bank(args.bank), shape_set=None, where=args.bank)
  cfg = BenchConfig(task=args.task, sizes=args.num_envs, device=args.device, steps=args.steps, repeats=args.repeats,
                    train_iterations=args.train_iterations, bank=args.bank, seed=args.seed,
                    overrides=overrides, matmul=args.matmul)
  device = resolve_device(args.device)
  print(f"apricot bench: {args.task}, worlds {','.join(map(str, cfg.resolved(device).sizes))} on {device}", flush=True)
  report = run_bench(cfg, args.json, log=lambda s: print(s, flush=True))
  print(format_report(report))
  if args.json is not None:
    print(f"wrote {args.json}")
  if args.plot is not None:
    write_plot(args.plot, report)
    print(f"wrote {args.plot}")


def _defaults(table: dict) -> str:
  show = lambda v: ",".join(map(str, v)) if isinstance(v, tuple) else str(v)  # noqa: E731
  return f"default {show(table['cuda'])} on a GPU, {show(table['cpu'])} on the CPU"


def register(sub) -> None:
  p = sub.add_parser("bench", help="env-step and training throughput against raw MuJoCo-Warp")
  p.add_argument("--task", default="primitive_c", metavar="NAME", help="a task name (default primitive_c)")
  p.add_argument("--num-envs", type=world_counts, default=None, metavar="N[,N...]",
                 help=f"comma-separated world counts, run in increasing order ({_defaults(DEFAULT_SIZES)})")
  p.add_argument("--steps", type=positive_int, default=None, metavar="N",
                 help=f"control steps per timed repeat ({_defaults(DEFAULT_STEPS)})")
  p.add_argument("--repeats", type=positive_int, default=None, metavar="N",
                 help=f"timed repeats, the median is reported ({_defaults(DEFAULT_REPEATS)})")
  p.add_argument("--train-iterations", type=positive_int, default=None, metavar="N",
                 help=f"timed PPO iterations after one warm-up ({_defaults(DEFAULT_TRAIN_ITERATIONS)})")
  p.add_argument("--bank", type=input_file("bank file"), default=None, metavar="FILE",
                 help="initial-state bank (.npz); default: a small generated grasp bank")
  p.add_argument("--json", type=output_path, default=None, metavar="OUT.json", help="write every figure as JSON")
  p.add_argument("--plot", type=png_path, default=None, metavar="OUT.png", help="write the scaling curve as a PNG")
  p.add_argument("--seed", type=seed, default=0)
  add_set(p, "change the task as `apricot train --set` does (e.g. algorithm.num_learning_epochs=2), "
             "to measure what a setting costs or saves; recorded in the JSON")
  add_matmul(p)
  add_device(p)
  p.set_defaults(run=run)
