"""`apricot states`: an initial-state bank of held grasps, or (`--from-checkpoint`) a chained
bank of a policy's successful final states."""

from __future__ import annotations

import numpy as np

from apricot.cli.args import add_device, input_file, output_path, positive_int, refuse_inputs_as_outputs, seed
from apricot.errors import ApricotError
from apricot.eval.rollout import chain_bank
from apricot.rl.checkpoint import load_checkpoint
from apricot.rl.run import obtain_bank, report_holding_reward
from apricot.sim.bank import BankConfig, format_report, generate_bank, save_bank
from apricot.sim.shapes import ALL_SHAPES, SHAPE_SETS
from apricot.tasks import get_task


GRASP_TASK = "primitive_a"
"""The task that starts from the grasp bank: its reward judges holding still at the grasps."""


def run(args) -> None:
  refuse_inputs_as_outputs({"--out": args.out}, {"--from-checkpoint": args.from_checkpoint, "--bank": args.bank})
  if args.from_checkpoint:
    return _chain_states(args)
  if args.task or args.bank:
    raise ApricotError("--task and --bank go with --from-checkpoint (a chained bank)")
  if args.shape_set not in SHAPE_SETS:
    raise ApricotError(f"unknown shape set {args.shape_set!r}; valid: {', '.join(SHAPE_SETS)}")
  print(f"apricot states: settling {args.num_envs} noisy grasps ({args.shape_set} shapes), "
        f"then {args.control_iters} control steps of holding ...", flush=True)
  report = generate_bank(BankConfig(num_envs=args.num_envs, device=args.device, seed=args.seed,
                                    shape_set=args.shape_set, control_iters=args.control_iters))
  print(format_report(report))
  if len(report.bank) == 0:
    raise ApricotError("no grasp held; nothing written")
  save_bank(args.out, report.bank)
  print(f"wrote {len(report.bank)} states to {args.out} in {report.seconds:.1f} s")
  report_holding_reward(get_task(GRASP_TASK), report.bank, args.device, args.seed)


def _chain_states(args) -> None:
  """`--from-checkpoint A.pt --task primitive_b`: A's successful final states start B."""
  if not args.task:
    raise ApricotError("--from-checkpoint needs --task (the primitive that starts from these states)")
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
    raise ApricotError(f"no episode of {source.name} succeeded; nothing written")
  save_bank(args.out, bank)
  print(f"wrote {len(bank)} states for {args.task} to {args.out}")
  report_holding_reward(get_task(args.task), bank, args.device, args.seed)


def register(sub) -> None:
  p = sub.add_parser("states", help="generate an initial-state bank (.npz) of held grasps")
  p.add_argument("--num-envs", type=positive_int, default=1024, help="worlds simulated (default 1024)")
  p.add_argument("--out", type=output_path, required=True, help="bank file to write (.npz)")
  p.add_argument("--seed", type=seed, default=0)
  p.add_argument("--shape-set", default="train", help="train or grid (default train)")
  p.add_argument("--control-iters", type=positive_int, default=50, help="hold duration in control steps")
  p.add_argument("--from-checkpoint", type=input_file("checkpoint"), default=None,
                 help="chain: roll out this policy (a teacher or a student) and keep the final states of its "
                      "successful episodes")
  p.add_argument("--task", default=None, help="with --from-checkpoint: the task these states start")
  p.add_argument("--bank", type=input_file("bank file"), default=None, help="with --from-checkpoint: the policy's own initial states")
  add_device(p)
  p.set_defaults(run=run)
