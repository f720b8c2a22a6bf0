"""`apricot tasks`: the registered tasks."""

from __future__ import annotations

from apricot.tasks import tasks


def run(args) -> None:
  for name, spec in tasks().items():
    print(f"{name:<13} {spec.summary}")


def register(sub) -> None:
  p = sub.add_parser("tasks", help="list the registered tasks")
  p.set_defaults(run=run)
