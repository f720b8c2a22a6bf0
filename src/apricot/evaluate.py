"""`apricot eval`: does the skill work? Chained execution, the half-turn success metric, the
robustness grid (SPEC §8) and single-policy baselines under the same metric (SPEC §9).

Chaining: the worlds of a chain are numbered by the rows of the initial-state bank. Primitive
k+1 is built over a bank made of primitive k's final states of the worlds that succeeded, in
world order, with `start_rows = arange(survivors)`, so every surviving world continues exactly
where it stopped (pose, velocities, targets, contacts, shape and friction). A world that
terminates, blows up, or ends its episode without its primitive's desired contact-state fails
the chain there and is NOT simulated further; the surviving worlds go on. One policy alone
(`--checkpoint`, e.g. a baseline) under `--metric chain` runs one episode and is judged by the
same half-turn test, without any per-primitive success.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import math
from pathlib import Path

import numpy as np
import torch

from apricot.bank import Bank, BankConfig, atomic_write, concat_banks, generate_bank, load_bank
from apricot.errors import ApricotError
from apricot.halfturn import HalfTurnConfig, finger_touch, half_turn_success, tips_in_object_frame
from apricot.shapes import ALL_SHAPES, SHAPE_SETS, shape_ids

CAUSES = ("dropped", "finger_angle", "roll")
"""env.cause bits 1, 2, 4."""
FAILURES = (*CAUSES, "broken", "not_reached")


# -- policies from checkpoints ---------------------------------------------------------------

@dataclasses.dataclass
class PolicyFile:
  path: Path
  ckpt: dict
  task: str
  stage: str

  def env_config(self, num_envs: int, device, seed: int):
    from apricot.rollout import env_config_from

    return env_config_from(self.ckpt, num_envs=num_envs, device=device, seed=seed)


def load_policy(path: str | Path) -> PolicyFile:
  from apricot.task import get_task
  from apricot.train import load_checkpoint

  ckpt = load_checkpoint(path)
  stage = ckpt.get("stage")
  if stage not in ("teacher", "student"):
    raise ApricotError(f"{path} is not a policy checkpoint (stage {stage!r})")
  task = get_task(str(ckpt.get("task"))).name
  return PolicyFile(Path(path), ckpt, task, stage)


class Actor:
  """Deterministic actions and the latent (teacher: z = tanh μ(h); student: ẑ = φ(o_{t−29:t}))."""

  def __init__(self, policy: PolicyFile, env):
    self.stage = policy.stage
    if policy.stage == "teacher":
      from apricot.rollout import build_actor

      self.net = build_actor(policy.ckpt, env)
      return
    from apricot.student import load_student

    self.net = load_student(policy.ckpt, env.device)

  def act(self, obs) -> torch.Tensor:
    return self.net(obs) if self.stage == "teacher" else self.net(obs["student"])

  def latent(self, obs) -> torch.Tensor:
    return self.net.encode(obs) if self.stage == "teacher" else self.net.latent(obs["student"])


# -- one episode per world, then the chain ---------------------------------------------------

@dataclasses.dataclass
class ChainRun:
  """Per-world record of a chain over n worlds (rows of the initial bank, in order)."""

  tasks: list[str]
  shape_id: np.ndarray
  start_qpos: np.ndarray
  last_qpos: np.ndarray
  """The state each world was in when it stopped: the end of the chain, or of the episode it failed in."""
  last_contacts: np.ndarray
  started: np.ndarray  # (k, n) bool: world started primitive i
  success: np.ndarray  # (k, n)
  terminated: np.ndarray  # (k, n)
  cause: np.ndarray  # (k, n) bits
  broken: np.ndarray  # (k, n)
  require_success: bool
  """Chains hand a world on only if its primitive succeeded; a single policy only needs to survive."""

  @property
  def survived(self) -> np.ndarray:
    last = self.success[-1] if self.require_success else (self.started[-1] & ~self.terminated[-1]
                                                           & ~self.broken[-1])
    return last & self.started[-1]

  @staticmethod
  def concat(runs: list["ChainRun"]) -> "ChainRun":
    first = runs[0]
    cat = {f.name: np.concatenate([getattr(r, f.name) for r in runs], axis=-1 if f.name in _STAGE_FIELDS else 0)
           for f in dataclasses.fields(ChainRun) if f.name not in ("tasks", "require_success")}
    return ChainRun(tasks=first.tasks, require_success=first.require_success, **cat)


_STAGE_FIELDS = ("started", "success", "terminated", "cause", "broken")


def run_chain(policies: list[PolicyFile], bank: Bank, device, seed: int, on_step=None, log=None) -> ChainRun:
  """Run the policies in sequence over the worlds of `bank` (world w = row w); see the module
  docstring. on_step(env, world_ids, ended_now) after every step; True stops the run."""
  from apricot import rollout
  from apricot.env import ApricotEnv

  n, k = len(bank), len(policies)
  stage = {f: np.zeros((k, n), dtype=np.int32 if f == "cause" else bool) for f in _STAGE_FIELDS}
  last_qpos, last_contacts = bank.qpos.astype(np.float64).copy(), bank.contacts.astype(np.int32).copy()
  ids, current, stopped = np.arange(n), bank, False
  for i, policy in enumerate(policies):
    if len(ids) == 0 or stopped:
      break
    if log:
      log(f"{policy.task}: {len(ids)} worlds, one episode each ...")
    env = ApricotEnv(policy.env_config(len(ids), device, seed), current, start_rows=np.arange(len(ids)))
    actor = Actor(policy, env)
    def hook(env, new, ids=ids):
      nonlocal stopped
      stopped = bool(on_step(env, ids, new))
      return stopped

    ep = rollout.first_episode(env, actor.act, hook if on_step is not None else None)
    stage["started"][i, ids] = True
    for f in ("success", "terminated", "cause", "broken"):
      stage[f][i, ids] = getattr(ep, f)
    last_qpos[ids], last_contacts[ids] = ep.qpos, ep.contacts
    keep = ep.success
    ids = ids[keep]
    current = Bank(qpos=ep.qpos[keep], qvel=ep.qvel[keep], ctrl=ep.ctrl[keep], shape_id=current.shape_id[keep],
                   friction=ep.friction[keep], contacts=ep.contacts[keep].astype(np.int8),
                   source=f"{policy.task}@{policy.path.name}")
  return ChainRun(tasks=[p.task for p in policies], shape_id=bank.shape_id.copy(), start_qpos=bank.qpos.copy(),
                  last_qpos=last_qpos, last_contacts=last_contacts, require_success=k > 1, **stage)


# -- validation and initial states -----------------------------------------------------------

def check_chain(policies: list[PolicyFile], has_bank: bool) -> None:
  """Each primitive must start from the previous one's final states (TaskSpec.initial_states)."""
  from apricot.task import get_task

  first = get_task(policies[0].task)
  if first.initial_states != "sim" and not has_bank:
    raise ApricotError(f"{first.name} starts from {first.initial_states}'s final states: put the "
                       f"{first.initial_states} checkpoint first in --chain, or pass --bank FILE")
  for prev, cur in zip(policies, policies[1:]):
    want = get_task(cur.task).initial_states
    if want != prev.task:
      origin = "the grasp bank" if want == "sim" else f"{want}'s final states"
      raise ApricotError(f"chain order: {cur.task} ({cur.path.name}) starts from {origin}, "
                         f"but it follows {prev.task} ({prev.path.name})")


def interleave(bank: Bank, ids: np.ndarray, per_shape: int) -> Bank:
  """Up to per_shape rows of each shape, ordered round-robin over the shapes."""
  rows = [np.flatnonzero(bank.shape_id == s)[:per_shape] for s in ids]
  order = [r[j] for j in range(per_shape) for r in rows if j < len(r)]
  return bank.select(np.array(order, dtype=np.int64))


def grasp_states(shape_set: str, per_shape: int, device, seed: int, batch: int, log=None) -> Bank:
  """per_shape held grasps of every shape of the set (SPEC §7's bank), generated in rounds of
  at most `batch` worlds until each shape has enough or the rounds run out; round-robin order."""
  ids = shape_ids(shape_set)
  found: list[Bank] = []
  have = np.zeros(len(ids), dtype=np.int64)
  rounds = 3 + math.ceil(1.5 * per_shape * len(ids) / max(batch, len(ids)))
  for r in range(rounds):
    need = int((per_shape - have).max())
    if need <= 0:
      break
    tries = max(1, min(math.ceil(1.25 * need) + 1, max(batch, len(ids)) // len(ids)))
    report = generate_bank(BankConfig(num_envs=tries * len(ids), device=device, seed=seed + 7919 * r,
                                      shape_set=shape_set))
    found.append(report.bank)
    have += report.kept
  if not found or sum(len(b) for b in found) == 0:
    raise ApricotError(f"no grasp of the {shape_set} shapes held; nothing to evaluate")
  merged = concat_banks(found, source="sim")
  short = [ALL_SHAPES[s].name for s, h in zip(ids, have) if h < per_shape]
  if short and log:
    log(f"note: fewer than {per_shape} held grasps for {', '.join(short)}; those shapes get fewer trials")
  return interleave(merged, ids, per_shape)


def bank_worlds(path: str, num_envs: int, seed: int, log=None) -> Bank:
  bank = load_bank(path)
  if bank.stage.any():
    raise ApricotError(f"{path} holds start states part-way through a crossing (apricot crossing-starts), which are "
                       "for training; evaluate on a bank of grasps")
  rows = np.random.default_rng(seed).permutation(len(bank))[:num_envs]
  if len(rows) < num_envs and log:
    log(f"note: {path} holds {len(bank)} states: evaluating {len(rows)} worlds")
  return bank.select(rows)


# -- the report ------------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def model_info():
  """(MjModel, tip site ids, object qpos address) of the scene, for host kinematics."""
  from apricot.scene import OBJECT_BODY, TIP_SITES, compile_scene

  _, mjm = compile_scene()
  body = mjm.body(OBJECT_BODY).id
  return mjm, np.array([mjm.site(s).id for s in TIP_SITES]), int(mjm.jnt_qposadr[mjm.body_jntadr[body]])


def chain_metric(run: ChainRun, cfg: HalfTurnConfig) -> tuple[np.ndarray, np.ndarray]:
  """(success, yaw error [rad]) per world: the half-turn test at the state it stopped in, and
  no termination (nor primitive failure, in a chain) on the way."""
  mjm, tips_sites, oq = model_info()
  tips = tips_in_object_frame(mjm, tips_sites, oq, run.last_qpos)
  q0, q1 = run.start_qpos[:, oq + 3:oq + 7], run.last_qpos[:, oq + 3:oq + 7]
  ok, err = half_turn_success(q0, q1, np.nan_to_num(tips), finger_touch(run.last_contacts), cfg)
  bad = ~np.all(np.isfinite(run.last_qpos), axis=1)
  err = np.where(bad, np.nan, err)
  return ok & run.survived & ~bad, err


def _rate(k, n):
  return float(k) / n if n else None


def summarize(run: ChainRun, metric: str, cfg: HalfTurnConfig, policies: list[PolicyFile], shapes=None) -> dict:
  n = len(run.shape_id)
  prims = []
  for i, p in enumerate(policies):
    st = run.started[i]
    causes = {c: int(((run.cause[i] & (1 << b)) != 0)[st].sum()) for b, c in enumerate(CAUSES)}
    causes["broken"] = int(run.broken[i][st].sum())
    causes["not_reached"] = int((st & ~run.terminated[i] & ~run.broken[i] & ~run.success[i]).sum())
    prims.append({"task": p.task, "checkpoint": str(p.path), "policy": p.stage, "started": int(st.sum()),
                  "succeeded": int(run.success[i][st].sum()), "success_rate": _rate(run.success[i][st].sum(), st.sum()),
                  "terminated": int(run.terminated[i][st].sum()), "causes": causes})
  report = {"tasks": run.tasks, "metric": metric, "worlds": n, "primitives": prims}
  if metric == "chain":
    ok, err = chain_metric(run, cfg)
    alive = run.survived
    failed_at = np.full(n, -1)
    for i in reversed(range(len(policies))):
      lost = run.started[i] & (~run.success[i] if run.require_success else (run.terminated[i] | run.broken[i]))
      failed_at[lost] = i
    deg = lambda x: float(np.degrees(np.nanmean(x))) if np.isfinite(x).any() else None  # noqa: E731
    report["chain"] = {"successes": int(ok.sum()), "rate": _rate(ok.sum(), n),
                       "target_yaw_deg": cfg.target_yaw_deg, "yaw_tolerance_deg": cfg.yaw_tolerance_deg,
                       "survived": int(alive.sum()), "mean_final_yaw_error_deg": deg(err),
                       "mean_final_yaw_error_survivors_deg": deg(err[alive])}
    report["per_world"] = {"shape": [ALL_SHAPES[s].name for s in run.shape_id], "success": ok.tolist(),
                           "failed_at": [run.tasks[i] if i >= 0 else None for i in failed_at],
                           "yaw_error_deg": [None if not np.isfinite(e) else round(float(np.degrees(e)), 3)
                                             for e in err]}
    judged = ok
  else:
    judged = run.success[0]
    report["per_world"] = {"shape": [ALL_SHAPES[s].name for s in run.shape_id], "success": judged.tolist()}
  report["per_shape"] = per_shape_table(run.shape_id, judged, shapes)
  return report


def per_shape_table(shape_id: np.ndarray, success: np.ndarray, ids=None) -> list[dict]:
  """Trials and successes per shape: the shapes present, or every shape of `ids` (0 trials: rate None)."""
  rows = []
  for s in (np.unique(shape_id) if ids is None else ids):
    sel = shape_id == s
    shape = ALL_SHAPES[s]
    rows.append({"shape": shape.name, "depth": shape.depth, "eps2": shape.eps2, "trials": int(sel.sum()),
                 "successes": int(success[sel].sum()), "rate": _rate(success[sel].sum(), sel.sum())})
  return rows


def format_report(report: dict) -> str:
  pct = lambda r: "  n/a" if r is None else f"{100 * r:5.1f}%"  # noqa: E731
  lines = [f"{'primitive':<14}{'policy':>8}{'started':>9}{'success':>9}{'rate':>8}  "
           + "".join(f"{c:>13}" for c in FAILURES)]
  for p in report["primitives"]:
    lines.append(f"{p['task']:<14}{p['policy']:>8}{p['started']:>9}{p['succeeded']:>9}{pct(p['success_rate']):>8}  "
                 + "".join(f"{p['causes'][c]:>13}" for c in FAILURES))
  if "chain" in report:
    c = report["chain"]
    fmt = lambda x: "n/a" if x is None else f"{x:.1f}°"  # noqa: E731
    lines.append(f"chain success (yaw {c['target_yaw_deg']:g}° ± {c['yaw_tolerance_deg']:g}°, initial grasp, "
                 f"no termination): {c['successes']}/{report['worlds']} ({pct(c['rate']).strip()}); "
                 f"mean final yaw error {fmt(c['mean_final_yaw_error_deg'])} over all worlds, "
                 f"{fmt(c['mean_final_yaw_error_survivors_deg'])} over the {c['survived']} that survived")
  lines.append(f"{'shape':<14}{'trials':>8}{'success':>9}{'rate':>8}")
  for r in report["per_shape"]:
    lines.append(f"{r['shape']:<14}{r['trials']:>8}{r['successes']:>9}{pct(r['rate']):>8}")
  return "\n".join(lines)


# -- the robustness grid files ---------------------------------------------------------------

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
  ax.set_title(title, fontsize=9)
  fig.colorbar(im, ax=ax, label="success rate")
  fig.tight_layout()
  return fig


def save_figure(fig, path: Path) -> None:
  atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))


def save_text(path: Path, text: str) -> None:
  atomic_write(path, lambda tmp: Path(tmp).write_text(text))


# -- the command -----------------------------------------------------------------------------

def _policies(args) -> list[PolicyFile]:
  from apricot.cli import UsageError

  if bool(args.chain) == bool(args.checkpoint):
    raise UsageError("give either --chain A.pt,B.pt,... or --checkpoint X.pt")
  paths = [s.strip() for s in args.chain.split(",")] if args.chain else [args.checkpoint]
  if any(not p for p in paths):
    raise UsageError(f"--chain needs comma-separated checkpoint files, got {args.chain!r}")
  return [load_policy(p) for p in paths]


def eval_setup(args, policies: list[PolicyFile]) -> tuple[Bank, str]:
  """The chain's initial worlds, after every input has been checked."""
  from apricot.cli import UsageError
  from apricot.sim import resolve_device

  if args.shapes not in SHAPE_SETS:
    raise UsageError(f"unknown shape set {args.shapes!r}; valid: {', '.join(SHAPE_SETS)}")
  check_chain(policies, args.bank is not None)
  device = resolve_device(args.device)
  if args.num_envs is None:
    args.num_envs = 4096 if device.startswith("cuda") else 64
  log = lambda s: print(s, flush=True)  # noqa: E731
  if args.bank:
    return bank_worlds(args.bank, args.num_envs, args.seed, log), "bank"
  ids = shape_ids(args.shapes)
  log(f"apricot eval: generating held grasps of the {args.shapes} shapes ...")
  bank = grasp_states(args.shapes, math.ceil(args.num_envs / len(ids)), args.device, args.seed, args.num_envs, log)
  return bank.select(np.arange(min(args.num_envs, len(bank)))), args.shapes


def _cmd_eval(args) -> None:
  from apricot.cli import UsageError

  policies = _policies(args)
  metric = args.metric or ("chain" if args.chain else "primitive")
  if metric == "primitive" and len(policies) > 1:
    raise UsageError("a --chain is judged by the chain metric; --metric primitive is for one --checkpoint")
  if args.grid:
    return _cmd_grid(args, policies, metric)
  if args.csv or args.png:
    raise UsageError("--csv and --png go with --grid")
  cfg = HalfTurnConfig(yaw_tolerance_deg=args.yaw_tolerance)
  bank, source = eval_setup(args, policies)
  print(f"apricot eval: {len(bank)} worlds ({source}), {' → '.join(p.task for p in policies)}, "
        f"metric {metric}", flush=True)
  run = run_chain(policies, bank, args.device, args.seed, log=lambda s: print(s, flush=True))
  report = summarize(run, metric, cfg, policies)
  report.update({"source": source, "seed": args.seed})
  print(format_report(report))
  if args.json:
    save_text(args.json, json.dumps(report, indent=1))
    print(f"wrote {args.json}")


def _cmd_grid(args, policies: list[PolicyFile], metric: str) -> None:
  from apricot.cli import UsageError
  from apricot.sim import resolve_device

  if args.bank:
    raise UsageError("--grid starts from generated grasps of the grid shapes; drop --bank")
  if args.csv is None or args.png is None:
    raise UsageError("--grid needs --csv FILE and --png FILE")
  check_chain(policies, False)
  device = resolve_device(args.device)
  batch = args.num_envs or (4096 if device.startswith("cuda") else 64)
  cfg = HalfTurnConfig(yaw_tolerance_deg=args.yaw_tolerance)
  log = lambda s: print(s, flush=True)  # noqa: E731
  log(f"apricot eval --grid: {args.per_shape} initial states for each of the {len(SHAPE_SETS['grid'])} grid shapes ...")
  bank = grasp_states("grid", args.per_shape, args.device, args.seed, batch, log)
  runs = []
  for c, start in enumerate(range(0, len(bank), batch)):
    rows = np.arange(start, min(start + batch, len(bank)))
    log(f"batch {c + 1}/{math.ceil(len(bank) / batch)}: worlds {rows[0]}..{rows[-1]}")
    runs.append(run_chain(policies, bank.select(rows), args.device, args.seed + c, log=log))
  report = summarize(ChainRun.concat(runs), metric, cfg, policies, shape_ids("grid"))
  report.update({"source": "grid", "seed": args.seed, "per_shape_requested": args.per_shape})
  print(format_report(report))
  what = "chain success" if metric == "chain" else f"{policies[0].task} success"
  names = " → ".join(f"{p.task} ({p.path.name})" for p in policies)
  fig = grid_figure(report["per_shape"], f"{what}, {args.per_shape} initial states per shape\n{names}")
  save_text(args.csv, grid_csv(report["per_shape"]))
  save_figure(fig, args.png)
  print(f"wrote {args.csv} and {args.png}")
  if args.json:
    save_text(args.json, json.dumps(report, indent=1))
    print(f"wrote {args.json}")


def add_start_args(p, num_envs_help: str) -> None:
  """The options `eval_setup` reads (initial states, seed) and the half-turn tolerance."""
  from apricot.cli import non_negative_int, positive_float, positive_int

  p.add_argument("--num-envs", type=positive_int, default=None, help=num_envs_help)
  p.add_argument("--shapes", default="train", help="shape set of the generated initial states: train or grid")
  p.add_argument("--bank", default=None, help="initial states of the first policy (.npz) instead of generated ones")
  p.add_argument("--yaw-tolerance", type=positive_float, default=HalfTurnConfig.yaw_tolerance_deg,
                 help="degrees around 180° that count as a half turn (default 15)")
  p.add_argument("--seed", type=non_negative_int, default=0)


def register(subparsers) -> None:
  from apricot.cli import _add_device, output_path, positive_int

  p = subparsers.add_parser(
    "eval", help="evaluate a policy or a chain A→B→C→D (success, grid, baselines)",
    description="Run the primitives in sequence in the same worlds, each from the previous one's final states. "
                "A world that terminates or misses its primitive's contact-state fails the chain and is not "
                "simulated further. Chain success: the object yawed 180° ± tolerance from the chain's start, "
                "the initial grasp (T on one face, I/M/R on the other, all touching, clockwise T, I, M, R) at "
                "the last step, no termination on the way.")
  p.add_argument("--chain", default=None, help="comma-separated checkpoints run in sequence in the same worlds")
  p.add_argument("--checkpoint", default=None, help="one policy checkpoint (a primitive or a baseline)")
  p.add_argument("--metric", choices=("primitive", "chain"), default=None,
                 help="primitive: the policy's own success; chain: the half-turn test (default for --chain)")
  add_start_args(p, "worlds (with --grid: worlds per batch); default 4096 on a GPU, 64 on the CPU")
  p.add_argument("--grid", action="store_true", help="robustness grid over the 30 grid shapes → CSV + PNG")
  p.add_argument("--per-shape", type=positive_int, default=1000, help="initial states per grid shape")
  p.add_argument("--csv", type=output_path, default=None, help="with --grid: the success table")
  p.add_argument("--png", type=output_path, default=None, help="with --grid: the heat map")
  p.add_argument("--json", type=output_path, default=None, help="write the full report as JSON")
  _add_device(p)
  p.set_defaults(run=_cmd_eval)

  from apricot import compare, tsne, usd_export

  compare.register(subparsers)
  tsne.register(subparsers)
  usd_export.register(subparsers)
