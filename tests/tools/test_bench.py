"""`apricot bench` on the CPU: the tables, the JSON, the PNG, what each timed graph holds, and
bad input (one line, exit 2, before anything is simulated)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import statistics
import subprocess
import sys

import pytest
import torch
import warp as wp

from apricot.cli import main
from apricot.sim.bank import save_bank
from apricot.tools import bench

NUMBERS = ("raw_ms", "env_step_ms", "env_graph_ms", "physics_ms", "task_kernels_ms", "episode_ms", "policy_ms",
           "raw_control_steps_per_s", "raw_physics_steps_per_s", "env_control_steps_per_s", "env_physics_steps_per_s",
           "env_graph_control_steps_per_s", "env_raw_ratio", "policy_samples_per_s", "train_samples_per_s",
           "train_env_ratio", "env_step_noisy_ms", "env_noisy_control_steps_per_s", "train_env_noisy_ratio")


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory, bank_report):
  """One tiny run (worlds given out of order) with every output written."""
  tmp = tmp_path_factory.mktemp("bench")
  bank = tmp / "bank.npz"
  save_bank(bank, bank_report.bank)
  out = {"json": tmp / "bench.json", "png": tmp / "bench.png", "bank": bank}
  stdout = io.StringIO()
  with contextlib.redirect_stdout(stdout):
    rc = main(["bench", "--device", "cpu", "--num-envs", "8,4", "--steps", "3", "--repeats", "2",
               "--train-iterations", "1", "--bank", str(bank), "--json", str(out["json"]), "--plot", str(out["png"]),
               "--set", "algorithm.num_learning_epochs=2"])
  return rc, stdout.getvalue(), out


def test_prints_every_column_for_every_size(bench_run):
  rc, text, _ = bench_run
  assert rc == 0, text
  for column in (*bench.THROUGHPUT_COLUMNS, *bench.BREAKDOWN_COLUMNS, *bench.ITERATION_COLUMNS):
    assert column in text, column
  assert "task changed by --set algorithm.num_learning_epochs=2" in text
  lines = text.splitlines()
  for columns in (bench.THROUGHPUT_COLUMNS, bench.BREAKDOWN_COLUMNS, bench.ITERATION_COLUMNS):
    head = next(i for i, ln in enumerate(lines) if ln.split() == " ".join(columns).split())
    rows = [ln.split() for ln in lines[head + 1:head + 3]]
    assert [r[0] for r in rows] == ["4", "8"]  # increasing order
    assert all(len(r) == len(columns) for r in rows), rows
    if columns == bench.THROUGHPUT_COLUMNS:
      assert all(r[-1] == "n/a" for r in rows)  # no GPU memory to report on the CPU
  assert "generated grasp bank" not in text  # a given bank needs no note


def test_json_holds_positive_finite_figures(bench_run):
  _, _, out = bench_run
  report = json.loads(out["json"].read_text())
  assert report["format"] == bench.FORMAT and report["complete"] is True
  assert report["task"] == "primitive_c" and report["device"] == "cpu" and report["actions"].startswith("zeros")
  assert report["overrides"] == ["algorithm.num_learning_epochs=2"] and report["matmul"] == "tf32"
  assert report["bank"]["source"] == str(out["bank"]) and report["bank"]["states"] > 0
  assert [r["worlds"] for r in report["results"]] == [4, 8]
  for r in report["results"]:
    for key in NUMBERS:
      assert isinstance(r[key], float) and math.isfinite(r[key]) and r[key] > 0, (key, r[key])
    assert r["memory"] is None
    assert r["contacts_per_world_raw"] >= 0 and r["contacts_per_world_env"] >= 0
    n, dec = r["worlds"], r["decimation"]
    assert r["env_physics_steps_per_s"] == pytest.approx(dec * r["env_control_steps_per_s"])
    assert r["env_control_steps_per_s"] == pytest.approx(1e3 * n / r["env_step_ms"])
    assert r["env_raw_ratio"] == pytest.approx(r["raw_ms"] / r["env_step_ms"])
    assert r["env_noisy_control_steps_per_s"] == pytest.approx(1e3 * n / r["env_step_noisy_ms"])
    assert r["noisy_action_std"] == 0.5
    assert r["train_samples_per_iteration"] == 24 * n and len(r["train_iteration_s"]) == 1
    collect, update = r["train_collect_s"][0], r["train_update_s"][0]  # rsl-rl's split, inside the iteration
    assert 0 < collect and 0 < update and collect + update <= r["train_iteration_s"][0] + 1e-3
    for name, ms in r["repeat_ms"].items():  # the medians reported are of these
      assert len(ms) == 2 and r[f"{name}_ms"] == pytest.approx(statistics.median(ms)), name
    assert r["train_env_ratio"] == pytest.approx(r["train_samples_per_s"] / r["env_control_steps_per_s"])


def test_writes_a_png_scaling_curve(bench_run):
  from matplotlib.image import imread

  _, _, out = bench_run
  assert out["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
  image = imread(out["png"])
  assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100


def test_each_timed_graph_holds_only_its_part(bank_report):
  """raw and physics advance time and touch no env buffer; the task kernels move the targets
  but not time; the episode part observes and advances the step counter but not time."""
  from apricot.env.config import EnvConfig
  from apricot.env.vec_env import ApricotEnv
  from apricot.sim.worlds import SimConfig

  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=4, device="cpu"), episode_length=1000), bank_report.bank)
  graphs = bench.part_graphs(env)
  sim = env.sim
  time = wp.to_torch(sim.data.time)
  dt = sim.cfg.decimation * float(sim.mjm.opt.timestep)
  env.actions_buf.fill_(1.0)

  def effect(name):
    before = (time.clone(), sim.ctrl.clone(), env.rewards.clone(), env.history.clone(), env.rng_counter)
    wp.capture_launch(graphs[name])
    return {"time": time - before[0], "ctrl": not torch.equal(sim.ctrl, before[1]),
            "reward": not torch.equal(env.rewards, before[2]), "history": not torch.equal(env.history, before[3]),
            "counter": env.rng_counter - before[4]}

  episode = effect("episode")
  assert episode["counter"] == 1 and episode["history"]
  assert torch.all(episode["time"] <= 0)  # never advanced; a restarted world goes back to 0
  for name in ("raw", "physics"):
    e = effect(name)
    assert torch.allclose(e["time"], torch.full_like(e["time"], dt), atol=1e-6), name
    assert not (e["ctrl"] or e["reward"] or e["history"] or e["counter"]), name
  task = effect("task_kernels")
  assert task["ctrl"] and torch.all(task["time"] == 0) and task["counter"] == 0 and not task["history"]


def _run(*args):
  return subprocess.run([sys.executable, "-m", "apricot.cli", "bench", *args], capture_output=True, text=True,
                        timeout=300)


@pytest.mark.parametrize("args, message", [
  (["--num-envs", "0"], "positive integers"),
  (["--num-envs", "4,x"], "'x'"),
  (["--num-envs", "4,-2"], "positive integers"),
  (["--steps", "0"], "positive integer"),
  (["--task", "nope"], "unknown task"),
  (["--json", "/missing/dir/x.json"], "output folder does not exist"),
  (["--plot", "/missing/dir/x.png"], "output folder does not exist"),
  (["--plot", "{tmp}/curve.jpg"], "ending in .png"),
  (["--bank", "{tmp}/nope.npz"], "bank file not found"),
  (["--device", "tpu"], "unknown device"),
  (["--set", "algorithm.num_epochs=2"], "unknown key 'num_epochs'"),
  (["--set", "algorithm.num_learning_epochs=two"], "expected a int"),
])
@pytest.mark.slow
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
  args = [a.replace("{tmp}", str(tmp_path)) for a in args]
  proc = _run("--num-envs", "4", *args) if "--num-envs" not in args else _run(*args)
  assert proc.returncode == 2, proc.stderr
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], proc.stderr
  assert "Traceback" not in proc.stderr
  assert "generating" not in proc.stdout and "worlds:" not in proc.stdout  # nothing was simulated
  assert list(tmp_path.iterdir()) == []  # nothing written
