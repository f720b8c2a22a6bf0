"""`apricot states`: an initial-state bank of held grasps, or (`--from-checkpoint`) a chained
bank of a policy's successful final states."""

from __future__ import annotations

from apricot.cli.args import add_device, input_file, output_path, positive_int, refuse_inputs_as_outputs, seed
from apricot.errors import ApricotError
from apricot.sim.shapes import SHAPE_SETS
from apricot.tools.commands import chained_bank, grasp_bank


def run(args) -> None:
  refuse_inputs_as_outputs({"--out": args.out}, {"--from-checkpoint": args.from_checkpoint, "--bank": args.bank})
  if args.from_checkpoint:
    return _chain_states(args)
  if args.task or args.bank:
    raise ApricotError("--task and --bank go with --from-checkpoint (a chained bank)")
  if args.shape_set not in SHAPE_SETS:
    raise ApricotError(f"unknown shape set {args.shape_set!r}; valid: {', '.join(SHAPE_SETS)}")
  grasp_bank(args.out, args.num_envs, args.device, args.seed, args.shape_set, args.control_iters,
             log=lambda s: print(s, flush=True))


def _chain_states(args) -> None:
  """`--from-checkpoint A.pt --task primitive_b`: A's successful final states start B."""
  if not args.task:
    raise ApricotError("--from-checkpoint needs --task (the primitive that starts from these states)")
  chained_bank(args.from_checkpoint, args.task, args.bank, args.out, args.num_envs, args.device, args.seed,
               log=lambda s: print(s, flush=True))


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
