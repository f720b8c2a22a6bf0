"""Peak contacts and constraint rows per world, at the grasp and under exploring actions, to size
`nconmax`/`njmax` (SimConfig) so that overflow stays rare.

    python benchmarks/buffers.py --bank BANK.npz [--task primitive_a] [--num-envs 128] [--steps 100]
        [--checkpoint TEACHER.pt] [--device cpu]

Rolls the task's env out from the bank three ways — zero actions (holding the grasp), uniform
random actions in [−1, 1], and (with --checkpoint) the teacher's deterministic actions plus
Gaussian noise of std 0.5 — with buffers far larger than the defaults, and prints the largest
per-world contact count and constraint-row count seen in each, with the share of world-steps
that the default sizes would have overflowed.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from apricot.env.vec_env import ApricotEnv
from apricot.rl.checkpoint import load_checkpoint
from apricot.rl.policy import build_actor
from apricot.sim.bank import load_bank
from apricot.sim.worlds import SimConfig
from apricot.tasks import get_task

ROOMY = (96, 400)
"""nconmax, njmax of the measuring env: far above any peak, so that nothing overflows."""


def per_world(env) -> tuple[np.ndarray, np.ndarray]:
  d = env.sim.data
  nacon = min(int(d.nacon.numpy()[0]), d.naconmax)
  contacts = np.bincount(d.contact.worldid.numpy()[:nacon], minlength=env.num_envs)
  return contacts, env.sim.nefc.cpu().numpy().copy()


def measure(env, act, steps: int) -> dict:
  obs = env.get_observations()
  con, efc = [], []
  with torch.inference_mode():
    for _ in range(steps):
      obs, *_ = env.step(act(obs))
      c, e = per_world(env)
      con.append(c)
      efc.append(e)
  con, efc = np.stack(con), np.stack(efc)
  return {"peak_contacts": int(con.max()), "p999_contacts": float(np.quantile(con, 0.999)),
          "peak_rows": int(efc.max()), "p999_rows": float(np.quantile(efc, 0.999)),
          "over_default": float(((con > SimConfig.nconmax) | (efc > SimConfig.njmax)).mean())}


def main() -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--bank", required=True)
  ap.add_argument("--task", default="primitive_a")
  ap.add_argument("--num-envs", type=int, default=128)
  ap.add_argument("--steps", type=int, default=100)
  ap.add_argument("--checkpoint", default=None)
  ap.add_argument("--device", default=None)
  args = ap.parse_args()
  task, bank = get_task(args.task), load_bank(args.bank)
  sim = SimConfig(num_envs=args.num_envs, device=args.device, nconmax=ROOMY[0], njmax=ROOMY[1])
  gen = torch.Generator().manual_seed(0)
  modes = {"zero actions (holding)": lambda env: (lambda obs: torch.zeros(env.num_envs, env.num_actions,
                                                                           device=env.device)),
           "uniform random actions": lambda env: (lambda obs: (torch.rand(env.num_envs, env.num_actions,
                                                                          generator=gen) * 2 - 1).to(env.device))}
  if args.checkpoint:
    ckpt = load_checkpoint(args.checkpoint)

    def noisy_teacher(env):
      actor = build_actor(ckpt, env)
      return lambda obs: actor(obs) + 0.5 * torch.randn(env.num_envs, env.num_actions, device=env.device)

    modes["teacher + noise 0.5"] = noisy_teacher
  print(f"{args.task}, {args.num_envs} worlds x {args.steps} steps; defaults nconmax {SimConfig.nconmax}, "
        f"njmax {SimConfig.njmax}")
  for name, make in modes.items():
    env = ApricotEnv(task.env_config(sim), bank)
    r = measure(env, make(env), args.steps)
    print(f"{name:<26} contacts peak {r['peak_contacts']:>3} (99.9 % {r['p999_contacts']:.0f})   rows peak "
          f"{r['peak_rows']:>3} (99.9 % {r['p999_rows']:.0f})   world-steps over the defaults {100 * r['over_default']:.3f} %")


if __name__ == "__main__":
  main()
