"""The tasks, one file each (each defines TASK, a TaskSpec), and their registry by name."""

from __future__ import annotations

import importlib
import pkgutil

from apricot.env.task import TaskSpec
from apricot.errors import ApricotError

__all__ = ["get_task", "tasks"]


def _discover() -> dict[str, TaskSpec]:
  found = {}
  for info in pkgutil.iter_modules(__path__):
    module = importlib.import_module(f"apricot.tasks.{info.name}")
    spec = getattr(module, "TASK", None)
    if isinstance(spec, TaskSpec):
      found[spec.name] = spec
  return dict(sorted(found.items()))


_REGISTRY: dict[str, TaskSpec] | None = None


def tasks() -> dict[str, TaskSpec]:
  global _REGISTRY
  if _REGISTRY is None:
    _REGISTRY = _discover()
  return _REGISTRY


def get_task(name: str) -> TaskSpec:
  registry = tasks()
  if name not in registry:
    raise ApricotError(f"unknown task {name!r}; valid tasks: {', '.join(registry)}")
  return registry[name]
