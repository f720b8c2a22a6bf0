"""Initial worlds for evaluation: held grasps generated per shape, or rows of a bank file."""

from __future__ import annotations

import math

import numpy as np

from apricot.errors import ApricotError
from apricot.eval.chain import check_chain
from apricot.rl.policy import PolicyFile
from apricot.sim.bank import Bank, BankConfig, concat_banks, generate_bank, load_bank
from apricot.sim.shapes import ALL_SHAPES, SHAPE_SETS, shape_ids
from apricot.sim.worlds import default_num_envs


def interleave(bank: Bank, ids: np.ndarray, per_shape: int) -> Bank:
  """Up to per_shape rows of each shape, ordered round-robin over the shapes."""
  rows = [np.flatnonzero(bank.shape_id == s)[:per_shape] for s in ids]
  order = [r[j] for j in range(per_shape) for r in rows if j < len(r)]
  return bank.select(np.array(order, dtype=np.int64))


def grasp_states(shape_set: str, per_shape: int, device, seed: int, batch: int, log=None) -> Bank:
  """per_shape held grasps of every shape of the set (docs/design.md §7's bank), generated in rounds of
  at most `batch` worlds until each shape has enough or the rounds run out; round-robin order."""
  ids = shape_ids(shape_set)
  found: list[Bank] = []
  have = np.zeros(len(ids), dtype=np.int64)
  rounds = 3 + math.ceil(1.5 * per_shape * len(ids) / max(batch, len(ids)))
  for r in range(rounds):
    need = int((per_shape - have).max())
    if need <= 0:
      break
    tries = max(1, min(math.ceil(1.25 * need) + 1, max(batch, len(ids)) // len(ids)))
    report = generate_bank(BankConfig(num_envs=tries * len(ids), device=device, seed=seed + 7919 * r,
                                      shape_set=shape_set))
    found.append(report.bank)
    have += report.kept
  if not found or sum(len(b) for b in found) == 0:
    raise ApricotError(f"no grasp of the {shape_set} shapes held; nothing to evaluate")
  merged = concat_banks(found, source="sim")
  short = [ALL_SHAPES[s].name for s, h in zip(ids, have) if h < per_shape]
  if short and log:
    log(f"note: fewer than {per_shape} held grasps for {', '.join(short)}; those shapes get fewer trials")
  return interleave(merged, ids, per_shape)


def bank_worlds(path: str, num_envs: int, seed: int, log=None) -> Bank:
  bank = load_bank(path)
  if bank.stage.any():
    raise ApricotError(f"{path} holds start states part-way through a crossing (apricot crossing-starts), which are "
                       "for training; evaluate on a bank of grasps")
  rows = np.random.default_rng(seed).permutation(len(bank))[:num_envs]
  if len(rows) < num_envs and log:
    log(f"note: {path} holds {len(bank)} states: evaluating {len(rows)} worlds")
  return bank.select(rows)


def eval_setup(args, policies: list[PolicyFile]) -> tuple[Bank, str]:
  """The chain's initial worlds, after every input has been checked."""
  if args.shapes not in SHAPE_SETS:
    raise ApricotError(f"unknown shape set {args.shapes!r}; valid: {', '.join(SHAPE_SETS)}")
  check_chain(policies, args.bank is not None)
  if args.num_envs is None:
    args.num_envs = default_num_envs(args.device)
  log = lambda s: print(s, flush=True)  # noqa: E731
  if args.bank:
    return bank_worlds(args.bank, args.num_envs, args.seed, log), "bank"
  ids = shape_ids(args.shapes)
  log(f"apricot eval: generating held grasps of the {args.shapes} shapes ...")
  bank = grasp_states(args.shapes, math.ceil(args.num_envs / len(ids)), args.device, args.seed, args.num_envs, log)
  return bank.select(np.arange(min(args.num_envs, len(bank)))), args.shapes
