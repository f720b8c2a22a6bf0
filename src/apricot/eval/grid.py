"""The robustness grid's files: the success table as CSV and the depth × ε2 heat map."""

from __future__ import annotations

import csv
import io
import textwrap

import numpy as np


def grid_csv(rows: list[dict]) -> str:
  buf = io.StringIO()
  w = csv.writer(buf, lineterminator="\n")
  w.writerow(["depth", "eps2", "trials", "successes", "rate"])
  for r in rows:
    w.writerow([f"{r['depth']:g}", f"{r['eps2']:g}", r["trials"], r["successes"],
                "" if r["rate"] is None else f"{r['rate']:.4f}"])
  return buf.getvalue()


def grid_figure(rows: list[dict], title: str):
  """Heat map depth × ε2 of the success rate, the rate and counts printed in every cell."""
  from matplotlib.figure import Figure

  depths = sorted({r["depth"] for r in rows})
  eps = sorted({r["eps2"] for r in rows})
  rate = np.full((len(depths), len(eps)), np.nan)
  fig = Figure(figsize=(1.3 * len(eps) + 2.5, 0.8 * len(depths) + 1.8))
  ax = fig.add_subplot()
  for r in rows:
    i, j = depths.index(r["depth"]), eps.index(r["eps2"])
    if r["rate"] is not None:
      rate[i, j] = r["rate"]
    text = "n/a" if r["rate"] is None else f"{100 * r['rate']:.0f}%\n{r['successes']}/{r['trials']}"
    ax.text(j, i, text, ha="center", va="center", fontsize=8,
            color="black" if r["rate"] is None or r["rate"] > 0.35 else "white")
  im = ax.imshow(rate, cmap="viridis", vmin=0.0, vmax=1.0, origin="lower", aspect="auto")
  ax.set_xticks(range(len(eps)), [f"{e:g}" for e in eps])
  ax.set_yticks(range(len(depths)), [f"{1000 * d:g}" for d in depths])
  ax.set_xlabel("ε2 (top-surface shape: 0.1 ≈ rectangle, 1 = ellipse)")
  ax.set_ylabel("depth [mm]")
  width = int(11 * fig.get_figwidth())  # characters of a 9-point title across the figure
  ax.set_title("\n".join(textwrap.fill(line, width) for line in title.splitlines()), fontsize=9)
  fig.colorbar(im, ax=ax, label="success rate")
  fig.tight_layout()
  return fig
