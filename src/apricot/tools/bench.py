"""`apricot bench`: env-step throughput measured side by side with raw MuJoCo-Warp, in one
process, on the same Model/Data and the same number of worlds.

For each world count one ApricotEnv is built and every figure is taken over its own buffers:
  raw        mujoco_warp.step × decimation, captured in its own graph: the baseline, no apricot code
  env.step   the rsl-rl VecEnv step with fixed zero actions: the env's captured graph plus the torch
             work around it (action copy, output clones, episode statistics, the TensorDict)
  env graph  the env's captured graph alone
  parts      the env's public phases, each captured in its own graph and timed separately, so
             they add up to about the env graph, not exactly: physics (substeps, contact flags,
             kinematics), task kernels (apply actions; contact state, reward) and
             episode + reset + observations
  policy     the task's actor forward on the env's observations (inference mode)
  env noisy  env.step under the initial policy's own noisy actions (its mean plus Gaussian noise
             of the actor's initial std, fresh each step), after the zero-action rounds: the load
             that training's collection sees, as the hand moves and touches
  train      rsl-rl iterations (collection + PPO update) with the task's config, in samples/s
Zero actions keep every world's joint targets where the bank put them, as the raw baseline keeps
its ctrl: both run the same physics workload. Times are medians over repeats of back-to-back
replays between device synchronisations (wp.synchronize_device also waits for torch's work);
the raw and env replays are interleaved round by round so both see the same drift of the states.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import io
import json
import os
import statistics
import time
from pathlib import Path

import mujoco_warp as mjw
import torch
import warp as wp

from apricot.env.overrides import apply_to_task
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.files import atomic_write
from apricot.rl.checkpoint import versions
from apricot.rl.precision import set_matmul
from apricot.rl.train import ApricotRunner, task_ppo_config
from apricot.sim.bank import BankConfig, generate_bank, load_bank
from apricot.sim.worlds import SimConfig, resolve_device
from apricot.tasks import get_task

FORMAT = "apricot-bench"
VERSION = 1
DEFAULT_SIZES = {"cuda": (1024, 4096, 16384, 32768), "cpu": (16, 64)}
DEFAULT_STEPS = {"cuda": 50, "cpu": 5}
DEFAULT_REPEATS = {"cuda": 5, "cpu": 3}
DEFAULT_TRAIN_ITERATIONS = {"cuda": 5, "cpu": 2}
BANK_WORLDS = (64, 1024)
"""A generated bank settles at least this many grasps (every training shape present), at most this many."""
STEP_PARTS = ("raw", "env_step", "env_graph", "physics", "task_kernels", "episode")
THROUGHPUT_COLUMNS = ("worlds", "raw control-steps/s", "env control-steps/s", "env physics-steps/s", "env/raw",
                      "env noisy steps/s", "policy samples/s", "train samples/s", "train/env", "train/env noisy",
                      "memory GiB")
BREAKDOWN_COLUMNS = ("worlds", "raw", "env.step", "env graph", "physics", "task kernels", "episode+reset+obs",
                     "policy", "contacts/world raw|env")
ITERATION_COLUMNS = ("worlds", "samples", "iteration", "collection", "update")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
  task: str = "primitive_c"
  sizes: tuple[int, ...] | None = None
  """World counts, run in increasing order (default by device kind)."""
  device: str | None = None
  steps: int | None = None
  """Control steps replayed back to back per timed repeat."""
  repeats: int | None = None
  train_iterations: int | None = None
  """Timed PPO iterations, after one untimed warm-up iteration."""
  bank: str | None = None
  seed: int = 0
  overrides: tuple[str, ...] = ()
  """`--set KEY=VALUE` changes to the task (PPO config, reward, episode length), as for train."""
  matmul: str = "tf32"
  """Float32 matmul precision of the policy and PPO update on a GPU, as for train."""

  def resolved(self, device: str) -> "BenchConfig":
    """Defaults filled in for the device kind: the CPU ones finish in about a minute."""
    kind = "cuda" if device.startswith("cuda") else "cpu"
    return dataclasses.replace(
      self, device=device, sizes=tuple(sorted(set(self.sizes or DEFAULT_SIZES[kind]))),
      steps=self.steps or DEFAULT_STEPS[kind], repeats=self.repeats or DEFAULT_REPEATS[kind],
      train_iterations=self.train_iterations or DEFAULT_TRAIN_ITERATIONS[kind])


# -- timing -----------------------------------------------------------------------------


def _seconds(device: str, fn, calls: int) -> float:
  """Wall time of `calls` back-to-back calls, from an idle device to an idle device."""
  wp.synchronize_device(device)
  start = time.perf_counter()
  for _ in range(calls):
    fn()
  wp.synchronize_device(device)
  return time.perf_counter() - start


def capture(device: str, launch):
  """Run `launch` once (compiling its kernels), then capture it as a graph of its own."""
  with wp.ScopedDevice(device):
    launch()
    with wp.ScopedCapture() as cap:
      launch()
  return cap.graph


def replay(graph):
  return lambda: wp.capture_launch(graph)


# -- what each graph holds --------------------------------------------------------------


def raw_physics(sim) -> None:
  """The baseline: MuJoCo-Warp's own step, decimation times, on the env's Model/Data."""
  for _ in range(sim.cfg.decimation):
    mjw.step(sim.model, sim.data)


def task_kernels(env) -> None:
  """The env's task-kernel phases: actions → targets, then contact state, reward, termination."""
  env.apply_actions()
  env.task()


def part_graphs(env) -> dict:
  """One graph per timed part, each over the env's own Model/Data."""
  dev = env.sim.device
  return {"raw": capture(dev, lambda: raw_physics(env.sim)), "physics": capture(dev, env.physics),
          "task_kernels": capture(dev, lambda: task_kernels(env)), "episode": capture(dev, env.episode)}


def time_step_parts(env, steps: int, repeats: int) -> tuple[dict, dict]:
  """Seconds per control step of every part in every repeat, and the contacts per world seen
  after the raw and env rounds (to show both ran the same workload)."""
  sim, n = env.sim, env.num_envs
  actions = torch.zeros(n, env.num_actions, device=env.device)
  env.step(actions)  # captures the env graph
  graphs = part_graphs(env)
  calls = {"raw": replay(graphs["raw"]), "env_step": lambda: env.step(actions), "env_graph": env.launch_step,
           "physics": replay(graphs["physics"]), "task_kernels": replay(graphs["task_kernels"]),
           "episode": replay(graphs["episode"])}
  for fn in calls.values():  # warm-up: graph instantiation, clocks, caches
    for _ in range(max(2, steps // 5)):
      fn()
  seconds = {name: [] for name in calls}
  contacts = {"raw": [], "env_step": []}
  for _ in range(repeats):
    for name, fn in calls.items():
      seconds[name].append(_seconds(sim.device, fn, steps) / steps)
      if name in contacts:
        contacts[name].append(sim.nacon.item() / n)
  return seconds, {name: statistics.fmean(c) for name, c in contacts.items()}


def time_policy(policy, env, steps: int, repeats: int) -> list[float]:
  """Seconds of one actor forward over all worlds' observations, per repeat."""
  obs = env.get_observations()
  with torch.inference_mode():
    fn = lambda: policy(obs)  # noqa: E731
    fn()
    return [_seconds(env.sim.device, fn, steps) / steps for _ in range(repeats)]


def time_noisy_steps(env, policy, std: float, steps: int, repeats: int) -> list[float]:
  """Seconds of one env.step under the initial policy's own noisy actions (its mean on the
  current observations plus Gaussian noise of the actor's initial std, fresh every step): the
  hand moves and touches as in the first iterations of training, the load collection sees."""
  gen = torch.Generator(device=env.device).manual_seed(0)
  with torch.inference_mode():
    mean = policy(env.get_observations())
  noise = [mean + std * torch.randn(mean.shape, generator=gen, device=env.device) for _ in range(steps)]
  calls = iter(range(10**9))
  fn = lambda: env.step(noise[next(calls) % steps])  # noqa: E731
  for _ in range(max(2, steps // 5)):
    fn()
  return [_seconds(env.sim.device, fn, steps) / steps for _ in range(repeats)]


def time_training(runner, device: str, iterations: int) -> tuple[list[float], list[tuple[float, float]]]:
  """Seconds of each PPO iteration (collection + update), after one untimed warm-up, and
  rsl-rl's own split of each into collection and update seconds."""
  runner.learn(num_learning_iterations=1)
  total, split = [], []
  for _ in range(iterations):
    total.append(_seconds(device, lambda: runner.learn(num_learning_iterations=1), 1))
    split.append(runner.iteration_split)
  return total, split


def make_runner(env, task, seed: int):
  """rsl-rl's runner with the task's PPO config; log_dir=None writes nothing."""
  torch.manual_seed(seed)
  with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints both models at construction
    return ApricotRunner(env, task_ppo_config(task, env), task, {"task": task.name, "bench": True}, log_dir=None,
                         device=str(env.device))


# -- memory -----------------------------------------------------------------------------


def release_memory(device: str) -> None:
  """Return what earlier sizes freed to the device, so each size's memory is its own."""
  gc.collect()
  if not device.startswith("cuda"):
    return
  torch.cuda.empty_cache()
  if wp.is_mempool_enabled(device):
    keep = wp.get_mempool_release_threshold(device)
    wp.set_mempool_release_threshold(device, 0)
    wp.synchronize_device(device)  # the pool trims itself at a synchronisation
    wp.set_mempool_release_threshold(device, keep)


def memory_in_use(device: str) -> dict | None:
  """GiB in use on the device (all of it: CUDA context, torch, warp); None on the CPU."""
  if not device.startswith("cuda"):
    return None
  free, total = torch.cuda.mem_get_info(torch.device(device))
  out = {"device_used_gib": (total - free) / 2**30, "torch_reserved_gib": torch.cuda.memory_reserved() / 2**30}
  if wp.is_mempool_enabled(device):
    out["warp_pool_used_gib"] = wp.get_mempool_used_mem_current(device) / 2**30
  return out


# -- one size, the whole run ------------------------------------------------------------


def bench_size(n: int, cfg: BenchConfig, task, bank, log=print) -> dict:
  """Every figure for n worlds, on one env."""
  release_memory(cfg.device)
  env = ApricotEnv(task.env_config(SimConfig(num_envs=n, device=cfg.device, seed=cfg.seed)), bank)
  log(f"  {n} worlds: env step and its parts ...")
  per_repeat, contacts = time_step_parts(env, cfg.steps, cfg.repeats)
  runner = make_runner(env, task, cfg.seed)
  log(f"  {n} worlds: policy inference and {_count(cfg.train_iterations, 'PPO iteration')} ...")
  policy = runner.get_inference_policy(str(env.device))
  per_repeat["policy"] = time_policy(policy, env, cfg.steps, cfg.repeats)
  std = float(task.ppo_config()["actor"]["distribution_cfg"]["init_std"])
  per_repeat["env_step_noisy"] = time_noisy_steps(env, policy, std, cfg.steps, cfg.repeats)
  sec = {name: statistics.median(s) for name, s in per_repeat.items()}
  iteration_s, split = time_training(runner, cfg.device, cfg.train_iterations)
  samples = runner.cfg["num_steps_per_env"] * n
  dec = env.sim.cfg.decimation
  raw, env_rate, train = n / sec["raw"], n / sec["env_step"], samples / statistics.median(iteration_s)
  return {"worlds": n, "decimation": dec, **{f"{name}_ms": 1e3 * s for name, s in sec.items()},
          "raw_control_steps_per_s": raw, "raw_physics_steps_per_s": dec * raw,
          "env_control_steps_per_s": env_rate, "env_physics_steps_per_s": dec * env_rate,
          "env_graph_control_steps_per_s": n / sec["env_graph"], "env_raw_ratio": env_rate / raw,
          "env_noisy_control_steps_per_s": n / sec["env_step_noisy"], "noisy_action_std": std,
          "train_env_noisy_ratio": train / (n / sec["env_step_noisy"]),
          "policy_samples_per_s": n / sec["policy"], "train_samples_per_s": train, "train_env_ratio": train / env_rate,
          "train_samples_per_iteration": samples, "train_iteration_s": iteration_s,
          "train_collect_s": [c for c, _ in split], "train_update_s": [u for _, u in split],
          "repeat_ms": {name: [1e3 * x for x in s] for name, s in per_repeat.items()},
          "contacts_per_world_raw": contacts["raw"], "contacts_per_world_env": contacts["env_step"],
          "memory": memory_in_use(cfg.device)}


def bank_for(cfg: BenchConfig, task, log=print):
  """The given bank file, or a small generated grasp bank (fine for throughput of any task)."""
  if cfg.bank is not None:
    bank = load_bank(cfg.bank)
    return bank, {"source": str(cfg.bank), "states": len(bank), "note": None}
  worlds = min(max(max(cfg.sizes), BANK_WORLDS[0]), BANK_WORLDS[1])
  log(f"generating an initial-state bank: {worlds} grasps settled and held ...")
  bank = generate_bank(BankConfig(num_envs=worlds, device=cfg.device, seed=cfg.seed)).bank
  if len(bank) == 0:
    raise ApricotError(f"no grasp of {worlds} held; pass --bank FILE")
  note = None
  if task.initial_states != "sim":
    note = (f"{task.name} starts from {task.initial_states}'s final states; this run uses a generated grasp bank "
            f"instead (same model and state layout): right for throughput, not a learning result")
  return bank, {"source": "generated", "states": len(bank), "note": note}


def device_name(device: str) -> str:
  if device.startswith("cuda"):
    return torch.cuda.get_device_name(torch.device(device))
  return f"cpu ({os.cpu_count()} cores)"


def run(cfg: BenchConfig, json_out: Path | None = None, log=print) -> dict:
  """Benchmark every size; the JSON (if asked for) is rewritten after each size."""
  task = apply_to_task(get_task(cfg.task), cfg.overrides)
  cfg = cfg.resolved(resolve_device(cfg.device))
  set_matmul(cfg.matmul, cfg.device)
  bank, bank_info = bank_for(cfg, task, log)
  if bank_info["note"]:
    log(f"note: {bank_info['note']}")
  report = {"format": FORMAT, "version": VERSION, "date": time.strftime("%Y-%m-%d %H:%M:%S"), "task": task.name,
            "device": cfg.device, "device_name": device_name(cfg.device), "versions": versions(),
            "steps": cfg.steps, "repeats": cfg.repeats, "train_iterations": cfg.train_iterations,
            "actions": "zeros; env noisy: the initial policy's mean + N(0, init_std)", "overrides": list(cfg.overrides), "matmul": cfg.matmul, "bank": bank_info,
            "complete": False, "results": []}
  for n in cfg.sizes:
    report["results"].append(bench_size(n, cfg, task, bank, log))
    report["complete"] = n == cfg.sizes[-1]
    if json_out is not None:
      write_json(json_out, report)
  return report


# -- output -----------------------------------------------------------------------------


def _rate(x: float) -> str:
  x = float(f"{x:.3g}")  # round first, so 999.7k shows as 1M
  for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
    if x >= scale:
      return f"{x / scale:.3g}{unit}"
  return f"{x:.3g}"


def _ms(x: float) -> str:
  return f"{x:.3g}" if x < 100 else f"{x:.0f}"


def _count(n: int, noun: str) -> str:
  return f"{n} {noun}{'s' if n != 1 else ''}"


def _table(columns, rows) -> str:
  widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(columns)]
  lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths))]
  lines += ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in rows]
  return "\n".join(lines)


def _iteration_row(r: dict) -> list[str]:
  med = statistics.median
  collect, update = r.get("train_collect_s"), r.get("train_update_s")
  split = [f"{med(collect):.3g}", f"{med(update):.3g}"] if collect else ["n/a", "n/a"]
  return [str(r["worlds"]), str(r["train_samples_per_iteration"]), f"{med(r['train_iteration_s']):.3g}", *split]


def format_report(report: dict) -> str:
  """The throughput table, then the per-step breakdown in ms."""
  rs = report["results"]
  thr = [[str(r["worlds"]), _rate(r["raw_control_steps_per_s"]), _rate(r["env_control_steps_per_s"]),
          _rate(r["env_physics_steps_per_s"]), f"{r['env_raw_ratio']:.3f}", _rate(r["env_noisy_control_steps_per_s"]),
          _rate(r["policy_samples_per_s"]), _rate(r["train_samples_per_s"]), f"{r['train_env_ratio']:.3f}",
          f"{r['train_env_noisy_ratio']:.3f}",
          f"{r['memory']['device_used_gib']:.2f}" if r["memory"] else "n/a"] for r in rs]
  ms = [[str(r["worlds"]), *(_ms(r[f"{k}_ms"]) for k in (*STEP_PARTS, "policy")),
         f"{r['contacts_per_world_raw']:.2f}|{r['contacts_per_world_env']:.2f}"] for r in rs]
  head = (f"apricot bench: {report['task']} on {report['device_name']}; {_count(report['steps'], 'control step')} x "
          f"{_count(report['repeats'], 'repeat')} (median), zero actions (env noisy: the initial policy's noisy actions); train = median of "
          f"{_count(report['train_iterations'], 'PPO iteration')}, matmul {report.get('matmul', 'fp32')}")
  lines = [head, "", _table(THROUGHPUT_COLUMNS, thr), "",
           "ms per control step of all worlds (each part captured in its own graph and timed separately; "
           "raw = mujoco_warp.step only)", _table(BREAKDOWN_COLUMNS, ms), "",
           "one PPO iteration, median s (rsl-rl's split: collection, then returns + update)",
           _table(ITERATION_COLUMNS, [_iteration_row(r) for r in rs])]
  if report.get("overrides"):
    lines += ["", f"task changed by --set {' '.join(report['overrides'])}"]
  if report["bank"]["note"]:
    lines += ["", f"note: {report['bank']['note']}"]
  return "\n".join(lines)


def write_json(path: Path, report: dict) -> None:
  atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(report, indent=1)))


def write_plot(path: Path, report: dict) -> None:
  """Scaling curve: control steps/s against worlds for raw MuJoCo-Warp, env.step and training."""
  from matplotlib.figure import Figure

  rs = report["results"]
  x = [r["worlds"] for r in rs]
  fig = Figure(figsize=(6.4, 4.4), layout="constrained")
  ax = fig.add_subplot()
  ax.plot(x, [r["raw_control_steps_per_s"] for r in rs], "o-", label=f"raw: mujoco_warp.step x {rs[0]['decimation']}")
  ax.plot(x, [r["env_control_steps_per_s"] for r in rs], "s-", label="apricot env.step")
  ax.plot(x, [r["train_samples_per_s"] for r in rs], "^--", label="training (collection + PPO), samples/s")
  ax.set_xscale("log", base=2)
  ax.set_yscale("log")
  ax.set_xlabel("worlds")
  ax.set_ylabel("control steps / s (all worlds)")
  ax.set_title(f"{report['task']} on {report['device_name']}", fontsize=10)
  ax.grid(True, which="both", alpha=0.3)
  ax.legend(fontsize=8)
  atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120))


