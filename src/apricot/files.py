"""Writing files so that a crash or a full disk never leaves a half-written one behind."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def atomic_write(path: str | Path, write) -> None:
  """Call write(tmp_path), then rename over `path`: a crash leaves the old file intact."""
  path = Path(path)
  fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
  os.close(fd)
  try:
    write(tmp)
    with open(tmp, "rb+") as f:
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    Path(tmp).unlink(missing_ok=True)
    raise


def save_text(path: str | Path, text: str) -> None:
  atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def save_figure(fig, path: str | Path) -> None:
  """A matplotlib figure as a PNG."""
  atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
