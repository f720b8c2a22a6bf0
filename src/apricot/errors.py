"""Errors that mean bad input (a file, a size, a name), shown to users as one line."""

from __future__ import annotations


class ApricotError(ValueError):
  """Bad input: the message names the problem; the CLI prints it and exits with code 2."""


class Interrupted(KeyboardInterrupt):
  """A run stopped by SIGINT or SIGTERM. The CLI exits with 128 + the signal's number (130,
  143), so that a scheduler or an `&&` chain never takes an interrupted run for a finished one;
  `note` says where the run's checkpoint is."""

  def __init__(self, signum: int, note: str = ""):
    super().__init__(note)
    self.signum, self.note = int(signum), note

  @property
  def exit_code(self) -> int:
    return 128 + self.signum
