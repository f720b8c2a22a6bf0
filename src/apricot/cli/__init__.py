"""The `apricot` command line: one module per command, each with `register(sub)` and `run(args)`.
Bad input ends in one line on stderr and exit code 2."""

from __future__ import annotations

import signal
import sys

from apricot.cli import (bench, compare, crossing_starts, curves, evaluate, export, grasp_search, pipeline, play, reach,
                         scene, states, tasks, train, tsne)
from apricot.cli.args import Parser
from apricot.errors import ApricotError

__all__ = ["build_parser", "main"]

EXIT_USAGE = 2
COMMANDS = (states, tasks, train, scene, reach, crossing_starts, grasp_search, bench, export, evaluate, compare, tsne,
            play, curves, pipeline)
"""In the order `apricot --help` lists them."""


def build_parser() -> Parser:
  parser = Parser(prog="apricot", description="APriCoT in-hand tool manipulation on MuJoCo-Warp.")
  sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
  for command in COMMANDS:
    command.register(sub)
  return parser


def main(argv: list[str] | None = None) -> int:
  try:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    args.run(args)
  except ApricotError as exc:
    print(f"apricot: error: {exc}", file=sys.stderr)
    return EXIT_USAGE
  except KeyboardInterrupt as exc:  # 128 + the signal: 130 for Ctrl-C, 143 for SIGTERM
    code = getattr(exc, "exit_code", 130)
    note = getattr(exc, "note", "")
    print(f"apricot: interrupted ({signal.Signals(code - 128).name})" + (f": {note}" if note else ""), file=sys.stderr)
    return code
  return 0
