"""apricot: APriCoT in-hand tool manipulation on batched MuJoCo-Warp worlds."""

__version__ = "0.1.0"


def init_warp() -> None:
  """Initialise warp once. Without a CUDA driver (a CPU-only machine) warp's native layer
  prints a warning on stderr at init; that line is noise for `--device cpu` users and would
  break the one-line error contract of the CLI, so it is swallowed there (and only there)."""
  import ctypes.util
  import os

  import warp as wp

  wp.config.quiet = True
  wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
  if ctypes.util.find_library("cuda") is not None:
    wp.init()
    return
  saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
  try:
    os.dup2(devnull, 2)
    wp.init()
  finally:
    os.dup2(saved, 2)
    os.close(saved)
    os.close(devnull)
