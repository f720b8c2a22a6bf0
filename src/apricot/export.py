"""`apricot export`: a student checkpoint as ONNX, for running the policy outside Python.

The graph is the whole student: the flat H-frame history (H × 42 floats, oldest frame first)
in, the 13 deterministic actions out, with the teacher's frozen normaliser folded in, so a
robot-side runtime needs nothing but the file. The teacher is not exported: it reads
privileged state no real hand has.
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from pathlib import Path

OPSET = 18


def export_onnx(checkpoint: str | Path, out: str | Path) -> dict:
  """Write the student of `checkpoint` to `out` atomically; returns the checkpoint's dims."""
  import torch

  from apricot.bank import atomic_write
  from apricot.errors import ApricotError
  from apricot.student import load_student
  from apricot.train import load_checkpoint

  ckpt = load_checkpoint(checkpoint)
  if ckpt.get("stage") == "teacher":
    raise ApricotError(f"{checkpoint} is a teacher checkpoint; export needs a student one "
                       f"(distil it with `apricot train --stage student --teacher {checkpoint}`)")
  try:
    policy = load_student(ckpt)
  except ApricotError:
    raise
  except (KeyError, TypeError, ValueError, RuntimeError) as exc:
    raise ApricotError(f"{checkpoint} is not a complete student checkpoint ({type(exc).__name__}: {exc})") from None
  dims = ckpt["dims"]
  example = torch.zeros(2, dims["history"] * dims["frame"])

  def write(tmp):
    with _quiet_exporter():
      torch.onnx.export(policy, (example,), tmp, input_names=["history"], output_names=["actions"],
                        opset_version=OPSET, dynamo=True, external_data=False,
                        dynamic_shapes={"history": {0: torch.export.Dim("batch")}}, verbose=False)

  atomic_write(out, write)
  return dims


@contextlib.contextmanager
def _quiet_exporter():
  """torch's exporter warns about optional packages (torchvision) and its own deprecations;
  none of it concerns this graph."""
  log = logging.getLogger("torch.onnx")
  level = log.level
  log.setLevel(logging.ERROR)
  try:
    with warnings.catch_warnings():
      warnings.simplefilter("ignore", FutureWarning)
      yield
  finally:
    log.setLevel(level)


def _cmd_export(args) -> None:
  dims = export_onnx(args.checkpoint, args.onnx)
  print(f"wrote {args.onnx}: history ({dims['history']} × {dims['frame']} floats) → {dims['actions']} actions")


def register(subparsers) -> None:
  from apricot.cli import output_path

  p = subparsers.add_parser("export", help="write a student checkpoint as ONNX (history in, actions out)")
  p.add_argument("--checkpoint", required=True, help="a student checkpoint (apricot train --stage student)")
  p.add_argument("--onnx", type=output_path, required=True, help="the .onnx file to write")
  p.set_defaults(run=_cmd_export)
