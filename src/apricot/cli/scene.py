"""`apricot scene`: the whole scene (hand + every object mesh) as one MJCF."""

from __future__ import annotations

import numpy as np

from apricot.cli.args import input_file, output_path, refuse_inputs_as_outputs
from apricot.errors import ApricotError
from apricot.sim.bank import load_bank
from apricot.sim.scene import write_scene_xml


def run(args) -> None:
  refuse_inputs_as_outputs({"--out": args.out}, {"--bank": args.bank})
  if args.bank is None:
    write_scene_xml(args.out)
    print(f"wrote {args.out} (no keyframe: pass --bank FILE to start from a held grasp)")
    return
  bank = load_bank(args.bank)
  rows = np.flatnonzero(bank.shape_id == 0)  # the scene's object geom shows shape 0
  if len(rows) == 0:
    raise ApricotError(f"{args.bank} holds no state of shape 0 (the scene's default object)")
  r = int(rows[0])
  write_scene_xml(args.out, keyframe=(bank.qpos[r].astype(np.float64), bank.ctrl[r].astype(np.float64)))
  print(f"wrote {args.out} (keyframe 'grasp': bank state {r}, a held grasp of shape 0)")


def register(sub) -> None:
  p = sub.add_parser("scene", help="write the whole scene (hand + every object mesh) as one MJCF")
  p.add_argument("--out", type=output_path, required=True)
  p.add_argument("--bank", type=input_file("bank file"), default=None, help="start the keyframe from this bank's first held grasp of shape 0")
  p.set_defaults(run=run)
