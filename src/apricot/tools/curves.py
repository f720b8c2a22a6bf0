"""`apricot curves`: a training run's logged scalars against iterations, as CSV and a figure.

Reads the tensorboard event files that `apricot train` writes (rsl-rl's logger) from one or
more run folders, e.g. a run and the runs that resumed it, and merges them by iteration; where
two files log the same iteration the later file (by write time) wins, as a resumed run
repeats nothing but its first iteration.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from apricot.errors import ApricotError

PANELS = (
  ("latent MSE of the distillation (per latent dimension)", ("Loss/latent_mse", "Loss/latent_mse_fit")),
  ("action MSE of the distillation (student against teacher)", ("Loss/action_mse", "Loss/action_mse_fit")),
  ("success from the same starts (student and teacher)", ("Eval/student_success", "Eval/teacher_success")),
  ("success and crossing stage", ("Episode/success_rate", "Episode/mean_stage", "Episode/stage_now")),
  ("termination causes (share of ended episodes)",
   ("Termination/dropped", "Termination/finger_angle", "Termination/roll")),
  ("reward terms (mean per step)",
   ("Reward/det", "Reward/X", "Reward/att", "Reward/dir", "Reward/rot", "Reward/pos", "Reward/yaw", "Reward/term")),
  ("episode length", ("Train/mean_episode_length",)),
)
"""What the figure can show: a panel appears where the run logged one of its tags (the first three
only in a student's run); every logged scalar goes to the CSV."""


def event_files(folders: list[Path]) -> list[Path]:
  """The event files of the folders (searched recursively), oldest first by modification time."""
  found = []
  for folder in folders:
    if not folder.exists():
      raise ApricotError(f"run folder not found: {folder}")
    files = [folder] if folder.is_file() else sorted(folder.rglob("events.out.tfevents.*"))
    if not files:
      raise ApricotError(f"no tensorboard event files in {folder} (is it an `apricot train --log-dir`?)")
    found.extend(files)
  return sorted(set(found), key=lambda p: p.stat().st_mtime)


def read_scalars(files: list[Path]) -> dict[str, dict[int, float]]:
  """{tag: {iteration: value}} over the files; later files overwrite earlier ones per iteration."""
  from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

  out: dict[str, dict[int, float]] = {}
  for path in files:
    acc = EventAccumulator(str(path), size_guidance={"scalars": 0})
    try:
      acc.Reload()
    except Exception as exc:  # tensorboard raises several types for truncated/corrupt files
      raise ApricotError(f"cannot read event file {path}: {exc}") from exc
    for tag in acc.Tags().get("scalars", []):
      if tag.endswith("/time"):  # rsl-rl's copies indexed by seconds, not iterations
        continue
      series = out.setdefault(tag, {})
      for event in acc.Scalars(tag):
        series[int(event.step)] = float(event.value)
  if not out:
    raise ApricotError(f"no scalars logged in {', '.join(map(str, files))}")
  return out


def to_csv(scalars: dict[str, dict[int, float]]) -> str:
  """One row per iteration, one column per tag (empty where a tag was not logged)."""
  tags = sorted(scalars)
  steps = sorted({s for t in tags for s in scalars[t]})
  buf = io.StringIO()
  writer = csv.writer(buf, lineterminator="\n")
  writer.writerow(["iteration", *tags])
  for s in steps:
    writer.writerow([s, *(_fmt(scalars[t].get(s)) for t in tags)])
  return buf.getvalue()


def _fmt(v: float | None) -> str:
  return "" if v is None or math.isnan(v) else f"{v:.6g}"


def figure(scalars: dict[str, dict[int, float]], title: str):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  panels = [(name, tags) for name, tags in PANELS if any(t in scalars for t in tags)] or list(PANELS)
  fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.6 * len(panels)), sharex=True, squeeze=False)
  axes = axes[:, 0]
  for ax, (name, tags) in zip(axes, panels):
    for tag in tags:
      if tag in scalars:
        steps = sorted(scalars[tag])
        sparse = len(steps) < 0.5 * (steps[-1] - steps[0] + 1)  # e.g. evaluations every N iterations
        ax.plot(steps, [scalars[tag][s] for s in steps], label=tag.split("/", 1)[1], lw=1.2,
                marker="o" if sparse else None, ms=3)
    ax.set_title(name, fontsize=10)
    ax.grid(alpha=0.3)
    if ax.lines:
      ax.legend(fontsize=7, ncol=4, loc="best")
  axes[-1].set_xlabel("iteration")
  fig.suptitle(title, fontsize=11)
  fig.tight_layout(rect=(0, 0, 1, 1 - 0.3 / fig.get_figheight()))  # room for the title above the first panel
  return fig
