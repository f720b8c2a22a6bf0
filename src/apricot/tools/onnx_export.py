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

from apricot.errors import ApricotError
from apricot.files import atomic_write
from apricot.rl.checkpoint import load_checkpoint
from apricot.rl.student import load_student

OPSET = 18


def export_onnx(checkpoint: str | Path, out: str | Path) -> dict:
  """Write the student of `checkpoint` to `out` atomically; returns the checkpoint's dims."""
  import torch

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
