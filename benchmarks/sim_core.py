"""Simulation-core figures on one GPU, all in one process run:

1. an initial-state bank at scale (keep rate per shape),
2. stability: random Δq actions from held grasps (default 1,024 worlds × 2,000 control steps),
3. raw MuJoCo-Warp `mjwarp-testspeed` on the scene MJCF (keyframe = a held grasp), with
   --measure_alloc for contacts/constraints per world,
4. apricot's captured control step (6 physics steps + contact flags) at the same world count,
   with ncon/nefc mean and p95 and GPU memory.

    python benchmarks/sim_core.py --out-dir OUT [--num-envs 32768]

Writes OUT/sim_core.json and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
import warp as wp

from apricot.sim.bank import BankConfig, format_report, generate_bank, save_bank
from apricot.sim.scene import write_scene_xml
from apricot.sim.stability import random_action_rollout
from apricot.sim.worlds import DeviceBank, Sim, SimConfig


def main() -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("--out-dir", type=Path, required=True)
  ap.add_argument("--num-envs", type=int, default=32768)
  ap.add_argument("--bank-envs", type=int, default=8192)
  ap.add_argument("--stability-envs", type=int, default=1024)
  ap.add_argument("--stability-steps", type=int, default=2000)
  ap.add_argument("--steps", type=int, default=200, help="timed control steps")
  ap.add_argument("--testspeed-steps", type=int, default=600)
  args = ap.parse_args()
  args.out_dir.mkdir(parents=True, exist_ok=True)


  out: dict = {"device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu",
               "date": time.strftime("%Y-%m-%d"), "warp": wp.__version__}
  t = time.time()
  report = generate_bank(BankConfig(num_envs=args.bank_envs, seed=0))
  print(format_report(report), flush=True)
  bank = report.bank
  save_bank(args.out_dir / "bank.npz", bank)
  out["bank"] = {"worlds": args.bank_envs, "kept": int(report.kept.sum()), "seconds": time.time() - t,
                 "rate_per_shape": {str(s): float(k / max(n, 1)) for s, k, n in zip(report.shapes, report.kept, report.tried)}}

  stab = random_action_rollout(bank, num_envs=args.stability_envs, steps=args.stability_steps, seed=0)
  print(f"stability: {stab}", flush=True)
  out["stability"] = stab.__dict__

  # raw MuJoCo-Warp through its own benchmark tool, on the scene MJCF with a held grasp
  scene = args.out_dir / "scene.xml"
  write_scene_xml(scene, keyframe=(bank.qpos[0].astype(np.float64), bank.ctrl[0].astype(np.float64)))
  cmd = [sys.executable, "-m", "mujoco_warp.testspeed", str(scene), f"--nworld={args.num_envs}", f"--nstep={args.testspeed_steps}",
         "--nconmax=40", "--njmax=200", "--measure_alloc", "--memory", "--noise_std=0.0",
         "--overflow_behavior=continue"]
  proc = subprocess.run(cmd, capture_output=True, text=True)
  print(proc.stdout[-6000:], proc.stderr[-3000:], flush=True)
  out["testspeed"] = {"cmd": " ".join(cmd), "stdout": proc.stdout[-8000:], "rc": proc.returncode}

  # apricot's control step, graph-captured
  n = args.num_envs
  rng = np.random.default_rng(0)
  rows = rng.integers(0, len(bank), n)
  sim = Sim(SimConfig(num_envs=n, seed=0), world_shapes=bank.shape_id[rows], world_friction=bank.friction[rows])
  states = DeviceBank.from_numpy(bank.qpos[rows], bank.qvel[rows], bank.ctrl[rows], sim.device)
  dev = sim.torch_device
  sim.reset(torch.ones(n, dtype=torch.int32, device=dev), torch.arange(n, dtype=torch.int32, device=dev), states)
  for _ in range(10):
    sim.step()
  sim.synchronize()
  nacon, nefc = [], []
  for _ in range(50):
    sim.step()
    nacon.append(sim.nacon.clone())
    nefc.append(sim.nefc.clone())
  sim.synchronize()
  ncon_world = torch.stack(nacon).float().cpu().numpy() / n
  nefc_all = torch.stack(nefc).float().cpu().numpy().ravel()
  sim.synchronize()
  t0 = time.perf_counter()
  for _ in range(args.steps):
    sim.step()
  sim.synchronize()
  sec = time.perf_counter() - t0
  free, total = torch.cuda.mem_get_info() if torch.cuda.is_available() else (0, 0)
  out["apricot_step"] = {
    "worlds": n, "control_steps_per_s": n * args.steps / sec, "physics_steps_per_s": n * args.steps * 6 / sec,
    "ms_per_control_step": 1000 * sec / args.steps, "ncon_per_world_mean": float(ncon_world.mean()),
    "nefc_mean": float(nefc_all.mean()), "nefc_p95": float(np.percentile(nefc_all, 95)),
    "nefc_max": float(nefc_all.max()), "overflow_worlds": int((sim.overflow != 0).sum()),
    "gpu_memory_used_gib": (total - free) / 2**30,
  }
  print(json.dumps(out["apricot_step"], indent=1), flush=True)
  (args.out_dir / "sim_core.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
  sys.exit(main())
