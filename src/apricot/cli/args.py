"""Argument types and shared options of the command line. A bad value raises ApricotError, the
one error type that means bad input: one line on stderr, exit code 2."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from apricot.errors import ApricotError
from apricot.rl.precision import MATMUL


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


def output_path(text: str) -> Path:
  """A file path whose folder exists and is writable (checked before any work starts)."""
  path = Path(text)
  folder = path.parent if str(path.parent) else Path(".")
  if not folder.is_dir():
    raise argparse.ArgumentTypeError(f"output folder does not exist: {folder}")
  if path.is_dir():
    raise argparse.ArgumentTypeError(f"output path is a folder: {path}")
  if not os.access(folder, os.W_OK):
    raise argparse.ArgumentTypeError(f"output folder is not writable: {folder}")
  return path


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
