"""The work of `apricot states`, `eval` and `tsne`, shared by their CLI modules and `apricot
pipeline`, so that the single commands and the pipeline's stages run the same code."""

from __future__ import annotations

import json
import math

import numpy as np

from apricot.errors import ApricotError
from apricot.eval.chain import ChainRun, format_report, run_chain, summarize
from apricot.eval.grid import grid_csv, grid_figure
from apricot.eval.halfturn import HalfTurnConfig
from apricot.eval.rollout import chain_bank
from apricot.eval.starts import grasp_states
from apricot.files import save_figure, save_text
from apricot.rl.checkpoint import load_checkpoint
from apricot.rl.policy import PolicyFile, load_policy
from apricot.rl.run import obtain_bank, report_holding_episode, report_holding_reward
from apricot.sim.bank import BankConfig, BankReport, format_report as format_bank_report, generate_bank, save_bank
from apricot.sim.shapes import ALL_SHAPES, SHAPE_SETS, shape_ids
from apricot.tasks import get_task
from apricot.tools.tsne import collect_latents, embed, start_bank, tsne_figure

GRASP_TASK = "primitive_a"
"""The task that starts from the grasp bank: its reward judges holding still at the grasps."""


def grasp_bank(out, num_envs: int, device, seed: int, shape_set: str = "train", control_iters: int = 50,
               log=print) -> BankReport:
  """`apricot states`: N noisy grasps settled and held; the ones that hold are written to `out`."""
  log(f"apricot states: settling {num_envs} noisy grasps ({shape_set} shapes), "
      f"then {control_iters} control steps of holding ...")
  report = generate_bank(BankConfig(num_envs=num_envs, device=device, seed=seed, shape_set=shape_set,
                                    control_iters=control_iters))
  log(format_bank_report(report))
  if len(report.bank) == 0:
    raise ApricotError("no grasp held; nothing written")
  save_bank(out, report.bank)
  log(f"wrote {len(report.bank)} states to {out} in {report.seconds:.1f} s")
  report_holding_reward(get_task(GRASP_TASK), report.bank, device, seed, log)
  report_holding_episode(get_task(GRASP_TASK), report.bank, device, seed, log)
  return report


class NoSuccess(ApricotError):
  """No episode of the policy succeeded: there are no final states to start the next task from."""

  def __init__(self, message: str, finals):
    super().__init__(message)
    self.finals = finals


def chained_bank(checkpoint, task: str, bank, out, num_envs: int, device, seed: int, log=print):
  """`apricot states --from-checkpoint`: the policy's successful final states from its own bank
  (`bank`, a file; generated grasps for primitive_a when None) are written to `out` as `task`'s
  bank. Returns (bank, the per-world episode ends); raises NoSuccess, writing nothing, when none
  succeeded."""
  source = get_task(load_checkpoint(checkpoint).get("task", ""))
  get_task(task)
  start = obtain_bank(source, bank, num_envs, device, seed, log=log)
  log(f"apricot states: rolling out {source.name} in {num_envs} worlds, one episode each ...")
  chained, finals = chain_bank(checkpoint, task, start, num_envs, device, seed)
  for sid in np.unique(finals.shape_id):
    sel = finals.shape_id == sid
    log(f"{ALL_SHAPES[sid].name:<14}{int(finals.success[sel].sum()):>8d}{int(sel.sum()):>8d}"
        f"{finals.success[sel].mean():>8.1%}")
  log(f"{source.name} succeeded in {int(finals.success.sum())} of {len(finals.success)} episodes")
  if len(chained) == 0:
    raise NoSuccess(f"no episode of {source.name} succeeded; nothing written", finals)
  save_bank(out, chained)
  log(f"wrote {len(chained)} states for {task} to {out}")
  report_holding_reward(get_task(task), chained, device, seed, log)
  report_holding_episode(get_task(task), chained, device, seed, log)
  return chained, finals


def chain_report(policies: list[PolicyFile], bank, source: str, device, seed: int, metric: str,
                 yaw_tolerance: float, json_path=None, log=print) -> dict:
  """`apricot eval`: the policies in sequence from the bank's worlds, judged by `metric`."""
  log(f"apricot eval: {len(bank)} worlds ({source}), {' → '.join(p.task for p in policies)}, metric {metric}")
  chain = run_chain(policies, bank, device, seed, log=log)
  report = summarize(chain, metric, HalfTurnConfig(yaw_tolerance_deg=yaw_tolerance), policies)
  report.update({"source": source, "seed": seed})
  log(format_report(report))
  if json_path:
    save_text(json_path, json.dumps(report, indent=1))
    log(f"wrote {json_path}")
  return report


def grid_report(policies: list[PolicyFile], per_shape: int, batch: int, device, seed: int, metric: str,
                yaw_tolerance: float, csv_path, png_path, json_path=None, log=print) -> dict:
  """`apricot eval --grid`: per_shape held grasps of every grid shape, in batches of `batch`
  worlds; the success table (CSV) and the depth × ε2 heat map (PNG), without the hand-over test
  (apricot eval's chains give it)."""
  log(f"apricot eval --grid: {per_shape} initial states for each of the {len(SHAPE_SETS['grid'])} grid shapes ...")
  bank = grasp_states("grid", per_shape, device, seed, batch, log)
  runs = []
  for c, start in enumerate(range(0, len(bank), batch)):
    rows = np.arange(start, min(start + batch, len(bank)))
    log(f"batch {c + 1}/{math.ceil(len(bank) / batch)}: worlds {rows[0]}..{rows[-1]}")
    runs.append(run_chain(policies, bank.select(rows), device, seed + c, log=log, lift_worlds=0))
  cfg = HalfTurnConfig(yaw_tolerance_deg=yaw_tolerance)
  report = summarize(ChainRun.concat(runs), metric, cfg, policies, shape_ids("grid"))
  report.update({"source": "grid", "seed": seed, "per_shape_requested": per_shape})
  log(format_report(report))
  what = "chain success" if metric == "chain" else f"{policies[0].task} success"
  names = " → ".join(f"{p.task} ({p.path.name})" for p in policies)
  fig = grid_figure(report["per_shape"], f"{what}, {per_shape} initial states per shape\n{names}")
  save_text(csv_path, grid_csv(report["per_shape"]))
  save_figure(fig, png_path)
  log(f"wrote {csv_path} and {png_path}")
  if json_path:
    save_text(json_path, json.dumps(report, indent=1))
    log(f"wrote {json_path}")
  return report


def tsne_png(checkpoint, bank, out, num_envs: int, iterations: int, perplexity: float, device, seed: int,
             log=print) -> int:
  """`apricot tsne`: the policy's latent over `iterations` control steps, embedded and coloured
  by shape, as a PNG; returns the number of latents."""
  policy = load_policy(checkpoint)
  starts = start_bank(policy, bank, num_envs, device, seed)
  log(f"apricot tsne: {num_envs} worlds of {policy.task} ({policy.stage}), {iterations} steps ...")
  z, sid = collect_latents(policy, starts, num_envs, iterations, device, seed)
  xy = embed(z, seed, perplexity)
  what = "z = tanh μ(h)" if policy.stage == "teacher" else "ẑ = φ(o)"
  save_figure(tsne_figure(xy, sid, f"t-SNE of {what}: {policy.task} ({policy.path.name}), {len(z)} samples"), out)
  log(f"wrote {out} ({len(z)} latents of {len(np.unique(sid))} shapes)")
  return len(z)
