"""A run folder belongs to one run: a fresh run refuses a folder that holds another run's
checkpoints or logs (unless told to overwrite it), and a lock file held for the whole run makes
a second run into the same folder fail at start. The lock is an flock on `apricot.lock`, which
the kernel drops when the process dies, so a lock left by a killed run is taken over (with a
note) rather than blocking the folder for good."""

from __future__ import annotations

import dataclasses
import fcntl
import os
import socket
from pathlib import Path

from apricot.errors import ApricotError
from apricot.files import describe

LOCK_NAME = "apricot.lock"
RUN_FILES = ("model_*.pt", "events.out.tfevents.*")
"""What a run leaves in its folder: checkpoints and tensorboard event files."""


class RunFolderError(ApricotError):
  """A run folder that cannot be used: not creatable, occupied by another run, locked."""


def run_files(folder: Path) -> list[Path]:
  """The checkpoints and event files of a run in `folder` (none for a fresh folder)."""
  if not folder.is_dir():
    return []
  return sorted(p for pattern in RUN_FILES for p in folder.glob(pattern))


@dataclasses.dataclass
class RunFolder:
  """A claimed run folder: `release()` (or leaving the `with` block) drops the lock."""

  path: Path
  lock_fd: int | None
  created: bool = False
  """The folder did not exist before this run: released empty (a run that failed before
  writing anything), it is removed again."""

  def release(self) -> None:
    if self.lock_fd is None:
      return
    try:
      (self.path / LOCK_NAME).unlink(missing_ok=True)  # unlinked while still held: no one can lock the old file
    finally:
      os.close(self.lock_fd)
      self.lock_fd = None
    if self.created:
      try:
        self.path.rmdir()  # only succeeds when empty
      except OSError:
        pass

  def __enter__(self) -> "RunFolder":
    return self

  def __exit__(self, *exc) -> None:
    self.release()


def create_folder(path: Path, option: str = "--log-dir") -> Path:
  """The folder, created with its parents; one line when that is impossible."""
  if path.exists() and not path.is_dir():
    raise RunFolderError(f"{option} {path} is {describe(path)}, not a folder")
  try:
    path.mkdir(parents=True, exist_ok=True)
  except OSError as exc:
    raise RunFolderError(f"{option} {path} cannot be created: {exc.strerror or exc}") from None
  if not os.access(path, os.W_OK | os.X_OK):
    raise RunFolderError(f"{option} {path} is not writable")
  return path


def claim_run_folder(path: str | Path, overwrite: bool = False, inputs: dict[str, object] | None = None,
                     log=print, option: str = "--log-dir") -> RunFolder:
  """Create and lock the folder of a new run, before any simulation starts. A folder holding
  another run's checkpoints or event files is refused unless `overwrite`, which deletes them
  (never one of `inputs`, e.g. the checkpoint being resumed: that is refused)."""
  created = not Path(path).exists()
  path = create_folder(Path(path), option)
  folder = RunFolder(path, _lock(path, log, option), created)
  try:
    existing = run_files(path)
    if existing and not overwrite:
      raise RunFolderError(f"{option} {path} already holds a run ({len(existing)} checkpoint/event files, e.g. "
                           f"{existing[0].name}): continue it with --resume {path}/model_final.pt --log-dir NEW_DIR, "
                           f"or train into a fresh folder (or pass --overwrite to replace it)")
    if existing:
      for option_name, value in (inputs or {}).items():
        for v in value if isinstance(value, (list, tuple)) else [value]:
          if v is not None and any(_same(v, f) for f in existing):
            raise RunFolderError(f"{option_name} {v} is a file of the run in {path}, which --overwrite would delete: "
                                 "resume into a fresh folder")
      for f in existing:
        f.unlink()
      log(f"--overwrite: removed the previous run's {len(existing)} checkpoint/event files from {path}")
  except BaseException:
    folder.release()
    raise
  return folder


def _same(a, b) -> bool:
  try:
    return os.path.samefile(a, b)
  except OSError:
    return os.path.realpath(a) == os.path.realpath(b)


def _lock(folder: Path, log, option: str) -> int:
  """An exclusive flock on folder/apricot.lock holding this process's id and host."""
  lock = folder / LOCK_NAME
  while True:
    try:
      fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
      raise RunFolderError(f"{option} {folder}: cannot create its lock file: {exc.strerror or exc}") from None
    try:
      fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      holder = _read(fd)
      os.close(fd)
      raise RunFolderError(f"{option} {folder} is in use by another run ({holder or 'unknown process'}); "
                           "wait for it to end or train into another folder") from None
    except OSError as exc:
      os.close(fd)
      raise RunFolderError(f"{option} {folder}: cannot lock {lock}: {exc.strerror or exc}") from None
    try:
      same = os.fstat(fd).st_ino == os.stat(lock).st_ino
    except FileNotFoundError:
      same = False
    if same:
      break
    os.close(fd)  # the holder released (unlinked) it between our open and flock: try the new file
  previous = _read(fd)
  if previous:
    log(f"note: taking over the stale lock of {folder} ({previous}, no longer running)")
  os.ftruncate(fd, 0)
  os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
  return fd


def _read(fd: int) -> str:
  try:
    return os.pread(fd, 200, 0).decode(errors="replace").strip()
  except OSError:
    return ""
