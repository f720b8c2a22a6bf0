"""`apricot play`: record chosen worlds of a rollout (one policy or a chain) to a USD stage."""

from __future__ import annotations

from apricot.cli.args import add_device, input_file, output_path, positive_int, refuse_inputs_as_outputs, seed
from apricot.cli.evaluate import chain_paths, check_bank, policies_from_args
from apricot.errors import ApricotError
from apricot.eval.starts import eval_setup
from apricot.sim.shapes import ALL_SHAPES
from apricot.tools.usd import USD_SUFFIXES, play


def parse_worlds(text: str) -> list[int]:
  try:
    worlds = [int(t) for t in text.split(",")]
  except ValueError:
    raise ApricotError(f"--worlds needs comma-separated world indices, got {text!r}") from None
  if any(w < 0 for w in worlds) or len(set(worlds)) != len(worlds):
    raise ApricotError(f"--worlds needs distinct non-negative indices, got {text!r}")
  return worlds


def run(args) -> None:
  refuse_inputs_as_outputs({"--usd": args.usd}, {"--chain/--checkpoint": chain_paths(args), "--bank": args.bank})
  if args.usd.suffix not in USD_SUFFIXES:
    raise ApricotError(f"--usd must end in {', '.join(USD_SUFFIXES)}, got {args.usd.name}")
  worlds = parse_worlds(args.worlds)
  policies = policies_from_args(args)
  check_bank(args.bank)
  if args.num_envs is None:
    args.num_envs = max(worlds) + 1
  if max(worlds) >= args.num_envs:
    raise ApricotError(f"--worlds {args.worlds} needs at least {max(worlds) + 1} worlds, --num-envs is {args.num_envs}")
  bank, source = eval_setup(args, policies)
  if max(worlds) >= len(bank):
    raise ApricotError(f"only {len(bank)} initial states are available; --worlds must be below {len(bank)}")
  print(f"apricot play: {' → '.join(p.task for p in policies)} in {len(bank)} worlds, recording {worlds} ...",
        flush=True)
  rec, run = play(policies, bank, worlds, args.usd, args.device, args.seed, args.steps, source)
  steps = len(rec.frames) - 1
  for w in worlds:
    done = [p.task for i, p in enumerate(policies) if run.started[i, w] and run.success[i, w]]
    print(f"world {w} ({ALL_SHAPES[bank.shape_id[w]].name}): {len(done)}/{len(policies)} primitives succeeded"
          + (f" ({', '.join(done)})" if done else ""))
  if args.steps is not None and steps >= args.steps:
    print(f"recording stopped after --steps {args.steps}")
  print(f"wrote {args.usd}: {len(worlds)} worlds, {steps + 1} frames at {1.0 / rec.dt:g} fps")


def register(sub) -> None:
  p = sub.add_parser("play", help="record a rollout (one policy or a chain) of chosen worlds to USD")
  p.add_argument("--checkpoint", default=None, help="one policy checkpoint")
  p.add_argument("--chain", default=None, help="comma-separated checkpoints played in sequence")
  p.add_argument("--usd", type=output_path, required=True, help="the stage to write (.usd, .usda or .usdc)")
  p.add_argument("--worlds", default="0", help="comma-separated world indices to record (default 0)")
  p.add_argument("--steps", type=positive_int, default=None, help="record at most this many control steps")
  p.add_argument("--num-envs", type=positive_int, default=None, help="worlds simulated (default: largest index + 1)")
  p.add_argument("--shapes", default="train", help="shape set of the generated initial states: train or grid")
  p.add_argument("--bank", type=input_file("bank file"), default=None, help="initial states of the first policy (.npz)")
  p.add_argument("--seed", type=seed, default=0)
  add_device(p)
  p.set_defaults(run=run)
