"""`apricot compare`: APriCoT's chain and the baselines judged by the same half-turn test from the
same initial states, as one table."""

from __future__ import annotations

import json

from apricot.cli.args import add_device, output_path, refuse_inputs_as_outputs
from apricot.cli.evaluate import NUM_ENVS_HELP, add_start_args, check_bank, check_half_turn
from apricot.eval.chain import run_chain, summarize
from apricot.eval.compare import format_table, load_methods, method_row, table_csv
from apricot.eval.halfturn import HalfTurnConfig
from apricot.eval.starts import eval_setup
from apricot.files import save_text


def run(args) -> None:
  files = [f.strip() for text in args.method for f in text.partition("=")[2].split(",")]
  refuse_inputs_as_outputs({"--csv": args.csv, "--json": args.json}, {"--method": files, "--bank": args.bank})
  methods = load_methods(args.method, args.bank is not None)
  for m in methods:
    check_half_turn(m.policies)
  check_bank(args.bank)
  cfg = HalfTurnConfig(yaw_tolerance_deg=args.yaw_tolerance)
  bank, source = eval_setup(args, methods[0].policies)
  print(f"apricot compare: {len(methods)} methods from the same {len(bank)} initial states ({source}), "
        f"seed {args.seed}", flush=True)
  rows, reports = [], {}
  for m in methods:
    print(f"== {m.name}: {' → '.join(p.task for p in m.policies)}", flush=True)
    chain = run_chain(m.policies, bank, args.device, args.seed, log=lambda s: print(s, flush=True))
    reports[m.name] = summarize(chain, "chain", cfg, m.policies)
    rows.append(method_row(m.name, reports[m.name]))
  print(format_table(rows, cfg))
  if args.csv:
    save_text(args.csv, table_csv(rows))
    print(f"wrote {args.csv}")
  if args.json:
    save_text(args.json, json.dumps({"source": source, "seed": args.seed, "worlds": len(bank), "table": rows,
                                     "reports": reports}, indent=1))
    print(f"wrote {args.json}")


def register(sub) -> None:
  p = sub.add_parser(
    "compare", help="APriCoT's chain and the baselines under the same half-turn test, one table",
    description="Evaluate every --method from the same initial states with the same seed and print one table "
                "(chain success, survivors, final yaw error, failure causes). A method is NAME=CKPT for a "
                "single policy (a baseline) or NAME=A.pt,B.pt,C.pt,D.pt for a chain.")
  p.add_argument("--method", action="append", required=True, metavar="NAME=CKPT[,CKPT...]",
                 help="a method to compare (repeatable), e.g. apricot=A.pt,B.pt,C.pt,D.pt or hora=baseline_b.pt")
  add_start_args(p, f"initial states (worlds); {NUM_ENVS_HELP}")
  p.add_argument("--csv", type=output_path, default=None, help="write the table as CSV")
  p.add_argument("--json", type=output_path, default=None, help="write the table and every method's report")
  add_device(p)
  p.set_defaults(run=run)
