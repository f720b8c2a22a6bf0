"""`apricot grasp-search`: re-derive the initial grasp by a batched cross-entropy search."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from apricot.cli.args import add_device, input_file, output_path, positive_int, refuse_inputs_as_outputs, seed
from apricot.files import atomic_write
from apricot.sim.grasp import load_grasp, search


def _non_negative_float(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    value = -1.0
  if not value >= 0.0:
    raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}")
  return value


def run(args) -> None:
  refuse_inputs_as_outputs({"--out": args.out}, {"--init": args.init})
  init = load_grasp(args.init) if args.init else None
  start = time.time()
  grasp = search(iterations=args.iterations, population=args.population, device=args.device,
                 seed=args.seed, init=init, angle_weight=args.angle_weight, log=lambda s: print(s, flush=True))
  atomic_write(args.out, lambda tmp: Path(tmp).write_text(json.dumps(grasp.to_json(), indent=1)))
  print(f"wrote {args.out} in {time.time() - start:.0f} s")


def register(sub) -> None:
  p = sub.add_parser("grasp-search", help="re-derive the initial grasp by a batched CEM search")
  p.add_argument("--out", type=output_path, required=True, help="grasp file to write (.json)")
  p.add_argument("--init", type=input_file("grasp file"), default=None, help="start the search from this grasp file")
  p.add_argument("--iterations", type=positive_int, default=8)
  p.add_argument("--population", type=positive_int, default=24)
  p.add_argument("--seed", type=seed, default=0)
  p.add_argument("--angle-weight", type=_non_negative_float, default=0.5,
                 help="score charged per radian of the holding fingers' mean summed pointing angle (default 0.5)")
  add_device(p)
  p.set_defaults(run=run)
