"""`apricot eval`: does the skill work? Chained execution, the half-turn success metric, the
robustness grid (docs/design.md §8) and single-policy baselines under the same metric (docs/design.md §9).

Chaining: the worlds of a chain are numbered by the rows of the initial-state bank. Primitive
k+1 is built over a bank made of primitive k's final states of the worlds that succeeded, in
world order, with `start_rows = arange(survivors)`, so every surviving world continues exactly
where it stopped (pose, velocities, targets, contacts, shape and friction). A world that
terminates, blows up, or ends its episode without its primitive's desired contact-state fails
the chain there and is NOT simulated further; the surviving worlds go on. One policy alone
(`--checkpoint`, e.g. a baseline) under `--metric chain` runs one episode and is judged by the
same half-turn test, without any per-primitive success.

The hand-over: after each primitive that another starts from, up to HANDOVER_WORLDS of its successful
ends are given the hand-over test (apricot.rl.handover): held for one episode of the next primitive
with zero actions and its crossing finger colliding with nothing, the ones that end early are ends
the three other fingers cannot hold while that finger crosses.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from apricot.env.stats import CAUSES
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.eval import rollout
from apricot.eval.halfturn import (HALF_TURN_CHECKS, HalfTurnConfig, finger_touch, half_turn_checks, passes_all,
                                   tilt_between, tips_in_object_frame, yaw_between)
from apricot.kernels.contact_state import FINGER_NAMES
from apricot.rl.handover import HANDOVER_WORLDS, lifted_hold, next_task
from apricot.rl.policy import Actor, PolicyFile
from apricot.sim.bank import Bank
from apricot.sim.scene import OBJECT_BODY, TIP_SITES, compile_scene
from apricot.sim.shapes import ALL_SHAPES
from apricot.tasks import get_task


FAILURES = (*CAUSES, "broken", "not_reached")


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
  highest_stage: np.ndarray  # (k, n): the crossing finger's highest stage over the episode
  moved: np.ndarray  # (k, n, 4): the finger ended the episode on the other side of the mid-plane than it began
  handover_gap: np.ndarray  # (k, n): at the episode's end, lone_finger_gap for the next primitive's finger [m]
  lift_ended: np.ndarray  # (k, n): the hand-over test, 1 ended early, 0 held, NaN not tested
  pointing: np.ndarray  # (k, n, 4): mean pointing angles [rad] of T, I, M, R over the episode
  tilt: np.ndarray  # (k, n): the object's tilt [rad] from the chain's start at the end of the episode
  shift: np.ndarray  # (k, n): the object's distance [m] from where it was at the chain's start, then
  turn: np.ndarray  # (k, n): the object's yaw [rad] about the vertical from the primitive's own start to its end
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
    cat = {f.name: np.concatenate([getattr(r, f.name) for r in runs], axis=1 if f.name in _STAGE_FIELDS else 0)
           for f in dataclasses.fields(ChainRun) if f.name not in ("tasks", "require_success")}
    return ChainRun(tasks=first.tasks, require_success=first.require_success, **cat)


_STAGE_FIELDS = ("started", "success", "terminated", "cause", "broken", "highest_stage", "moved", "handover_gap",
                 "lift_ended", "pointing", "tilt", "shift", "turn")


def run_chain(policies: list[PolicyFile], bank: Bank, device, seed: int, on_step=None, log=None,
              lift_worlds: int = HANDOVER_WORLDS) -> ChainRun:
  """Run the policies in sequence over the worlds of `bank` (world w = row w); see the module
  docstring. on_step(env, world_ids, ended_now) after every step; True stops the run.
  lift_worlds: successful ends of each primitive given the hand-over test (0: none)."""
  n, k = len(bank), len(policies)
  stage = {f: np.zeros((k, n), dtype=np.int32 if f in ("cause", "highest_stage") else bool) for f in _STAGE_FIELDS}
  stage["pointing"], stage["moved"] = np.full((k, n, 4), np.nan), np.zeros((k, n, 4), dtype=bool)
  for f in ("tilt", "shift", "turn", "handover_gap", "lift_ended"):
    stage[f] = np.full((k, n), np.nan)
  mjm, tip_sites, oq = model_info()
  last_qpos, last_contacts = bank.qpos.astype(np.float64).copy(), bank.contacts.astype(np.int32).copy()
  ids, current, stopped = np.arange(n), bank, False
  start_tips = tips_in_object_frame(mjm, tip_sites, oq, bank.qpos.astype(np.float64))  # then each primitive's ends
  for i, policy in enumerate(policies):
    if len(ids) == 0 or stopped:
      break
    if log:
      log(f"{policy.task}: {len(ids)} worlds, one episode each; {policy.rules()} ...")
    env = ApricotEnv(policy.env_config(len(ids), device, seed), current, start_rows=np.arange(len(ids)))
    actor = Actor(policy, env)
    def hook(env, new, ids=ids):
      nonlocal stopped
      stopped = bool(on_step(env, ids, new))
      return stopped

    ep = rollout.first_episode(env, actor.act, hook if on_step is not None else None)
    stage["started"][i, ids] = True
    for f in ("success", "terminated", "cause", "broken", "highest_stage", "pointing"):
      stage[f][i, ids] = getattr(ep, f)
    last_qpos[ids], last_contacts[ids] = ep.qpos, ep.contacts
    start = bank.qpos[ids].astype(np.float64)
    stage["tilt"][i, ids] = tilt_between(start[:, oq + 3:oq + 7], ep.qpos[:, oq + 3:oq + 7])
    stage["shift"][i, ids] = np.linalg.norm(ep.qpos[:, oq:oq + 3] - start[:, oq:oq + 3], axis=1)
    stage["turn"][i, ids] = yaw_between(current.qpos[:, oq + 3:oq + 7].astype(np.float64), ep.qpos[:, oq + 3:oq + 7])
    end_tips = tips_in_object_frame(mjm, tip_sites, oq, ep.qpos.astype(np.float64))
    stage["moved"][i, ids] = _sides(start_tips) != _sides(end_tips)
    nxt = next_crossing_finger(policy.task)
    if nxt is not None:
      stage["handover_gap"][i, ids] = lone_finger_gap(end_tips, nxt)
    keep = ep.success
    ids, start_tips = ids[keep], end_tips[keep]
    current = Bank(qpos=ep.qpos[keep], qvel=ep.qvel[keep], ctrl=ep.ctrl[keep], shape_id=current.shape_id[keep],
                   friction=ep.friction[keep], contacts=ep.contacts[keep].astype(np.int8),
                   source=f"{policy.task}@{policy.path.name}")
    if nxt is not None and len(ids) and lift_worlds > 0 and not stopped:
      m = min(lift_worlds, len(ids))
      stage["lift_ended"][i, ids[:m]] = lifted_hold(policy.task, current.select(np.arange(m)), device, seed)
  return ChainRun(tasks=[p.task for p in policies], shape_id=bank.shape_id.copy(), start_qpos=bank.qpos.copy(),
                  last_qpos=last_qpos, last_contacts=last_contacts, require_success=k > 1, **stage)


def check_chain(policies: list[PolicyFile], has_bank: bool) -> None:
  """Each primitive must start from the previous one's final states (TaskSpec.initial_states)."""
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


# -- the report ------------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def model_info():
  """(MjModel, tip site ids, object qpos address) of the scene, for host kinematics."""
  _, mjm = compile_scene()
  body = mjm.body(OBJECT_BODY).id
  return mjm, np.array([mjm.site(s).id for s in TIP_SITES]), int(mjm.jnt_qposadr[mjm.body_jntadr[body]])


def tip_sides(qpos: np.ndarray) -> np.ndarray:
  """(n, 4) the side of the object's mid-plane each fingertip is on, +1 or -1 (contact_state's side;
  0 for a state that blew up)."""
  mjm, tip_sites, oq = model_info()
  return _sides(tips_in_object_frame(mjm, tip_sites, oq, np.asarray(qpos, np.float64)))


def _sides(tips: np.ndarray) -> np.ndarray:
  x = tips[..., 0]
  return np.where(np.isfinite(x), np.where(x >= 0.0, 1, -1), 0)


def next_crossing_finger(task: str) -> int | None:
  """The crossing finger of the primitive that starts from task's final states (None: none does)."""
  nxt = next_task(task)
  return None if nxt is None else nxt.crossing_finger


def lone_finger_gap(tips: np.ndarray, lifted: int) -> np.ndarray:
  """(n,) [m] with finger `lifted` off the object (object-frame tips (n, 4, 3)): how far, along the
  object's long axis, the one of the three others alone on its side of the mid-plane lies outside
  the span of the two opposite it (r_span's g_L without its centre term); NaN where the three are
  on one side. A lone finger beyond that span turns the object about the nearer of the two."""
  stay = [f for f in range(4) if f != lifted]
  sides, y = _sides(tips), tips[..., 1]
  out = np.full(len(tips), np.nan)
  for w in range(len(tips)):
    mine = [f for f in stay if sides[w, f] == sides[w, lifted]]
    theirs = [f for f in stay if f not in mine]
    lone = mine if len(mine) == 1 else theirs if len(theirs) == 1 else []
    if lone and sides[w, lifted] != 0:
      pair = y[w, [f for f in stay if f != lone[0]]]
      out[w] = max(y[w, lone[0]] - pair.max(), pair.min() - y[w, lone[0]], 0.0)
  return out


def chain_metric(run: ChainRun, cfg: HalfTurnConfig) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
  """(success, yaw error [rad], {check: passed}) per world: the half-turn test at the state it
  stopped in, and no termination (nor primitive failure, in a chain) on the way."""
  mjm, tips_sites, oq = model_info()
  tips = tips_in_object_frame(mjm, tips_sites, oq, run.last_qpos)
  q0, q1 = run.start_qpos[:, oq + 3:oq + 7], run.last_qpos[:, oq + 3:oq + 7]
  checks, err = half_turn_checks(q0, q1, np.nan_to_num(tips), finger_touch(run.last_contacts), cfg,
                                 run.start_qpos[:, oq:oq + 3], run.last_qpos[:, oq:oq + 3])
  bad = ~np.all(np.isfinite(run.last_qpos), axis=1)
  err = np.where(bad, np.nan, err)
  return passes_all(checks) & run.survived & ~bad, err, checks


def _rate(k, n):
  return float(k) / n if n else None


def summarize(run: ChainRun, metric: str, cfg: HalfTurnConfig, policies: list[PolicyFile], shapes=None) -> dict:
  n = len(run.shape_id)
  prims = []
  for i, p in enumerate(policies):
    st = run.started[i]
    causes = {c: int(((run.cause[i] & (1 << b)) != 0)[st].sum()) for b, c in enumerate(CAUSES)}
    causes["broken"] = int(run.broken[i][st].sum())
    missed = st & ~run.terminated[i] & ~run.broken[i] & ~run.success[i]
    causes["not_reached"] = int(missed.sum())
    crossing_finger = get_task(p.task).crossing_finger
    crossing = crossing_finger is not None
    # where the desired contact-state was missed because another finger went round to the other side
    moved = ({FINGER_NAMES[g]: int((missed & run.moved[i][:, g]).sum()) for g in range(4) if g != crossing_finger}
             if crossing else None)
    prims.append({"task": p.task, "checkpoint": str(p.path), "policy": p.stage, "started": int(st.sum()),
                  "succeeded": int(run.success[i][st].sum()), "success_rate": _rate(run.success[i][st].sum(), st.sum()),
                  "terminated": int(run.terminated[i][st].sum()), "causes": causes,
                  "mean_highest_stage": float(run.highest_stage[i][st].mean()) if crossing and st.any() else None,
                  "not_reached_moved": moved,
                  "pointing_deg": ({f: float(np.degrees(np.nanmean(run.pointing[i][st, j])))
                                    for j, f in enumerate("TIMR")} if st.any() else None),
                  **_drift(run, i, run.success[i] & st), **_handover(run, i, run.success[i] & st, p.task)})
  report = {"tasks": run.tasks, "metric": metric, "worlds": n, "primitives": prims}
  if metric == "chain":
    ok, err, checks = chain_metric(run, cfg)
    alive = run.survived
    failed_at = np.full(n, -1)
    for i in reversed(range(len(policies))):
      lost = run.started[i] & (~run.success[i] if run.require_success else (run.terminated[i] | run.broken[i]))
      failed_at[lost] = i
    deg = lambda x: float(np.degrees(np.nanmean(x))) if np.isfinite(x).any() else None  # noqa: E731
    report["chain"] = {"successes": int(ok.sum()), "rate": _rate(ok.sum(), n),
                       "target_yaw_deg": cfg.target_yaw_deg, "yaw_tolerance_deg": cfg.yaw_tolerance_deg,
                       "max_tilt_deg": cfg.max_tilt_deg, "max_shift_mm": 1000 * cfg.max_shift_m,
                       "survived": int(alive.sum()), "mean_final_yaw_error_deg": deg(err),
                       "mean_final_yaw_error_survivors_deg": deg(err[alive]),
                       "survivors_failing": {c: int((alive & ~checks[c]).sum()) for c in HALF_TURN_CHECKS}}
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


def _drift(run: ChainRun, i: int, sel: np.ndarray) -> dict:
  """Mean tilt [deg] and shift [mm] from the chain's start at the end of primitive i, and the mean
  turn [deg] about the vertical from the primitive's own start, over `sel`."""
  if not sel.any():
    return {"mean_tilt_deg": None, "mean_shift_mm": None, "mean_turn_deg": None}
  return {"mean_tilt_deg": float(np.degrees(run.tilt[i][sel].mean())),
          "mean_shift_mm": float(1000 * run.shift[i][sel].mean()),
          "mean_turn_deg": float(np.degrees(run.turn[i][sel].mean()))}


def _handover(run: ChainRun, i: int, sel: np.ndarray, task: str) -> dict:
  """Over `sel`, at the end of primitive i, the lone finger's mean gap [mm] (lone_finger_gap) once
  the next primitive's finger lifts, and per object depth [mm]; the hand-over test's counts."""
  nxt = next_crossing_finger(task)
  none = {"handover_finger": None, "handover_gap_mm": None, "handover_gap_mm_by_depth": None, "handover_lift": None}
  if nxt is None or not sel.any():
    return none
  depth = np.array([round(1000 * ALL_SHAPES[s].depth, 1) for s in run.shape_id])
  gap, lift = run.handover_gap[i], run.lift_ended[i]
  placed, tested = sel & np.isfinite(gap), sel & np.isfinite(lift)
  out = {**none, "handover_finger": FINGER_NAMES[nxt]}
  if placed.any():
    out["handover_gap_mm"] = float(1000 * gap[placed].mean())
    out["handover_gap_mm_by_depth"] = {f"{d:g}": float(1000 * gap[placed & (depth == d)].mean())
                                       for d in np.unique(depth[placed])}
  if tested.any():
    out["handover_lift"] = {"tested": int(tested.sum()), "ended": int((lift[tested] > 0).sum()),
                            "by_depth": {f"{d:g}": [int((lift[tested & (depth == d)] > 0).sum()),
                                                    int((tested & (depth == d)).sum())]
                                         for d in np.unique(depth[tested])}}
  return out


def handover_words(p: dict) -> str:
  """The hand-over test of a primitive's report, in words."""
  h = p["handover_lift"]
  return (f"held with {p['handover_finger']} lifted (zero actions, colliding with nothing), {h['ended']} of "
          f"{h['tested']} of their ends end early (by depth "
          + ", ".join(f"{d} mm {e}/{n}" for d, (e, n) in h["by_depth"].items()) + ")")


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
  for p in report["primitives"]:
    extra = []
    if p.get("mean_highest_stage") is not None:
      extra.append(f"mean highest stage {p['mean_highest_stage']:.2f} (0 not crossed, 1 over the top, 2 far side, "
                   "3 attached)")
    if p.get("not_reached_moved") and any(p["not_reached_moved"].values()):
      extra.append(f"of the {p['causes']['not_reached']} not reached, on the other side of the mid-plane than they "
                   "began (not the desired contact-state): "
                   + ", ".join(f"{f} {k}" for f, k in p["not_reached_moved"].items() if k))
    if p.get("mean_tilt_deg") is not None:
      extra.append(f"its successes turn the object {p['mean_turn_deg']:+.1f}° about the vertical and end with it "
                   f"{p['mean_tilt_deg']:.1f}° tilted and {p['mean_shift_mm']:.1f} mm shifted from the worlds' "
                   "first start")
    if p.get("handover_gap_mm") is not None:
      extra.append(f"with {p['handover_finger']} lifted, the lone finger of their ends lies {p['handover_gap_mm']:.1f} "
                   "mm outside the span of the two opposite it (mean; by depth "
                   + ", ".join(f"{d} mm {g:.1f}" for d, g in p["handover_gap_mm_by_depth"].items()) + ")")
    if p.get("handover_lift"):
      extra.append(handover_words(p))
    if p.get("pointing_deg"):
      extra.append("mean pointing angles from the object's −z over the episodes: "
                   + ", ".join(f"{f} {v:.1f}°" for f, v in p["pointing_deg"].items()))
    if extra:
      lines.append(f"{p['task']}: " + "; ".join(extra))
  if "chain" in report:
    c = report["chain"]
    fmt = lambda x: "n/a" if x is None else f"{x:.1f}°"  # noqa: E731
    lines.append(f"chain success (yaw {c['target_yaw_deg']:g}° ± {c['yaw_tolerance_deg']:g}°, tilt ≤ "
                 f"{c['max_tilt_deg']:g}°, shift ≤ {c['max_shift_mm']:g} mm, initial grasp, no termination): {c['successes']}/{report['worlds']} ({pct(c['rate']).strip()}); "
                 f"mean final yaw error {fmt(c['mean_final_yaw_error_deg'])} over all worlds, "
                 f"{fmt(c['mean_final_yaw_error_survivors_deg'])} over the {c['survived']} that survived")
    if c.get("survivors_failing"):
      lines.append("of those that survived, failing the test's parts: "
                   + ", ".join(f"{k} {v}" for k, v in c["survivors_failing"].items()))
  lines.append(f"{'shape':<14}{'trials':>8}{'success':>9}{'rate':>8}")
  for r in report["per_shape"]:
    lines.append(f"{r['shape']:<14}{r['trials']:>8}{r['successes']:>9}{pct(r['rate']):>8}")
  return "\n".join(lines)
