"""Float32 matmul precision of the learner on a GPU: TF32 tensor cores (the default) or full
FP32. PPO's and the student's updates are mostly matmuls over large mini-batches, so this
setting decides much of their time on the GPU; the CPU is left as it is."""

from __future__ import annotations

import torch

from apricot.errors import ApricotError

MATMUL = ("tf32", "fp32")
"""Choices of --matmul: tf32 = torch's 'high' float32 matmul precision, fp32 = 'highest'."""


def set_matmul(precision: str, device: str) -> None:
  """Apply --matmul for a run on `device` (process-wide, as torch's setting is)."""

  if precision not in MATMUL:
    raise ApricotError(f"--matmul must be one of {', '.join(MATMUL)}, got {precision!r}")
  if str(device).startswith("cuda"):
    torch.set_float32_matmul_precision("high" if precision == "tf32" else "highest")
