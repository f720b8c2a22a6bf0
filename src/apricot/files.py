"""Writing files so that a crash or a full disk never leaves a half-written one behind."""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from apricot.errors import ApricotError


class FileWriteError(ApricotError):
  """An output that cannot be written (full disk, no permission, not a regular file); the
  previous file, if any, is left as it was."""


def write_target(path: str | Path) -> Path:
  """Where a write to `path` lands: a symbolic link is followed to its target (the link is
  kept, its target rewritten); refuses anything at the path but a regular file."""
  path = Path(path)
  target = Path(os.path.realpath(path)) if path.is_symlink() else path
  if target.exists() and not target.is_file():
    raise FileWriteError(f"refusing to write {path}: it is {describe(target)}, not a regular file")
  return target


def describe(path: Path) -> str:
  """'a folder', 'a device' … for messages about what is at a path."""
  mode = path.stat().st_mode
  if stat.S_ISDIR(mode):
    return "a folder"
  if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
    return "a device"
  if stat.S_ISFIFO(mode):
    return "a pipe"
  if stat.S_ISSOCK(mode):
    return "a socket"
  return "a regular file" if stat.S_ISREG(mode) else "not a regular file"


def _umask() -> int:
  """The process's umask without changing it (os.umask would, for every thread)."""
  try:
    for line in Path("/proc/self/status").read_text().splitlines():
      if line.startswith("Umask:"):
        return int(line.split()[1], 8)
  except (OSError, ValueError):
    pass
  return 0o022


def atomic_write(path: str | Path, write) -> None:
  """Call write(tmp_path) on a temporary file in the target's folder, fsync it and rename it
  over the target: a crash or a failed write leaves the old file whole. A symbolic link is
  written through (its target replaced, the link kept), an existing file keeps its mode, a new
  one gets the umask's; anything but a regular file is refused. An OSError (a full disk, no
  permission) becomes one line: FileWriteError."""
  target = write_target(path)
  mode = (target.stat().st_mode & 0o7777) if target.exists() else (0o666 & ~_umask())
  try:
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
  except OSError as exc:
    raise FileWriteError(f"cannot write {path}: {exc.strerror or exc}") from None
  os.close(fd)
  try:
    write(tmp)
    with open(tmp, "rb+") as f:
      os.fchmod(f.fileno(), mode)
      os.fsync(f.fileno())
    os.replace(tmp, target)
    _fsync_folder(target.parent)
  except OSError as exc:
    Path(tmp).unlink(missing_ok=True)
    kept = "the previous file is unchanged" if target.exists() else "nothing was written"
    raise FileWriteError(f"cannot write {path}: {exc.strerror or exc} ({kept})") from None
  except BaseException as exc:
    full = isinstance(exc, Exception) and _out_of_space(target.parent)
    Path(tmp).unlink(missing_ok=True)
    if full:  # torch.save to a path reports a full disk as a RuntimeError of its stream writer
      raise FileWriteError(f"cannot write {path}: no space left on device ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0][:120] if str(exc) else ''})") from None
    raise


def _out_of_space(folder: Path) -> bool:
  try:
    st = os.statvfs(folder)
  except OSError:
    return False
  return st.f_bavail * st.f_frsize < (1 << 20)


def _fsync_folder(folder: Path) -> None:
  """The rename itself survives a power cut only once the folder is on disk."""
  try:
    fd = os.open(folder, os.O_RDONLY)
  except OSError:
    return
  try:
    os.fsync(fd)
  except OSError:
    pass
  finally:
    os.close(fd)


def save_text(path: str | Path, text: str) -> None:
  atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def save_figure(fig, path: str | Path) -> None:
  """A matplotlib figure as a PNG."""
  atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
