"""`apricot crossing-starts`: a training bank with start states part-way through the crossing."""

from __future__ import annotations

import numpy as np

from apricot.cli.args import add_device, input_file, output_path, positive_int, refuse_inputs_as_outputs, seed
from apricot.errors import ApricotError
from apricot.rl.checkpoint import env_config_of, load_checkpoint
from apricot.sim.bank import load_bank, save_bank
from apricot.sim.scene import compile_scene
from apricot.tools.crossing import FINGER_INDEX, crossing_starts, format_crossing, policy_states, with_crossing_starts


def run(args) -> None:
  refuse_inputs_as_outputs({"--out": args.out}, {"--bank": args.bank, "--from-checkpoint": args.from_checkpoint})
  _, mjm = compile_scene()
  bank = load_bank(args.bank, mjm.nq, mjm.nv, mjm.nu)
  if (bank.stage != 0).any():
    raise ApricotError(f"{args.bank} already holds crossing starts; start from a bank of grasps")
  if args.min_across is not None and not -1.0 <= args.min_across < 1.0:
    raise ApricotError(f"--min-across {args.min_across:g}: must be in [-1, 1)")
  source = bank
  if args.from_checkpoint:
    crossing = env_config_of(load_checkpoint(args.from_checkpoint)).crossing_finger
    if crossing != FINGER_INDEX[args.finger]:
      raise ApricotError(f"{args.from_checkpoint} crosses finger {crossing}, not {args.finger}")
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
    raise ApricotError("no crossing state held after settling; nothing written")
  out = with_crossing_starts(bank, report.states)
  save_bank(args.out, out)
  print(f"wrote {len(out)} states to {args.out}: the {len(bank)} of {args.bank}, then {len(report.states)} "
        "crossing starts")


def register(sub) -> None:
  p = sub.add_parser("crossing-starts", help="add start states part-way through a crossing to a bank (for training)")
  p.add_argument("--bank", type=input_file("bank file"), required=True, help="initial-state bank of grasps (.npz)")
  p.add_argument("--out", type=output_path, required=True, help="bank file to write: the input's states plus the new")
  p.add_argument("--finger", default="R", choices=("T", "I", "M", "R"), help="the crossing finger (default R)")
  p.add_argument("--states", type=positive_int, default=500,
                 help="bank states gridded; each gives up to one state over the top and one down the far side "
                      "(default 500)")
  p.add_argument("--points", type=positive_int, default=10, help="grid values per joint (default 10)")
  p.add_argument("--settle-steps", type=positive_int, default=10, help="control steps under constant targets")
  p.add_argument("--from-checkpoint", type=input_file("checkpoint"), default=None,
                 help="pose from where this teacher has the hand after --policy-steps steps from the bank's grasps "
                      "(--states worlds) instead of from the grasps")
  p.add_argument("--policy-steps", type=positive_int, default=30, help="with --from-checkpoint (default 30)")
  p.add_argument("--workers", type=positive_int, default=1, help="processes for the grids (default 1)")
  p.add_argument("--min-across", type=float, default=None,
                 help="over the top, only poses with the tip at least this far across: -1 the near rim, 0 the "
                      "mid-plane, 1 the far rim (default: any)")
  p.add_argument("--seed", type=seed, default=0)
  add_device(p)
  p.set_defaults(run=run)
