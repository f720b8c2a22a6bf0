"""SIGINT and SIGTERM during a training run: the first stops training where it is (raised as
Interrupted, a KeyboardInterrupt); every later one, and any that arrives while the final
checkpoint is written, only waits for the save to finish. The run then exits with 128 + the
signal's number, so that an interrupted run is never taken for a finished one."""

from __future__ import annotations

import contextlib
import signal
import threading

from apricot.errors import Interrupted

SIGNALS = (signal.SIGINT, signal.SIGTERM)
_received: list[int] = []
_holding = [False]


def _handler(signum, frame) -> None:
  first = not _received
  _received.append(signum)
  if first and not _holding[0]:
    raise Interrupted(signum)


def _main_thread() -> bool:
  return threading.current_thread() is threading.main_thread()


def install() -> None:
  """From now on the first SIGINT/SIGTERM raises Interrupted and later ones are held."""
  if _main_thread():
    _received.clear()
    for s in SIGNALS:
      signal.signal(s, _handler)


@contextlib.contextmanager
def catching():
  """install() for the duration of a run, the previous handlers put back after it."""
  if not _main_thread():
    yield
    return
  previous = {s: signal.getsignal(s) for s in SIGNALS}
  install()
  try:
    yield
  finally:
    for s, h in previous.items():
      signal.signal(s, h)


@contextlib.contextmanager
def held():
  """While the block runs (the final save), SIGINT/SIGTERM are recorded, not raised."""
  if not _main_thread():
    yield
    return
  previous = {s: signal.getsignal(s) for s in SIGNALS}
  _holding[0] = True
  for s in SIGNALS:
    signal.signal(s, _handler)
  try:
    yield
  finally:
    _holding[0] = False
    for s, h in previous.items():
      signal.signal(s, h)


def received() -> int | None:
  """The first signal since install(), if any."""
  return _received[0] if _received else None


def signal_of(exc: BaseException) -> int:
  """The signal behind a KeyboardInterrupt (a plain one is Ctrl-C's SIGINT)."""
  return exc.signum if isinstance(exc, Interrupted) else int(signal.SIGINT)


def name(signum: int) -> str:
  try:
    return signal.Signals(signum).name
  except ValueError:
    return f"signal {signum}"
