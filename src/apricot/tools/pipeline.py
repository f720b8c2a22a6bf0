"""`apricot pipeline`: the whole skill in one resumable command. Banks, teachers and students of
the four primitives, chained, then the chain evaluation, the robustness grid and a t-SNE, in
fifteen stages that call the single commands' own functions (apricot.tools.commands, shared with
`apricot states`, `eval` and `tsne`, so that both run the same code).

Every stage writes into DIR/<stage>/ and, once done, DIR/<stage>/done.json (iterations, samples,
wall seconds, success, the equivalent commands); a later call skips every stage that has one, so
a killed or preempted pipeline loses at most the stage it was in. A teacher or student stage is
done once its training has reached its budget (--minutes-per-stage, or --max-iterations more
iterations, or an evaluation that reaches --stop-at), and then writes its policy's inference
weights as DIR/<stage>/policy.pt; an interrupted one resumes from its last checkpoint with what
is left of that budget, and --more-minutes STAGE gives a done one another budget while nothing
built on it is done yet. DIR/pipeline.json holds the configuration, so that one folder never
mixes the results of two configurations: a call with other options is refused."""

from __future__ import annotations

import dataclasses
import json
import math
import shlex
import time
from pathlib import Path

import numpy as np

from apricot.env.overrides import apply_to_task
from apricot.errors import ApricotError
from apricot.eval.halfturn import HalfTurnConfig
from apricot.eval.starts import bank_worlds, grasp_states
from apricot.files import describe, save_text
from apricot.rl.checkpoint import checkpoint_meta, inference_weights, load_checkpoint, save_checkpoint
from apricot.rl.policy import PolicyFile, load_policy
from apricot.rl.run import RunConfig
from apricot.rl.run_folder import LOCK_NAME, claim_run_folder
from apricot.rl.student import StudentConfig, StudentRunConfig, task_student_config, train_student
from apricot.rl.train import train
from apricot.rl.validate import validate_task
from apricot.sim.bank import save_bank
from apricot.sim.shapes import shape_ids
from apricot.sim.worlds import default_num_envs
from apricot.tasks import get_task
from apricot.tools.commands import NoSuccess, chain_report, chained_bank, grasp_bank, grid_report, tsne_png
from apricot.tools.crossing import crossing_seeder


# -- the stages and the configuration ---------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Stage:
  name: str
  kind: str
  """grasps, chained, teacher, student, chain_eval, grid or tsne."""
  task: str | None = None
  needs: tuple[str, ...] = ()
  """The stages whose outputs it reads."""


def _stages() -> tuple[Stage, ...]:
  teachers, students, out = [f"teacher_{x}" for x in "abcd"], [f"student_{x}" for x in "abcd"], []
  for i, x in enumerate("abcd"):
    prev = "abcd"[i - 1]
    out.append(Stage(f"bank_{x}", "chained", f"primitive_{x}", (f"teacher_{prev}", f"bank_{prev}"))
               if i else Stage("bank_a", "grasps", "primitive_a"))
    out.append(Stage(f"teacher_{x}", "teacher", f"primitive_{x}", (f"bank_{x}",)))
  out += [Stage(f"student_{x}", "student", f"primitive_{x}", (f"teacher_{x}", f"bank_{x}")) for x in "abcd"]
  return (*out, Stage("chain_eval", "chain_eval", None, (*teachers, *students)),
          Stage("grid", "grid", None, tuple(students)), Stage("tsne", "tsne", "primitive_a", ("student_a", "bank_a")))


STAGES = _stages()
TRAINED = tuple(s.name for s in STAGES if s.kind in ("teacher", "student"))
PIPELINE_FILE, MARKER, RUNS_FILE, POLICY_FILE = "pipeline.json", "done.json", "runs.json", "policy.pt"
FORMAT, VERSION = "apricot-pipeline", 1
NO_ITERATION_CAP = 1_000_000
"""Iterations per budget without --max-iterations: the minutes alone end a stage's training."""
TSNE_WORLDS, TSNE_ITERATIONS, TSNE_PERPLEXITY = 36, 100, 30.0
"""`apricot tsne`'s defaults."""
YAW_TOLERANCE = HalfTurnConfig.yaw_tolerance_deg


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
  """Everything that shapes a pipeline's results but the device; stored in DIR/pipeline.json."""

  num_envs: int
  eval_envs: int
  seed: int = 0
  minutes_per_stage: float = 60.0
  max_iterations: int | None = None
  """Iterations per budget of a teacher or student stage; None: the minutes alone."""
  stop_at: float | None = None
  """A teacher or student stage also ends its budget after the same-start evaluation that reaches
  this (RunConfig.stop_at); None: the budget alone."""
  per_shape: int = 1000
  crossing_seeds: int = RunConfig.crossing_seeds
  set_teacher: tuple[str, ...] = ()
  """--set of every teacher, or of primitive_X's alone where prefixed "X:" (b:reward.w_span=2)."""
  set_student: tuple[str, ...] = ()
  """--set of every student, or of primitive_X's alone where prefixed "X:"."""

  def teacher_overrides(self, task: str) -> tuple[str, ...]:
    """The --set-teacher entries that apply to task's teacher, prefixes removed."""
    return for_primitive(self.set_teacher, task, "--set-teacher")

  def student_overrides(self, task: str) -> tuple[str, ...]:
    return for_primitive(self.set_student, task, "--set-student")

  def student_config(self, task: str) -> StudentConfig:
    """The task's student defaults with --set-student applied, checked."""
    return task_student_config(task, self.student_overrides(task))

  def check(self) -> None:
    """Every --set of every teacher and student, before anything is simulated."""
    for x in "abcd":
      validate_task(apply_to_task(get_task(f"primitive_{x}"), self.teacher_overrides(f"primitive_{x}")),
                    self.num_envs)
      self.student_config(f"primitive_{x}")  # checks the values


def for_primitive(overrides: tuple[str, ...], task: str, option: str) -> tuple[str, ...]:
  """The entries of a --set-teacher or --set-student list that apply to task: the plain ones, and
  those prefixed with its letter ("c:KEY=VALUE" for primitive_c), without the prefix."""
  picked = []
  for kv in overrides:
    if len(kv) > 1 and kv[1] == ":":
      if kv[0] not in ("a", "b", "c", "d"):
        raise ApricotError(f"{option} {kv}: a prefix names the primitive it is for, a:, b:, c: or d:")
      if task == f"primitive_{kv[0]}":
        picked.append(kv[2:])
    else:
      picked.append(kv)
  return tuple(picked)


def flag(key: str) -> str:
  return "--" + key.replace("_", "-")


def _read_json(path: Path, default=None):
  if not path.exists():
    return default
  try:
    return json.loads(path.read_text())
  except (OSError, ValueError) as exc:
    raise ApricotError(f"{path} is not readable JSON ({exc}): delete it to redo what it records") from None


def _write_json(path: Path, value) -> None:
  save_text(path, json.dumps(value, indent=1) + "\n")


def resolve_config(out: Path, given: dict, defaults: dict) -> tuple[PipelineConfig, bool]:
  """The folder's stored configuration, with the options given now checked against it (one line
  naming every key that differs); an option left out takes the stored value. A new folder: the
  given options over `defaults`. Returns (config, whether it was stored before)."""
  fields = [f.name for f in dataclasses.fields(PipelineConfig)]
  if out.exists() and not out.is_dir():
    raise ApricotError(f"--out {out} is {describe(out)}, not a folder")
  stored = _read_json(out / PIPELINE_FILE)
  if stored is None:
    if out.is_dir() and any(p.name != LOCK_NAME for p in out.iterdir()):
      raise ApricotError(f"--out {out} holds files but no {PIPELINE_FILE}: give a new or empty folder")
    values = {**defaults, **{k: v for k, v in given.items() if v is not None}}
    return PipelineConfig(**{k: tuple(v) if k.startswith("set_") else v for k, v in values.items()}), False
  if not isinstance(stored, dict) or stored.get("format") != FORMAT or not isinstance(stored.get("config"), dict):
    raise ApricotError(f"{out / PIPELINE_FILE} is not an apricot pipeline configuration")
  optional = {"stop_at": None}  # options added since version 1: absent means their default
  stored["config"] = {**{k: v for k, v in optional.items() if k not in stored["config"]}, **stored["config"]}
  if stored.get("version") != VERSION or set(stored["config"]) != set(fields):
    raise ApricotError(f"{out / PIPELINE_FILE} is of another pipeline version; resume it with that apricot, or "
                       "choose another --out")
  have = {k: tuple(v) if k.startswith("set_") else v for k, v in stored["config"].items()}
  differ = [f"{flag(k)} (stored {_show(have[k])}, given {_show(v)})" for k, v in given.items()
            if v is not None and v != have[k]]
  if differ:
    raise ApricotError(f"--out {out} holds a pipeline of another configuration: {', '.join(differ)}; leave these "
                       "options out (or give the stored values) to resume it, or choose another --out")
  return PipelineConfig(**have), True


def _show(value) -> str:
  if isinstance(value, tuple):
    return " ".join(value) if value else "none"
  return "none" if value is None else f"{value:g}" if isinstance(value, float) else str(value)


# -- running the stages -----------------------------------------------------------------------

class PipelineStopped(ApricotError):
  """A stage cannot run from what its predecessors made (a policy that never succeeded)."""


@dataclasses.dataclass
class Context:
  out: Path
  cfg: PipelineConfig
  device: str | None
  log: object = print
  more: str | None = None
  """The stage that gets another budget in this call (--more-minutes)."""

  def folder(self, stage: str) -> Path:
    path = self.out / stage
    path.mkdir(exist_ok=True)
    return path

  def marker(self, stage: str) -> dict | None:
    return _read_json(self.out / stage / MARKER)

  def output(self, stage: str, key: str) -> Path:
    marker = self.marker(stage)
    if marker is None:
      raise ApricotError(f"stage {stage} is not done")
    return self.out / marker["outputs"][key]

  def rel(self, path: Path) -> str:
    return str(Path(path).relative_to(self.out))

  def command(self, *words, device: bool = True) -> str:
    """A shell line of the command this step is the equivalent of (`device`: it takes --device)."""
    extra = ["--device", self.device] if self.device and device else []
    return shlex.join(str(w) for w in (*words, *extra))


def run_pipeline(out: str | Path, given: dict, device: str | None, more: str | None = None, log=print) -> dict:
  """Run (or resume) the pipeline in `out`; returns the summary. `given`: the PipelineConfig
  fields given now (None: not given); `more`: a done teacher or student stage to train for
  another budget before the stages after it."""
  out = Path(out)
  worlds = default_num_envs(device)
  cfg, stored = resolve_config(out, given, {"num_envs": worlds, "eval_envs": worlds})
  cfg.check()
  ctx = Context(out, cfg, device, log, more)
  if more is not None:
    _check_more(ctx, more)
  with claim_run_folder(out, inputs={}, log=log, option="--out"):
    if not stored:
      _write_json(out / PIPELINE_FILE, {"format": FORMAT, "version": VERSION, "config": dataclasses.asdict(cfg)})
    done = [s.name for s in STAGES if ctx.marker(s.name) is not None]
    todo = [s for s in STAGES if s.name not in done or s.name == more]
    if more is not None:
      (out / more / MARKER).unlink()  # interrupted, the extra budget resumes like any stage short of its budget
      log(f"apricot pipeline: {more} gets another budget in {out}, then the stages after it")
    elif todo:
      log(f"apricot pipeline: {'resuming' if done else 'starting'} {out} at stage {todo[0].name}"
          + (f" ({len(done)} of {len(STAGES)} stages done)" if done else f" ({len(STAGES)} stages)"))
    else:
      log(f"apricot pipeline: every stage in {out} is done")
    summary = write_summary(ctx)
    for stage in todo:
      log(f"== {stage.name}" + (f" ({stage.task})" if stage.task else ""))
      try:
        marker = RUNNERS[stage.kind](ctx, stage)
      except PipelineStopped as exc:
        write_summary(ctx, stopped={"stage": stage.name, "reason": str(exc)})
        raise
      marker["wall_seconds"] = round(marker["wall_seconds"], 1)
      _write_json(ctx.folder(stage.name) / MARKER, {"stage": stage.name, "task": stage.task, **marker,
                                                     "device": device, "finished": time.strftime("%Y-%m-%d %H:%M:%S")})
      summary = write_summary(ctx)
      log(format_summary(summary))
    if not todo:
      log(format_summary(summary))
    return summary


def _check_more(ctx: Context, more: str) -> None:
  """--more-minutes: a done teacher or student stage, and nothing built on it done yet."""
  if more not in TRAINED:
    raise ApricotError(f"--more-minutes takes a teacher or student stage ({', '.join(TRAINED)}), not {more!r}")
  if ctx.marker(more) is None:
    raise ApricotError(f"--more-minutes {more}: the stage is not done yet; a call without --more-minutes trains "
                       "it to its budget")
  built = [s for s in _dependents(more) if ctx.marker(s) is not None]
  if built:
    raise ApricotError(f"--more-minutes {more}: {', '.join(built)} {'is' if len(built) == 1 else 'are'} done from "
                       f"its current policy; start a new --out to train it further")


def _dependents(name: str) -> list[str]:
  found = [name]
  for s in STAGES:
    if any(n in found for n in s.needs):
      found.append(s.name)
  return found[1:]


def _bank_of_grasps(ctx: Context, stage: Stage) -> dict:
  path = ctx.folder(stage.name) / "bank.npz"
  t0 = time.time()
  report = grasp_bank(path, ctx.cfg.num_envs, ctx.device, ctx.cfg.seed, log=ctx.log)
  tried = int(report.tried.sum())
  return {"iterations": None, "samples": None, "wall_seconds": time.time() - t0, "success": len(report.bank) / tried,
          "notes": f"{len(report.bank)} of {tried} grasps held", "outputs": {"bank": ctx.rel(path)},
          "commands": [ctx.command("apricot", "states", "--num-envs", ctx.cfg.num_envs, "--out", path,
                                   "--seed", ctx.cfg.seed)]}


def _chained_bank(ctx: Context, stage: Stage) -> dict:
  teacher, bank = stage.needs
  ckpt, start, path = ctx.output(teacher, "checkpoint"), ctx.output(bank, "bank"), ctx.folder(stage.name) / "bank.npz"
  t0 = time.time()
  try:
    states, finals = chained_bank(ckpt, stage.task, start, path, ctx.cfg.num_envs, ctx.device, ctx.cfg.seed, ctx.log)
  except NoSuccess as exc:
    raise PipelineStopped(
      f"stage {stage.name}: {teacher} ({get_task(stage.task).initial_states}) succeeded in 0 of "
      f"{len(exc.finals.success)} episodes from its bank, so {stage.task} has no start states; train it further "
      f"with --more-minutes {teacher}, or start a new --out with other settings") from None
  n = len(finals.success)
  return {"iterations": None, "samples": None, "wall_seconds": time.time() - t0,
          "success": float(np.mean(finals.success)), "notes": f"{teacher}: {len(states)} of {n} episodes succeeded",
          "outputs": {"bank": ctx.rel(path)},
          "commands": [ctx.command("apricot", "states", "--from-checkpoint", ckpt, "--task", stage.task, "--bank",
                                   start, "--out", path, "--num-envs", ctx.cfg.num_envs, "--seed", ctx.cfg.seed)]}


def _training(ctx: Context, stage: Stage) -> dict:
  """Train to the budget (resuming the latest run where one stopped short of it), then judge the
  policy from its own starts."""
  folder, cfg = ctx.folder(stage.name), ctx.cfg
  runs = _read_json(folder / RUNS_FILE, [])
  budget = max((r["round"] for r in runs), default=1) + (ctx.more == stage.name)
  while True:
    this = [r for r in runs if r["round"] == budget]
    latest = _last_written(folder, runs, "model_final.pt")
    at = int(load_checkpoint(latest)["iteration"]) + 1 if latest else 0
    cap = (this[0]["from_iteration"] if this else at) + (cfg.max_iterations or NO_ITERATION_CAP)
    left = cfg.minutes_per_stage - (sum(r["seconds"] for r in this) / 60 if latest else 0.0)
    if latest and (any(r["ended"] == "budget" for r in this) or left <= 0 or at >= cap):
      break
    if any(r["ended"] == "budget" for r in this):
      raise ApricotError(f"{stage.name}: its training ended without writing a checkpoint into {folder}")
    _train_once(ctx, stage, folder, runs, budget, latest, at, cap, left)
  _prune_checkpoints(folder, runs, ctx)
  bank = ctx.output(f"bank_{stage.name[-1]}", "bank")
  t0 = time.time()
  # a resumed run writes a model_best.pt only where it beats the best before it
  chosen = _last_written(folder, runs, "model_best.pt") or latest
  policy = load_policy(chosen)
  weights = folder / POLICY_FILE  # what `apricot export --policy` writes: small enough to carry off the machine
  save_checkpoint(weights, inference_weights(policy.ckpt))
  worlds = bank_worlds(str(bank), cfg.eval_envs, cfg.seed, ctx.log)
  json_path = folder / "eval.json"
  report = chain_report([policy], worlds, "bank", ctx.device, cfg.seed, "primitive", YAW_TOLERANCE, json_path, ctx.log)
  meta = checkpoint_meta(policy.ckpt)
  steps = meta["train" if stage.kind == "teacher" else "student"]["num_steps_per_env"]
  iterations = int(load_checkpoint(latest)["iteration"]) + 1
  rounds = len({r["round"] for r in runs})
  picked = f", {chosen.name} of iteration {policy.ckpt['iteration']}" if chosen != latest else ""
  picked += handover_note(report["primitives"][0])
  return {"iterations": iterations, "samples": iterations * int(meta["args"]["num_envs"]) * int(steps),
          "wall_seconds": sum(r["seconds"] for r in runs) + time.time() - t0,
          "success": report["primitives"][0]["success_rate"],
          "notes": f"{len(runs)} run{'s' * (len(runs) > 1)}" + (f", {rounds} budgets" if rounds > 1 else "") + picked,
          "outputs": {"checkpoint": ctx.rel(chosen), "policy": ctx.rel(weights), "eval": ctx.rel(json_path)},
          "commands": [r["command"] for r in runs] + [
            ctx.command("apricot", "export", "--checkpoint", chosen, "--policy", weights, device=False),
            ctx.command("apricot", "eval", "--checkpoint", chosen, "--bank", bank, "--num-envs", cfg.eval_envs,
                        "--seed", cfg.seed, "--json", json_path)]}


def handover_note(primitive: dict) -> str:
  """A teacher stage's note on the hand-over test of its ends (apricot eval's `handover_lift`):
  whether the next primitive's three holding fingers keep the object while its finger crosses."""
  h = primitive.get("handover_lift")
  return f"; {primitive['handover_finger']} lifted: {h['ended']} of {h['tested']} ends end early" if h else ""


def _prune_checkpoints(folder: Path, runs: list[dict], ctx: Context) -> None:
  """Once a stage has its budget, only model_best.pt and model_final.pt are read again (by the
  stages after it and by --more-minutes); the periodic model_<iteration>.pt files go, so that a
  pipeline's folder stays small enough to carry between machines (each holds the curriculum's
  archive: some 17 MB at 4,096 worlds)."""
  old = [p for r in runs for p in (folder / r["dir"]).glob("model_*.pt") if p.stem[6:].isdigit()]
  if old:
    size = sum(p.stat().st_size for p in old)
    for path in old:
      path.unlink()
    ctx.log(f"{folder.name}: removed {len(old)} periodic checkpoint{'s' * (len(old) > 1)} ({size / 1e6:.0f} MB); "
            "model_best.pt and model_final.pt stay")


def _last_written(folder: Path, runs: list[dict], name: str) -> Path | None:
  """The checkpoint file `name` of the last run that wrote one, or None."""
  for r in reversed(runs):
    path = folder / r["dir"] / name
    if path.is_file():
      return path
  return None


def _train_once(ctx: Context, stage: Stage, folder: Path, runs: list, budget: int, latest, at: int, cap: int,
                left: float) -> None:
  """One training run into a fresh run folder (a run folder belongs to one run), recorded in
  runs.json with its seconds and how it ended, whatever that is."""
  cfg = ctx.cfg
  n = 1 + max((int(p.name[4:]) for p in folder.glob("run_*") if p.name[4:].isdigit()), default=0)
  run_dir, bank = folder / f"run_{n}", ctx.output(f"bank_{stage.name[-1]}", "bank")
  fields = dict(task=stage.task, num_envs=cfg.num_envs, device=ctx.device, max_iterations=cap, seed=cfg.seed,
                log_dir=str(run_dir), resume=str(latest) if latest else None, bank=str(bank), max_minutes=left,
                stop_at=cfg.stop_at)
  words = ["apricot", "train", "--task", stage.task, "--num-envs", cfg.num_envs, "--max-iterations", cap,
           "--max-minutes", f"{left:g}", "--seed", cfg.seed, "--log-dir", run_dir, "--bank", bank]
  if cfg.stop_at is not None:
    words += ["--stop-at", f"{cfg.stop_at:g}"]
  if stage.kind == "teacher":
    task = get_task(stage.task)
    pose = crossing_seeder(task.crossing_finger, cfg.seed, ctx.device)
    overrides = cfg.teacher_overrides(stage.task)
    teacher_cfg = RunConfig(**fields, overrides=overrides, crossing_seeds=cfg.crossing_seeds)
    work = lambda: train(teacher_cfg, log=ctx.log, pose_crossings=pose)  # noqa: E731
    words += [w for kv in overrides for w in ("--set", kv)]
    if cfg.crossing_seeds != RunConfig.crossing_seeds:
      words += ["--crossing-seeds", cfg.crossing_seeds]
  else:
    teacher = ctx.output(f"teacher_{stage.name[-1]}", "checkpoint")
    student_cfg = StudentRunConfig(**fields, teacher=str(teacher), config=cfg.student_config(stage.task))
    work = lambda: train_student(student_cfg, log=ctx.log)  # noqa: E731
    words[4:4] = ["--stage", "student", "--teacher", teacher]
    if latest is None:  # a resumed student keeps its checkpoint's hyperparameters
      words += [w for kv in cfg.student_overrides(stage.task) for w in ("--set", kv)]
  if latest:
    words += ["--resume", latest]
  record = {"dir": run_dir.name, "round": budget, "from_iteration": at, "seconds": 0.0, "ended": "running",
            "command": ctx.command(*words)}
  runs.append(record)
  _write_json(folder / RUNS_FILE, runs)
  ctx.log(f"{stage.name}: {'resuming ' + ctx.rel(latest) if latest else 'training'} into {ctx.rel(run_dir)} for "
          f"{left:g} min" + (f" or up to iteration {cap}" if cfg.max_iterations else ""))
  t0 = time.time()
  try:
    work()
    record["ended"] = "budget"
  except KeyboardInterrupt:
    record["ended"] = "interrupted"
    raise
  except BaseException:
    record["ended"] = "failed"
    raise
  finally:
    record["seconds"] = round(time.time() - t0, 1)
    _write_json(folder / RUNS_FILE, runs)


def _policies(ctx: Context, kind: str) -> list[PolicyFile]:
  return [load_policy(ctx.output(f"{kind}_{x}", "checkpoint")) for x in "abcd"]


def _chain_eval(ctx: Context, stage: Stage) -> dict:
  """The teachers' chain and the students' chain from the same held grasps (those `apricot eval
  --chain` generates for this seed and size, kept as starts.npz)."""
  cfg, folder, t0 = ctx.cfg, ctx.folder(stage.name), time.time()
  ids = shape_ids("train")
  grasps = grasp_states("train", math.ceil(cfg.eval_envs / len(ids)), ctx.device, cfg.seed, cfg.eval_envs, ctx.log)
  starts = folder / "starts.npz"
  save_bank(starts, grasps.select(np.arange(min(cfg.eval_envs, len(grasps)))))
  worlds = bank_worlds(str(starts), cfg.eval_envs, cfg.seed, ctx.log)
  rates, outputs, commands = {}, {"starts": ctx.rel(starts)}, []
  for kind in ("teacher", "student"):
    policies, path = _policies(ctx, kind), folder / f"{kind}s.json"
    report = chain_report(policies, worlds, "bank", ctx.device, cfg.seed, "chain", YAW_TOLERANCE, path, ctx.log)
    rates[f"{kind}s"], outputs[f"{kind}s"] = report["chain"]["rate"], ctx.rel(path)
    commands.append(ctx.command("apricot", "eval", "--chain", ",".join(str(p.path) for p in policies), "--bank",
                                starts, "--num-envs", cfg.eval_envs, "--seed", cfg.seed, "--json", path))
  return {"iterations": None, "samples": None, "wall_seconds": time.time() - t0, "success": rates,
          "notes": f"half-turn test, {len(worlds)} worlds", "outputs": outputs, "commands": commands}


def _grid(ctx: Context, stage: Stage) -> dict:
  cfg, folder, t0 = ctx.cfg, ctx.folder(stage.name), time.time()
  policies = _policies(ctx, "student")
  paths = {k: folder / f"grid.{k}" for k in ("csv", "png", "json")}
  report = grid_report(policies, cfg.per_shape, cfg.eval_envs, ctx.device, cfg.seed, "chain", YAW_TOLERANCE,
                       paths["csv"], paths["png"], paths["json"], ctx.log)
  trials = sum(r["trials"] for r in report["per_shape"])
  return {"iterations": None, "samples": None, "wall_seconds": time.time() - t0,
          "success": sum(r["successes"] for r in report["per_shape"]) / trials if trials else None,
          "notes": f"student chain, {trials} worlds over {len(report['per_shape'])} shapes",
          "outputs": {k: ctx.rel(p) for k, p in paths.items()},
          "commands": [ctx.command("apricot", "eval", "--grid", "--chain", ",".join(str(p.path) for p in policies),
                                   "--per-shape", cfg.per_shape, "--num-envs", cfg.eval_envs, "--seed", cfg.seed,
                                   "--csv", paths["csv"], "--png", paths["png"], "--json", paths["json"])]}


def _tsne(ctx: Context, stage: Stage) -> dict:
  """Of student_a (the first primitive's deployable policy), from its own bank."""
  folder, t0 = ctx.folder(stage.name), time.time()
  ckpt, bank, png = ctx.output("student_a", "checkpoint"), ctx.output("bank_a", "bank"), folder / "tsne.png"
  n = tsne_png(ckpt, bank, png, TSNE_WORLDS, TSNE_ITERATIONS, TSNE_PERPLEXITY, ctx.device, ctx.cfg.seed, ctx.log)
  return {"iterations": None, "samples": None, "wall_seconds": time.time() - t0, "success": None,
          "notes": f"{n} latents of student_a", "outputs": {"png": ctx.rel(png)},
          "commands": [ctx.command("apricot", "tsne", "--checkpoint", ckpt, "--bank", bank, "--out", png,
                                   "--num-envs", TSNE_WORLDS, "--iterations", TSNE_ITERATIONS, "--seed", ctx.cfg.seed)]}


RUNNERS = {"grasps": _bank_of_grasps, "chained": _chained_bank, "teacher": _training, "student": _training,
           "chain_eval": _chain_eval, "grid": _grid, "tsne": _tsne}


# -- the summary ------------------------------------------------------------------------------

def write_summary(ctx: Context, stopped: dict | None = None) -> dict:
  """DIR/summary.json and DIR/summary.md: every stage's marker (or that it is pending)."""
  rows = []
  for s in STAGES:
    marker = ctx.marker(s.name)
    status = "done" if marker else "stopped" if stopped and stopped["stage"] == s.name else "pending"
    rows.append({"stage": s.name, "status": status, **(marker or {})})
  summary = {"out": str(ctx.out), "config": dataclasses.asdict(ctx.cfg), "stages": rows, "total": totals(rows),
             "stopped": stopped}
  _write_json(ctx.out / "summary.json", summary)
  save_text(ctx.out / "summary.md", f"# apricot pipeline: {ctx.out}\n\n{format_summary(summary)}\n")
  return summary


def totals(rows: list[dict]) -> dict:
  """The done stages together: how many, their iterations, samples and wall seconds summed (the
  pipeline's own time, however many calls and machines it took)."""
  done = [r for r in rows if r["status"] == "done"]
  add = lambda key: sum(r.get(key) or 0 for r in done)  # noqa: E731
  return {"done": len(done), "stages": len(rows), "iterations": add("iterations"), "samples": add("samples"),
          "wall_seconds": add("wall_seconds")}


def format_summary(summary: dict) -> str:
  """A Markdown table: stage, status, iterations, samples, wall time, success, notes; then the
  done stages' sums."""
  lines = ["| stage | status | iterations | samples | wall | success | notes |",
           "| --- | --- | --: | --: | --: | --- | --- |"]
  for r in summary["stages"]:
    it, samples, wall = r.get("iterations"), r.get("samples"), r.get("wall_seconds")
    lines.append(f"| {r['stage']} | {r['status']} | {'—' if it is None else f'{it:,}'} | "
                 f"{'—' if samples is None else f'{samples:,}'} | {'—' if wall is None else _clock(wall)} | "
                 f"{_success(r.get('success'))} | {r.get('notes', '')} |")
  t = totals(summary["stages"])
  lines.append(f"| all done | {t['done']} of {t['stages']} | {t['iterations']:,} | {t['samples']:,} | "
               f"{_clock(t['wall_seconds'])} | | the sum of the done stages |")
  if summary.get("stopped"):
    lines.append(f"\nstopped: {summary['stopped']['reason']}")
  return "\n".join(lines)


def _clock(seconds: float) -> str:
  s = int(round(seconds))
  return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _success(value) -> str:
  pct = lambda x: "n/a" if x is None else f"{100 * x:.1f} %"  # noqa: E731
  if isinstance(value, dict):
    return ", ".join(f"{k} {pct(v)}" for k, v in value.items())
  return "—" if value is None else pct(value)
