"""Errors that mean bad input (a file, a size, a name), shown to users as one line."""

from __future__ import annotations


class ApricotError(ValueError):
  """Bad input: the message names the problem; the CLI prints it and exits with code 2."""
