"""`apricot eval`: one policy or a chain A→B→C→D from the same worlds, judged by its own success
or the half-turn test; `--grid` the robustness grid over the grid shapes."""

from __future__ import annotations

from apricot.cli.args import (add_device, input_file, output_path, positive_float, positive_int, refuse_inputs_as_outputs,
                              seed)
from apricot.errors import ApricotError
from apricot.eval.chain import check_chain
from apricot.eval.halfturn import HalfTurnConfig
from apricot.eval.starts import eval_setup
from apricot.rl.policy import PolicyFile, load_policy
from apricot.rl.shipped import PRIMITIVES, shipped_chain, shipped_path, shipped_prefix
from apricot.sim.bank import load_bank, validate_bank
from apricot.sim.worlds import DEFAULT_NUM_ENVS, default_num_envs
from apricot.tasks import get_task, tasks
from apricot.tools.commands import chain_report, grid_report

NUM_ENVS_HELP = f"default {DEFAULT_NUM_ENVS['cuda']} on a GPU, {DEFAULT_NUM_ENVS['cpu']} on the CPU"
SHIPPED_CHAIN_ENVS = 256
"""Worlds of `apricot eval --chain` alone (a few minutes on a CPU)."""


SHIPPED = "shipped"
"""`--chain` given alone: the shipped students, primitive_a → … → primitive_d (policies/)."""


def policies_from_args(args, shipped_default: bool = False) -> list[PolicyFile]:
  """The --chain or --checkpoint policies; --chain alone (or, with shipped_default, neither
  given) the shipped students: the whole half turn for --chain, as many as ship otherwise."""
  if args.chain == SHIPPED:
    if args.checkpoint:
      raise ApricotError("give either --chain (alone: the shipped students) or --checkpoint X.pt")
    policies = shipped_chain("student")
    print(f"the shipped students: {' → '.join(p.task for p in policies)} (policies/)", flush=True)
    return policies
  if shipped_default and not args.chain and not args.checkpoint:
    policies = shipped_prefix("student")
    rest = PRIMITIVES[len(policies):]
    print(f"the shipped students: {' → '.join(p.task for p in policies)} (policies/)"
          + (f"; {', '.join(rest)} not shipped yet" if rest else ""), flush=True)
    return policies
  if bool(args.chain) == bool(args.checkpoint):
    raise ApricotError("give either --chain A.pt,B.pt,... (alone: the shipped students) or --checkpoint X.pt")
  paths = chain_paths(args)
  if any(not p for p in paths):
    raise ApricotError(f"--chain needs comma-separated checkpoint files, got {args.chain!r}")
  return [load_policy(p) for p in paths]


def chain_paths(args) -> list[str]:
  """The checkpoint files of --chain or --checkpoint, in order."""
  if args.chain == SHIPPED:
    return [str(shipped_path(t, "student")) for t in PRIMITIVES]
  if args.chain:
    return [s.strip() for s in args.chain.split(",")]
  return [str(args.checkpoint)] if args.checkpoint else []


def check_bank(path) -> None:
  """A --bank's contents checked before any world starts from it (any shape set: evaluation
  may start from the grid's shapes)."""
  if path is not None:
    validate_bank(load_bank(path), shape_set=None, where=str(path))


def check_half_turn(policies: list[PolicyFile]) -> None:
  """The half-turn test judges a whole half turn: a chain of several policies must start from
  the grasp and end with a task no other task continues from (primitive_a … primitive_d). One
  policy (a baseline, or a primitive on its own) is judged as it is."""
  names = [p.task for p in policies]
  if len(names) < 2:
    return
  first, last = get_task(names[0]), names[-1]
  continued = [t for t in tasks() if get_task(t).initial_states == last]
  if first.initial_states != "sim" or continued:
    missing = "from the grasp" if first.initial_states != "sim" else f"on to {', '.join(continued)}"
    raise ApricotError(f"the half-turn test (--metric chain) judges a whole half turn, but {' → '.join(names)} "
                       f"does not go {missing}; judge one primitive with --checkpoint X.pt --metric primitive")


def run(args) -> None:
  refuse_inputs_as_outputs({"--json": args.json, "--csv": args.csv, "--png": args.png},
                           {"--chain/--checkpoint": chain_paths(args), "--bank": args.bank})
  policies = policies_from_args(args)
  if args.chain == SHIPPED and args.num_envs is None and not args.grid:
    args.num_envs = SHIPPED_CHAIN_ENVS
  metric = args.metric or ("chain" if args.chain else "primitive")
  if metric == "primitive" and len(policies) > 1:
    raise ApricotError("a --chain is judged by the chain metric; --metric primitive is for one --checkpoint")
  check_chain(policies, args.bank is not None)  # the order first: it names the missing link
  if metric == "chain":
    check_half_turn(policies)
  check_bank(args.bank)
  if args.grid:
    return _grid(args, policies, metric)
  if args.csv or args.png:
    raise ApricotError("--csv and --png go with --grid")
  bank, source = eval_setup(args, policies)
  chain_report(policies, bank, source, args.device, args.seed, metric, args.yaw_tolerance, args.json,
               log=lambda s: print(s, flush=True))


def _grid(args, policies: list[PolicyFile], metric: str) -> None:
  if args.bank:
    raise ApricotError("--grid starts from generated grasps of the grid shapes; drop --bank")
  if args.csv is None or args.png is None:
    raise ApricotError("--grid needs --csv FILE and --png FILE")
  check_chain(policies, False)
  grid_report(policies, args.per_shape, args.num_envs or default_num_envs(args.device), args.device, args.seed, metric,
              args.yaw_tolerance, args.csv, args.png, args.json, log=lambda s: print(s, flush=True))


def add_start_args(p, num_envs_help: str) -> None:
  """The options `eval_setup` reads (initial states, seed) and the half-turn tolerance."""
  p.add_argument("--num-envs", type=positive_int, default=None, help=num_envs_help)
  p.add_argument("--shapes", default="train", help="shape set of the generated initial states: train or grid")
  p.add_argument("--bank", type=input_file("bank file"), default=None,
                 help="initial states of the first policy (.npz) instead of generated ones")
  p.add_argument("--yaw-tolerance", type=positive_float, default=HalfTurnConfig.yaw_tolerance_deg,
                 help="degrees around 180° that count as a half turn (default 15)")
  p.add_argument("--seed", type=seed, default=0)


def register(sub) -> None:
  p = sub.add_parser(
    "eval", help="evaluate a policy or a chain A→B→C→D (success, grid, baselines)",
    description="Run the primitives in sequence in the same worlds, each from the previous one's final states. "
                "A world that terminates or misses its primitive's contact-state fails the chain and is not "
                "simulated further. Chain success: the object yawed 180° ± tolerance from the chain's start, "
                "at most 15° tilted and 2 cm shifted from it, the initial grasp (T on one face, I/M/R on the other, all touching, clockwise T, I, M, R) at "
                "the last step, no termination on the way.")
  p.add_argument("--chain", nargs="?", const=SHIPPED, default=None,
                 help="comma-separated checkpoints run in sequence in the same worlds; alone: the shipped students "
                      f"A → B → C → D ({SHIPPED_CHAIN_ENVS} worlds unless --num-envs)")
  p.add_argument("--checkpoint", default=None, help="one policy checkpoint (a primitive or a baseline)")
  p.add_argument("--metric", choices=("primitive", "chain"), default=None,
                 help="primitive: the policy's own success; chain: the half-turn test (default for --chain)")
  add_start_args(p, f"worlds (with --grid: worlds per batch); {NUM_ENVS_HELP}")
  p.add_argument("--grid", action="store_true", help="robustness grid over the 30 grid shapes → CSV + PNG")
  p.add_argument("--per-shape", type=positive_int, default=1000, help="initial states per grid shape")
  p.add_argument("--csv", type=output_path, default=None, help="with --grid: the success table")
  p.add_argument("--png", type=output_path, default=None, help="with --grid: the heat map")
  p.add_argument("--json", type=output_path, default=None, help="write the full report as JSON")
  add_device(p)
  p.set_defaults(run=run)
