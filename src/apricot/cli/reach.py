"""`apricot reach`: where a crossing finger's tip can go from a bank's grasps."""

from __future__ import annotations

import numpy as np

from apricot.cli.args import input_file, positive_int, seed
from apricot.sim.bank import load_bank
from apricot.sim.scene import compile_scene
from apricot.tools.reach import finger_reach, format_reach


def run(args) -> None:
  _, mjm = compile_scene()
  bank = load_bank(args.bank, mjm.nq, mjm.nv, mjm.nu)
  rows = np.random.default_rng(args.seed).choice(len(bank.qpos), min(args.states, len(bank.qpos)), replace=False)
  print(format_reach(finger_reach(bank, sorted(int(r) for r in rows), args.finger, args.points), args.finger,
                     args.points))


def register(sub) -> None:
  p = sub.add_parser("reach", help="where a crossing finger's tip can go from a bank's grasps (kinematic check, CPU)")
  p.add_argument("--bank", type=input_file("bank file"), required=True, help="initial-state bank (.npz)")
  p.add_argument("--finger", default="R", choices=("T", "I", "M", "R"), help="the crossing finger (default R)")
  p.add_argument("--states", type=positive_int, default=3, help="bank states drawn at random (default 3)")
  p.add_argument("--points", type=positive_int, default=10, help="grid values per joint (default 10: 10^4 poses)")
  p.add_argument("--seed", type=seed, default=0)
  p.set_defaults(run=run)
