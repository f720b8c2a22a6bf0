"""Comparing methods (APriCoT's chain A→B→C→D, the single-policy baselines, students) judged by
the same half-turn test from the same initial states and the same seed, in one table
(docs/design.md §9). Each method runs through apricot.eval.chain."""

from __future__ import annotations

import csv
import dataclasses
import io

from apricot.errors import ApricotError
from apricot.eval.chain import FAILURES, check_chain
from apricot.eval.halfturn import HalfTurnConfig
from apricot.rl.policy import PolicyFile, load_policy

COLUMNS = ("method", "policies", "worlds", "successes", "rate", "survived", "yaw_error_deg",
           "yaw_error_survivors_deg", *FAILURES)


@dataclasses.dataclass
class Method:
  name: str
  policies: list[PolicyFile]


def parse_method(text: str) -> tuple[str, list[str]]:
  """'apricot=A.pt,B.pt,C.pt,D.pt' → ('apricot', [...])."""
  name, sep, paths = text.partition("=")
  files = [p.strip() for p in paths.split(",")]
  if not sep or not name.strip() or not all(files):
    raise ApricotError(f"--method expects NAME=CKPT[,CKPT...], got {text!r}")
  return name.strip(), files


def load_methods(texts: list[str], has_bank: bool) -> list[Method]:
  """Every checkpoint loaded and every chain's order checked before anything runs."""
  methods, seen = [], set()
  for text in texts:
    name, files = parse_method(text)
    if name in seen:
      raise ApricotError(f"--method name {name!r} is given twice")
    seen.add(name)
    policies = [load_policy(f) for f in files]
    check_chain(policies, has_bank)
    methods.append(Method(name, policies))
  return methods


def method_row(name: str, report: dict) -> dict:
  """One table row from an `evaluate.summarize` chain report; failures summed over primitives."""
  chain = report["chain"]
  fails = {f: sum(p["causes"][f] for p in report["primitives"]) for f in FAILURES}
  tasks = "→".join(p["task"] for p in report["primitives"])
  stages = sorted({p["policy"] for p in report["primitives"]})
  return {"method": name, "policies": f"{tasks} ({'/'.join(stages)})", "worlds": report["worlds"],
          "successes": chain["successes"], "rate": chain["rate"], "survived": chain["survived"],
          "yaw_error_deg": chain["mean_final_yaw_error_deg"],
          "yaw_error_survivors_deg": chain["mean_final_yaw_error_survivors_deg"], **fails}


def format_table(rows: list[dict], cfg: HalfTurnConfig) -> str:
  def cell(row, col):
    v = row[col]
    if v is None:
      return "n/a"
    if col == "rate":
      return f"{100 * v:.1f}%"
    return f"{v:.1f}" if isinstance(v, float) else str(v)

  head = (f"chain success = yaw {cfg.target_yaw_deg:g}° ± {cfg.yaw_tolerance_deg:g}°, the initial grasp at the end, "
          "no termination; failure counts summed over a method's primitives")
  widths = {c: max(len(c), *(len(cell(r, c)) for r in rows)) for c in COLUMNS}
  lines = [head, "  ".join(c.ljust(widths[c]) if i < 2 else c.rjust(widths[c]) for i, c in enumerate(COLUMNS))]
  for r in rows:
    lines.append("  ".join(cell(r, c).ljust(widths[c]) if i < 2 else cell(r, c).rjust(widths[c])
                           for i, c in enumerate(COLUMNS)))
  return "\n".join(lines)


def table_csv(rows: list[dict]) -> str:
  buf = io.StringIO()
  w = csv.writer(buf, lineterminator="\n")
  w.writerow(COLUMNS)
  for r in rows:
    w.writerow(["" if r[c] is None else (f"{r[c]:.4f}" if isinstance(r[c], float) else r[c]) for c in COLUMNS])
  return buf.getvalue()
