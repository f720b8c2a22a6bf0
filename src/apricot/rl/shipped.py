"""The policies that ship with apricot: policies/ in the source tree, the package
apricot.policies once installed; one teacher and one student per primitive, named
TASK_STAGE.pt. A file that is missing or cannot be read is named in one line with the command
that retrains it."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from apricot.errors import ApricotError
from apricot.rl.policy import PolicyFile, load_policy

PRIMITIVES = ("primitive_a", "primitive_b", "primitive_c", "primitive_d")
"""The half turn, in order."""
STAGES = ("teacher", "student")


def shipped_path(task: str, stage: str) -> Path:
  if task not in PRIMITIVES or stage not in STAGES:
    raise ApricotError(f"no policy ships for {task} {stage}: the shipped ones are the {' and '.join(STAGES)} of "
                       f"{', '.join(PRIMITIVES)}")
  return policies_folder() / f"{task}_{stage}.pt"


def policies_folder() -> Path:
  return Path(str(resources.files("apricot.policies")))


def retrain_command(task: str, stage: str) -> str:
  """The commands that make the file again (the pipeline trains every primitive in order)."""
  out = f"policies/{task}_{stage}.pt"
  if stage == "student":
    train = f"apricot train --task {task} --stage student --teacher policies/{task}_teacher.pt"
  else:
    train = f"apricot train --task {task}"
  return f"`{train}`, then `apricot export --checkpoint RUN/model_best.pt --policy {out}` (or `apricot pipeline`)"


def shipped_policy(task: str, stage: str) -> PolicyFile:
  """The shipped policy, checked to be a readable policy of that task and stage."""
  path = shipped_path(task, stage)
  if not path.is_file():
    raise ApricotError(f"the shipped {stage} of {task} is missing ({path}); train it with "
                       f"{retrain_command(task, stage)}")
  try:
    policy = load_policy(path)
  except ApricotError as exc:
    raise ApricotError(f"the shipped {stage} of {task} cannot be used ({exc}); retrain it with "
                       f"{retrain_command(task, stage)}") from None
  if (policy.task, policy.stage) != (task, stage):
    raise ApricotError(f"{path} holds the {policy.stage} of {policy.task}, not the {stage} of {task}; retrain it "
                       f"with {retrain_command(task, stage)}")
  return policy


def shipped_chain(stage: str, through: str = PRIMITIVES[-1]) -> list[PolicyFile]:
  """The shipped policies of primitive_a up to `through`, in order; the first missing one is named."""
  return [shipped_policy(t, stage) for t in PRIMITIVES[:PRIMITIVES.index(through) + 1]]


def shipped_prefix(stage: str) -> list[PolicyFile]:
  """The longest run of shipped policies from primitive_a on (the rest of the half turn may not
  be trained yet); a file that is there but cannot be used is an error."""
  chain = []
  for task in PRIMITIVES:
    if not shipped_path(task, stage).is_file():
      break
    chain.append(shipped_policy(task, stage))
  if not chain:
    shipped_policy(PRIMITIVES[0], stage)  # names the missing file
  return chain
