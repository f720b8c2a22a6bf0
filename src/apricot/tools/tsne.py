"""`apricot tsne`: does the latent know the shape? t-SNE of z_t over a rollout, coloured by shape.

The paper's Fig. 7 caption speaks of six objects; we show the nine training shapes (depth {0.02,
0.0275, 0.035} × ε2 {≃0, 0.5, 1}, the 'train' shape set), as docs/design.md §8 explains.
A teacher contributes z_t = tanh μ(h_t) (what it acts on); a student its ẑ_t = φ(o_{t−29:t}).
Every world contributes its latent at every control step, episodes restarting as they end.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.eval.starts import grasp_states
from apricot.rl.policy import Actor
from apricot.sim.bank import load_bank
from apricot.sim.shapes import ALL_SHAPES, shape_ids
from apricot.tasks import get_task


TSNE_SHAPE_SET = "train"


def collect_latents(policy, bank, num_envs: int, iterations: int, device, seed: int):
  """(latents (iterations·n, d), shape id per row) with worlds spread round-robin over the
  shapes of the bank."""
  env = ApricotEnv(policy.env_config(num_envs, device, seed), bank)
  actor = Actor(policy, env)
  obs, out = env.get_observations(), []
  with torch.inference_mode():
    for _ in range(iterations):
      out.append(actor.latent(obs).cpu())
      obs, _, _, _ = env.step(actor.act(obs))
  z = torch.cat(out).numpy()
  return z, np.tile(env.sim.world_shapes, iterations)


def embed(z: np.ndarray, seed: int, perplexity: float = 30.0) -> np.ndarray:
  """2-D t-SNE (perplexity capped below a third of the points, as sklearn requires < n).
  One OpenMP thread: torch and sklearn each bring a libgomp, and the two runtimes spinning
  against each other made the fit several times slower than single-threaded."""
  from sklearn.manifold import TSNE
  from threadpoolctl import threadpool_limits

  if len(z) < 4:
    raise ApricotError(f"t-SNE needs at least 4 latent samples, got {len(z)}: raise --iterations or --num-envs")
  perplexity = min(perplexity, (len(z) - 1) / 3)
  with threadpool_limits(1, user_api="openmp"):
    return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(z)


def tsne_figure(xy: np.ndarray, shape_id: np.ndarray, title: str):
  from matplotlib import colormaps
  from matplotlib.figure import Figure

  fig = Figure(figsize=(7.5, 6))
  ax = fig.add_subplot()
  colours = colormaps["tab10"]
  for k, s in enumerate(np.unique(shape_id)):
    sel = shape_id == s
    shape = ALL_SHAPES[s]
    ax.scatter(xy[sel, 0], xy[sel, 1], s=6, color=colours(k % 10), alpha=0.7,
               label=f"depth {1000 * shape.depth:g} mm, ε2 {shape.eps2:g}")
  ax.set_xticks([])
  ax.set_yticks([])
  ax.set_title(title, fontsize=9)
  ax.legend(fontsize=7, markerscale=2.5, loc="best")
  fig.tight_layout()
  return fig


def start_bank(policy, path, num_envs: int, device, seed: int):
  """Held grasps of the t-SNE shapes, or the given bank's states of those shapes."""
  ids = shape_ids(TSNE_SHAPE_SET)
  if path is None:
    task = get_task(policy.task)
    if task.initial_states != "sim":
      raise ApricotError(f"{task.name} starts from {task.initial_states}'s final states: pass them as --bank FILE")
    return grasp_states(TSNE_SHAPE_SET, math.ceil(num_envs / len(ids)), device, seed, num_envs)
  bank = load_bank(path)
  rows = np.flatnonzero(np.isin(bank.shape_id, ids))
  if len(rows) == 0:
    raise ApricotError(f"{path} holds no state of the {TSNE_SHAPE_SET} shapes")
  return bank.select(rows)
