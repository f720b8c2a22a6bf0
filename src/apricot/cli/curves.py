"""`apricot curves`: a training run's logged scalars against iterations, as CSV and a figure."""

from __future__ import annotations

from pathlib import Path

from apricot.cli.args import output_path, refuse_inputs_as_outputs
from apricot.errors import ApricotError
from apricot.files import save_figure, save_text
from apricot.tools.curves import event_files, figure, read_scalars, to_csv


def run(args) -> None:
  if args.csv is None and args.png is None:
    raise ApricotError("nothing to write: give --csv and/or --png")
  refuse_inputs_as_outputs({"--csv": args.csv, "--png": args.png}, {"RUN_DIR": args.runs})
  files = event_files([Path(f) for f in args.runs])
  scalars = read_scalars(files)
  steps = sorted({s for series in scalars.values() for s in series})
  if args.csv is not None:
    save_text(args.csv, to_csv(scalars))
    print(f"wrote {args.csv} ({len(steps)} iterations, {len(scalars)} scalars)")
  if args.png is not None:
    fig = figure(scalars, args.title or ", ".join(args.runs))
    save_figure(fig, args.png)
    print(f"wrote {args.png}")
  print(f"iterations {steps[0]}..{steps[-1]} from {len(files)} event file(s)")


def register(sub) -> None:
  p = sub.add_parser("curves", help="a training run's logged scalars against iterations → CSV, PNG")
  p.add_argument("runs", nargs="+", help="run folders (`--log-dir` of apricot train) or event files; "
                                         "a run and its resumed runs merge by iteration")
  p.add_argument("--csv", type=output_path, default=None, help="write every scalar per iteration here")
  p.add_argument("--png", type=output_path, default=None,
                 help="write the figure here: success/stage, termination causes, reward terms, episode length "
                      "(and for a student: latent MSE, same-start success)")
  p.add_argument("--title", default=None, help="figure title (default: the run folders)")
  p.set_defaults(run=run)
