"""Argument types and shared options of the command line. A bad value raises ApricotError, the
one error type that means bad input: one line on stderr, exit code 2."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from apricot.errors import ApricotError
from apricot.files import describe
from apricot.rl.precision import MATMUL

MAX_SEED = 2**31 - 1
"""Seeds are drawn into int32 places (Warp's RNG, numpy's legacy seeding, seed + rank)."""


class Parser(argparse.ArgumentParser):
  def error(self, message):  # one line instead of usage + error
    raise ApricotError(message)


def positive_int(text: str) -> int:
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
  if value <= 0:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
  return value


def non_negative_int(text: str) -> int:
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
  if value < 0:
    raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {value}")
  return value


def positive_float(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
  if not value > 0 or value == float("inf"):
    raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
  return value


def share(text: str) -> float:
  """A share: a number in (0, 1]."""
  try:
    value = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a share in (0, 1], got {text!r}") from None
  if not 0.0 < value <= 1.0:
    raise argparse.ArgumentTypeError(f"expected a share in (0, 1], got {text}")
  return value


def seed(text: str) -> int:
  """A seed in [0, 2**31 - 1]."""
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a seed (an integer in 0..{MAX_SEED}), got {text!r}") from None
  if not 0 <= value <= MAX_SEED:
    raise argparse.ArgumentTypeError(f"expected a seed in 0..{MAX_SEED}, got {value}")
  return value


def output_path(text: str) -> Path:
  """A file path whose folder exists and is writable, and where nothing but a regular file is
  (a symbolic link counts as its target): checked before any work starts."""
  path = Path(text)
  target = Path(os.path.realpath(path)) if path.is_symlink() else path
  folder = target.parent if str(target.parent) else Path(".")
  if not folder.is_dir():
    raise argparse.ArgumentTypeError(f"output folder does not exist: {folder}")
  if target.is_dir():
    raise argparse.ArgumentTypeError(f"output path is a folder: {path}")
  if target.exists() and not target.is_file():
    raise argparse.ArgumentTypeError(f"output path {path} is {describe(target)}, not a regular file")
  if not os.access(folder, os.W_OK):
    raise argparse.ArgumentTypeError(f"output folder is not writable: {folder}")
  return path


def input_file(what: str):
  """An argument type for an existing regular file ('bank file', 'checkpoint'): a missing one,
  a folder or a device is refused with one line naming `what`."""

  def check(text: str) -> str:
    path = Path(text)
    if not path.exists():
      raise argparse.ArgumentTypeError(f"{what} not found: {path}")
    if not path.is_file():
      raise argparse.ArgumentTypeError(f"{what} {path} is {describe(path)}, not a regular file")
    return text  # as given: run configs store it as text

  check.__name__ = what.replace(" ", "_")
  return check


def same_file(a: str | Path, b: str | Path) -> bool:
  """Do two paths name one file (links followed, hard links included)?"""
  a, b = Path(a), Path(b)
  if os.path.realpath(a) == os.path.realpath(b):
    return True
  try:
    return a.exists() and b.exists() and os.path.samefile(a, b)
  except OSError:
    return False


def refuse_inputs_as_outputs(outputs: dict[str, object], inputs: dict[str, object]) -> None:
  """No output may be an input, nor two outputs one file: `outputs` and `inputs` map an option
  ('--onnx') to a path, a list of paths or None. Called before any work starts."""

  def flat(named):
    for option, value in named.items():
      for v in (value if isinstance(value, (list, tuple)) else [value]):
        if v is not None and str(v):
          yield option, Path(v)

  outs, ins = list(flat(outputs)), list(flat(inputs))
  for i, (option, out) in enumerate(outs):
    for in_option, path in ins:
      if same_file(out, path):
        raise ApricotError(f"{option} {out} is the input {in_option} {path}: choose another output path")
      if path.is_dir() and out.name.startswith("events.out.tfevents") and same_file(out.parent, path):
        raise ApricotError(f"{option} {out} is an event file of the input run folder {path}")
    for other_option, other in outs[i + 1:]:
      if same_file(out, other):
        raise ApricotError(f"{option} and {other_option} are the same file {out}: give each its own path")


def png_path(text: str) -> Path:
  path = output_path(text)
  if path.suffix.lower() != ".png":
    raise argparse.ArgumentTypeError(f"expected a path ending in .png, got {text!r}")
  return path


def add_device(p: argparse.ArgumentParser) -> None:
  p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when a GPU is present, else cpu)")


def add_matmul(p: argparse.ArgumentParser) -> None:
  p.add_argument("--matmul", choices=MATMUL, default="tf32",
                 help="float32 matmul precision of the learner on a GPU: tf32 tensor cores (default) or full fp32; "
                      "no effect on the CPU")


def add_set(p: argparse.ArgumentParser, help: str) -> None:
  p.add_argument("--set", action="append", metavar="KEY=VALUE", help=help)
