"""The package's architecture as a test: imports flow one way (cli → tools → eval → rl →
tasks → env → sim → kernels), no import cycle among apricot's modules (imports inside functions
included), no source module over 600 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {"apricot": ROOT / "src" / "apricot", "apricot.kernels": ROOT / "kernels", "apricot.tasks": ROOT / "tasks",
            "apricot.robots": ROOT / "robots"}
LAYERS = {"cli": 8, "tools": 7, "eval": 6, "rl": 5, "tasks": 4, "env": 3, "sim": 2, "kernels": 1, "robots": 0,
          "errors": 0, "files": 0, "__init__": 0, "__main__": 9}
"""Rank of each part: a module imports only parts of a lower rank, or its own part."""
MAX_LINES = 600


def modules() -> dict[str, Path]:
  found = {}
  for pkg, folder in PACKAGES.items():
    for path in folder.rglob("*.py"):
      rel = path.relative_to(folder).with_suffix("")
      parts = [p for p in rel.parts if p != "__init__"]
      found[".".join([pkg, *parts])] = path
  return found


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
  """apricot modules that `name` imports, anywhere in the file."""
  out = set()
  package = name if path.name == "__init__.py" else name.rpartition(".")[0]
  for node in ast.walk(ast.parse(path.read_text())):
    targets = []
    if isinstance(node, ast.Import):
      targets = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom):
      base = node.module or ""
      if node.level:
        base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
      targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
    for t in targets:
      while t and t not in known:
        t = t.rpartition(".")[0]
      if t and t != name:
        out.add(t)
  return out


def part(module: str) -> str:
  rest = module.split(".")[1:]
  return rest[0] if rest else "__init__"


def graph() -> dict[str, set[str]]:
  mods = modules()
  return {name: imports_of(name, path, set(mods)) for name, path in mods.items()}


def test_no_import_cycle():
  g = graph()
  state, stack = {}, []

  def visit(n):
    state[n] = 1
    stack.append(n)
    for m in sorted(g[n]):
      if state.get(m) == 1:
        cycle = stack[stack.index(m):] + [m]
        pytest.fail("import cycle: " + " → ".join(cycle))
      if m not in state:
        visit(m)
    stack.pop()
    state[n] = 2

  for n in sorted(g):
    if n not in state:
      visit(n)


def test_imports_flow_one_way():
  bad = []
  for name, deps in graph().items():
    for dep in deps:
      a, b = part(name), part(dep)
      if a != b and LAYERS[b] >= LAYERS[a] and LAYERS[b] > 0:
        bad.append(f"{name} imports {dep}")
  assert not bad, "imports against the flow cli → tools → eval → rl → tasks → env → sim → kernels:\n" + "\n".join(bad)


def test_at_least_four_subpackages():
  subs = [p for p in PACKAGES["apricot"].iterdir() if (p / "__init__.py").is_file()]
  assert len(subs) >= 4, subs


def test_no_module_over_600_lines():
  roots = [*PACKAGES.values(), ROOT / "tests", ROOT / "benchmarks"]
  long = [f"{p.relative_to(ROOT)}: {n}" for r in roots for p in r.rglob("*.py")
          if (n := len(p.read_text().splitlines())) > MAX_LINES]
  assert not long, long


def test_the_checker_sees_a_cycle_and_a_function_level_import(tmp_path, monkeypatch):
  """The checks above must be able to fail: two modules importing each other, one of them
  inside a function, are found."""
  pkg = tmp_path / "pkg"
  pkg.mkdir()
  (pkg / "__init__.py").write_text("")
  (pkg / "a.py").write_text("from apricot.b import x\n")
  (pkg / "b.py").write_text("def f():\n  from apricot.a import y\n")
  monkeypatch.setattr(__import__(__name__), "PACKAGES", {"apricot": pkg})
  g = graph()
  assert g["apricot.a"] == {"apricot.b"} and g["apricot.b"] == {"apricot.a"}
  with pytest.raises(pytest.fail.Exception, match="import cycle"):
    test_no_import_cycle()
