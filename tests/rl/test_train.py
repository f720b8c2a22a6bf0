"""Tasks, the environment and teacher training on the CPU (few worlds, few iterations)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.kernels import reward as rw
from apricot.rl.checkpoint import load_checkpoint
from apricot.rl.policy import build_actor
from apricot.rl.run import RunConfig
from apricot.rl.same_start import same_start_eval
from apricot.rl.train import ApricotRunner, train
from apricot.sim.bank import load_bank, save_bank
from apricot.sim.worlds import SimConfig
from apricot.tasks import get_task, tasks


@pytest.fixture(scope="module")
def teacher(tmp_path_factory, bank_file):
  log_dir = tmp_path_factory.mktemp("teacher")
  path = train(RunConfig(task="primitive_c", num_envs=16, device="cpu", max_iterations=2, log_dir=str(log_dir),
                         bank=str(bank_file)), log=lambda s: None)
  return path


@pytest.mark.slow
def test_registry_lists_every_primitive():
  assert {"primitive_a", "primitive_b", "primitive_c", "primitive_d"} <= set(tasks())
  assert get_task("primitive_a").crossing_finger == 3 and get_task("primitive_b").crossing_finger == 0
  from apricot.kernels.reward import TABLE_II, READINGS
  from apricot.kernels.reward import chain_heading
  # row D as printed, but the price of ending an episode and r_yaw, once attached, towards the half turn's end
  r = get_task("primitive_d").reward
  assert r["c_term"] == pytest.approx(0.2) and r["w_det"] == pytest.approx(2.0)
  assert r["w_yaw"] == pytest.approx(0.5) and r["yaw_target"] == pytest.approx(chain_heading(4))
  assert r["yaw_min_stage"] == 3.0 and r["rot_from_grasp"] == 1.0
  d_changed = {"c_term", "w_yaw", "yaw_target", "yaw_min_stage", "rot_from_grasp"}
  assert all(r[k] == pytest.approx(v) for k, v in {**READINGS, **TABLE_II["d"]}.items() if k not in d_changed), r
  # the thumb's departures besides w_det; primitive_c's c_term, r_yaw towards the third quarter and the index
  # finger's load once attached
  own = {"primitive_b": {"w_att": 10.0, "angle_term_stage": 3.0},
         "primitive_c": {"c_term": 0.2, "w_yaw": 0.5, "yaw_target": chain_heading(3), "yaw_min_stage": 3.0,
                         "rot_from_grasp": 1.0, "w_span": 2.0, "next_finger": 1.0}}
  for name in ("primitive_a", "primitive_b", "primitive_c"):  # rows A-C: Table II but w_det per centimetre
    r = get_task(name).reward
    assert r["w_det"] == pytest.approx(10.0)
    changed = {"w_det", *own.get(name, {})}
    assert all(r[k] == pytest.approx(v) for k, v in {**READINGS, **TABLE_II["abc"]}.items() if k not in changed), r
    assert all(r[k] == v for k, v in own.get(name, {}).items()), r
  out = subprocess.run([sys.executable, "-m", "apricot.cli", "tasks"], capture_output=True, text=True)
  assert out.returncode == 0 and len(out.stdout.strip().splitlines()) == len(tasks())


@pytest.mark.parametrize("name", ["primitive_a", "primitive_b", "primitive_c", "primitive_d"])
def test_each_task_builds_and_steps(name, bank_report):
  task = get_task(name)
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=4, device="cpu"), crossing_finger=task.crossing_finger, reward=task.reward, episode_length=task.episode_length), bank_report.bank)
  obs = env.get_observations()
  assert obs["policy"].shape == (4, 3 * env.frame_dim) and obs["privileged"].shape == (4, 25)
  for _ in range(3):
    obs, rew, done, extras = env.step(torch.zeros(4, env.num_actions))
  assert torch.isfinite(rew).all() and torch.isfinite(obs["policy"]).all()
  assert "time_outs" in extras and "Episode/success_rate" in extras["log"]


@pytest.mark.parametrize("history", [3, 30])
def test_observations_are_not_rewritten_by_the_next_step(history, bank_report):
  """rsl-rl stores o_t only after env.step: an observation that views the env's buffers would
  silently become o_{t+1} (the teacher's history of 3 frames is exactly such a whole buffer)."""
  task = get_task("primitive_a")
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=4, device="cpu"), crossing_finger=task.crossing_finger, reward=task.reward, history=history), bank_report.bank)
  gen = torch.Generator().manual_seed(1)
  obs = env.get_observations()
  for _ in range(3):
    kept = obs.clone()
    nxt, _, _, _ = env.step(torch.randn(4, env.num_actions, generator=gen))
    for group in obs.keys():
      assert torch.equal(obs[group], kept[group]), f"obs[{group!r}] changed when the env stepped"
      assert not torch.equal(nxt[group], kept[group]), f"obs[{group!r}] did not move with the step"
    obs = nxt


def test_ppo_sees_the_observations_its_actions_were_drawn_from(bank_report):
  """Before any gradient step, the policy re-evaluated on rsl-rl's stored rollout gives back the
  stored action distribution exactly (KL 0): each stored o_t is the one a_t was sampled from."""
  task = get_task("primitive_a")
  env = ApricotEnv(task.env_config(SimConfig(num_envs=8, device="cpu", seed=0)), bank_report.bank)
  alg = ApricotRunner(env, task.ppo_config(), task, {}, None, "cpu", None).alg
  obs = env.get_observations()
  with torch.inference_mode():
    for _ in range(alg.storage.num_transitions_per_env):
      actions = alg.act(obs)
      obs, rew, done, extras = env.step(actions)
      alg.process_env_step(obs, rew, done, extras)
  stored = alg.storage
  with torch.no_grad():
    alg.actor(stored.observations.flatten(0, 1), stochastic_output=True)
    old = tuple(p.flatten(0, 1) for p in stored.distribution_params)
    kl = alg.actor.get_kl_divergence(old, alg.actor.output_distribution_params)
  assert float(kl.abs().max()) < 1e-6


def test_logged_terms_match_the_reward(bank_report):
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=6, device="cpu"), reward=get_task("primitive_a").reward), bank_report.bank)
  gen = torch.Generator().manual_seed(0)
  for _ in range(5):
    _, rew, _, _ = env.step(torch.randn(6, env.num_actions, generator=gen))
    assert torch.allclose(env.terms.sum(dim=1), rew, atol=1e-5)
    assert env.terms.shape[1] == len(rw.TERM_NAMES)


@pytest.mark.slow
def test_train_writes_a_checkpoint_that_resumes(teacher, bank_file, tmp_path):
  ckpt = load_checkpoint(teacher)
  assert ckpt["task"] == "primitive_c" and ckpt["iteration"] == 1 and ckpt["stage"] == "teacher"
  assert "actor_state_dict" in ckpt and "optimizer_state_dict" in ckpt
  out = train(RunConfig(task="primitive_c", num_envs=16, device="cpu", max_iterations=3, log_dir=str(tmp_path),
                        bank=str(bank_file), resume=str(teacher)), log=lambda s: None)
  assert load_checkpoint(out)["iteration"] == 2


@pytest.mark.slow
def test_cli_train_runs_and_resumes(tmp_path, bank_file):
  cmd = [sys.executable, "-m", "apricot.cli", "train", "--task", "primitive_c", "--num-envs", "16",
         "--max-iterations", "2", "--device", "cpu", "--log-dir", str(tmp_path / "a"), "--bank", str(bank_file),
         "--set", "num_steps_per_env=8", "--matmul", "fp32"]
  out = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
  assert out.returncode == 0, out.stderr[-2000:]
  first = tmp_path / "a" / "model_final.pt"
  ckpt = load_checkpoint(first)
  config = json.loads(ckpt["config"])
  assert ckpt["iteration"] == 1 and config["train"]["num_steps_per_env"] == 8 and config["args"]["matmul"] == "fp32"
  cmd2 = cmd[:9] + ["3"] + cmd[10:12] + ["--log-dir", str(tmp_path / "b"), "--bank", str(bank_file),
                                         "--resume", str(first)]
  out = subprocess.run(cmd2, capture_output=True, text=True, timeout=900)
  assert out.returncode == 0, out.stderr[-2000:]
  assert "resumed" in out.stdout and "Learning iteration 2/3" in out.stdout
  assert "resuming with the checkpoint's --set num_steps_per_env=8" in out.stdout
  assert "holding still earns" in out.stdout
  assert json.loads(load_checkpoint(tmp_path / "b" / "model_final.pt")["config"])["train"]["num_steps_per_env"] == 8
  assert load_checkpoint(tmp_path / "b" / "model_final.pt")["iteration"] == 2


@pytest.mark.slow
def test_sigterm_saves_the_last_finished_iteration(tmp_path, bank_file):
  """A scheduler's SIGTERM mid-run: the run stops like Ctrl-C and keeps what it trained."""
  import signal

  cmd = [sys.executable, "-u", "-m", "apricot.cli", "train", "--task", "primitive_c", "--num-envs", "8",
         "--max-iterations", "10000", "--device", "cpu", "--log-dir", str(tmp_path), "--bank", str(bank_file),
         "--set", "num_steps_per_env=4"]
  proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
  seen = []
  try:
    for line in proc.stdout:
      seen.append(line)
      if "Learning iteration 2/" in line:
        proc.send_signal(signal.SIGTERM)
        break
    rest, _ = proc.communicate(timeout=300)
  finally:
    if proc.poll() is None:
      proc.kill()
  out = "".join(seen) + rest
  assert proc.returncode == 143, out[-2000:]  # 128 + SIGTERM: a scheduler sees an unfinished job
  assert "interrupted (SIGTERM): saving the last finished iteration" in out
  assert f"is saved in {tmp_path / 'model_final.pt'}" in out
  assert load_checkpoint(tmp_path / "model_final.pt")["iteration"] >= 1


@pytest.mark.slow
def test_chained_bank_is_loadable_by_the_next_task(teacher, bank_report, tmp_path):
  """Roll the primitive_c teacher out for one episode per world; its final states (as
  successes, since a 2-iteration policy rarely succeeds) form primitive_d's bank."""
  from apricot.eval.rollout import finals_to_bank, first_episode
  from apricot.rl.checkpoint import env_config_of
  from apricot.rl.policy import build_actor

  ckpt = load_checkpoint(teacher)
  env = ApricotEnv(env_config_of(ckpt, num_envs=6, device="cpu"), bank_report.bank)
  finals = first_episode(env, build_actor(ckpt, env))
  assert finals.steps >= 1 and finals.qpos.shape == (6, 23)
  assert np.all(np.isfinite(finals.qpos))
  finals.success[:] = 1  # the bank path under test, not the policy's skill
  path = tmp_path / "d.npz"
  save_bank(path, finals_to_bank(finals, "primitive_c@test"))
  bank = load_bank(path, nq=23, nv=22, nu=13)
  assert bank.source == "primitive_c@test" and len(bank) == 6
  task = get_task("primitive_d")
  nxt = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=4, device="cpu"), crossing_finger=task.crossing_finger, reward=task.reward),
                   bank)
  _, rew, _, _ = nxt.step(torch.zeros(4, nxt.num_actions))
  assert torch.isfinite(rew).all()


def test_a_bank_of_other_states_than_the_task_starts_from_is_named(bank_report, tmp_path):
  """Training a primitive on a bank of what another one starts from is allowed (research) but
  said, in one line naming the file and its source; a matching bank says nothing."""
  from apricot.rl.run import bank_origin, obtain_bank

  grasps, chained = tmp_path / "grasps.npz", tmp_path / "chained.npz"
  save_bank(grasps, bank_report.bank)
  save_bank(chained, dataclasses.replace(bank_report.bank, source="primitive_a@a.pt:iteration7+crossing"))
  for task, path, note in (("primitive_b", grasps, "primitive_b starts from primitive_a's final states, but "
                            f"{grasps} holds grasps (source 'sim')"),
                           ("primitive_a", chained, "primitive_a starts from grasps, but "
                            f"{chained} holds primitive_a's final states"),
                           ("primitive_b", chained, None), ("primitive_a", grasps, None)):
    lines = []
    bank = obtain_bank(get_task(task), str(path), 4, "cpu", 0, log=lines.append)
    assert len(bank) == len(bank_report.bank)
    assert lines == ([] if note is None else [lines[0]]) and (note is None or lines[0].startswith(f"note: {note}")), \
      (task, path, lines)
  for source, origin in (("sim", "sim"), ("sim+crossing", "sim"), ("sim+run22.pt+crossing", "sim"),
                         ("primitive_c@c.pt:iteration3", "primitive_c"), ("primitive_a@a.pt:iteration1+b.pt", "primitive_a")):
    assert bank_origin(dataclasses.replace(bank_report.bank, source=source)) == origin, source


@pytest.mark.slow
def test_chain_refuses_the_wrong_order(teacher, tmp_path, bank_file):
  out = subprocess.run([sys.executable, "-m", "apricot.cli", "states", "--from-checkpoint", str(teacher), "--task",
                        "primitive_b", "--bank", str(bank_file), "--num-envs", "4", "--out", str(tmp_path / "x.npz"),
                        "--device", "cpu"], capture_output=True, text=True)
  assert out.returncode == 2 and "primitive_b starts from primitive_a" in out.stderr
  assert not (tmp_path / "x.npz").exists()


@pytest.mark.parametrize("args, message", [
  (["--task", "primitive_z"], "unknown task 'primitive_z'; valid tasks: baseline_a, baseline_b, primitive_a"),
  (["--task", "primitive_a", "--num-envs", "0"], "positive integer"),
  (["--task", "primitive_a", "--max-iterations", "-1"], "positive integer"),
  (["--task", "primitive_a", "--num-envs", "4", "--bank", "/nonexistent/bank.npz"], "bank file not found"),
  (["--task", "primitive_a", "--set", "algorithm.lerning_rate=1e-3"], "unknown key 'lerning_rate' in algorithm"),
  (["--task", "primitive_a", "--set", "reward.c_term=high"], "expected a float (now 0.1), got 'high'"),
  (["--task", "primitive_a", "--set", "num_steps_per_env"], "--set expects KEY=VALUE"),
  (["--task", "primitive_a", "--matmul", "bf16"], "invalid choice: 'bf16'"),
  (["--task", "primitive_a", "--stop-at", "0.9", "--eval-interval", "0"],
   "--stop-at is judged by the same-start evaluations, which --eval-interval 0 turns off"),
  (["--task", "primitive_a", "--stage", "student", "--teacher", __file__, "--set", "history=2.5"],
   "expected a int (now 30), got 2.5"),
])
@pytest.mark.slow
def test_train_bad_input(args, message, tmp_path):
  out = subprocess.run([sys.executable, "-m", "apricot.cli", "train", "--device", "cpu", "--log-dir",
                        str(tmp_path / "x"), *args], capture_output=True, text=True)
  assert out.returncode == 2, out.stderr
  lines = out.stderr.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], out.stderr


@pytest.mark.slow
def test_resume_rejects_other_tasks_and_corrupt_files(teacher, bank_file, tmp_path):
  out = subprocess.run([sys.executable, "-m", "apricot.cli", "train", "--task", "primitive_a", "--num-envs", "4",
                        "--device", "cpu", "--bank", str(bank_file), "--resume", str(teacher),
                        "--log-dir", str(tmp_path / "x")], capture_output=True, text=True)
  assert out.returncode == 2 and "of task 'primitive_c', not 'primitive_a'" in out.stderr
  corrupt = tmp_path / "corrupt.pt"
  corrupt.write_bytes(teacher.read_bytes()[:1000])
  out = subprocess.run([sys.executable, "-m", "apricot.cli", "train", "--task", "primitive_c", "--num-envs", "4",
                        "--device", "cpu", "--bank", str(bank_file), "--resume", str(corrupt),
                        "--log-dir", str(tmp_path / "y")], capture_output=True, text=True)
  assert out.returncode == 2 and "cannot be read safely" in out.stderr
  assert len(out.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_time_budget_stops_after_one_iteration_and_saves(bank_file, tmp_path, capsys):
  lines = []
  out = train(RunConfig(task="primitive_c", num_envs=16, device="cpu", max_iterations=50, log_dir=str(tmp_path),
                        bank=str(bank_file), max_minutes=1e-4, overrides=("actor.holding_init_std=0.125",)),
              log=lines.append)
  ckpt = load_checkpoint(out)
  assert ckpt["iteration"] == 0
  crossing = json.loads(ckpt["config"])["train"]["actor"]["crossing_actions"]
  assert crossing == [3, 4, 5]  # primitive_c crosses the middle finger: A_MFJ4, A_MFJ3, A_MFJ0
  std = ckpt["actor_state_dict"]["distribution.std_param"]
  holding = [i for i in range(13) if i not in crossing]
  assert torch.allclose(std[holding], torch.full((10,), 0.125), atol=0.02)  # one update from the start
  assert torch.allclose(std[crossing], torch.full((3,), 0.5), atol=0.02)
  assert any("time budget of 0.0001 min spent after iteration 0" in line for line in lines), lines
  assert "time budget:" not in capsys.readouterr().out  # the deadline had passed: no countdown line
  train(RunConfig(task="primitive_c", num_envs=16, device="cpu", max_iterations=2, log_dir=str(tmp_path / "b"),
                  bank=str(bank_file), max_minutes=30.0), log=lambda s: None)
  assert "left; stops after the iteration that passes it" in capsys.readouterr().out


@pytest.mark.slow
def test_the_best_same_start_evaluation_is_kept_and_resumed(bank_file, tmp_path, capsys):
  lines = []
  args = RunConfig(task="primitive_c", num_envs=16, device="cpu", max_iterations=3, log_dir=str(tmp_path / "a"),
                   bank=str(bank_file), eval_interval=1, eval_from=0.0, eval_envs=8)
  final = train(args, log=lines.append)
  best = load_checkpoint(tmp_path / "a" / "model_best.pt")
  record = load_checkpoint(final)["best_eval"]
  assert record["iteration"] == best["iteration"] and 0 <= record["iteration"] <= 2
  assert any(line.startswith("model_best.pt: iteration") for line in lines), lines
  # model_best.pt holds the policy that scored the recorded success: judged again from the same starts
  task = get_task("primitive_c")
  env_cfg = dataclasses.replace(EnvConfig.from_dict(json.loads(best["config"])["env"], num_envs=8), reward=dict(task.reward),
                                episode_length=task.episode_length)
  probe = ApricotEnv(env_cfg, load_bank(bank_file))
  actor = build_actor(best, probe)
  again = same_start_eval(env_cfg, load_bank(bank_file), actor, handover="primitive_c")
  assert again == pytest.approx({k: v for k, v in record.items() if k not in ("iteration", "starts")})
  assert set(again) == {"success", "stage", "return", "held", "tested", "handed_over"}
  # the resumed run goes on evaluating and keeps the best so far unless its own evaluation beats it
  resumed = train(dataclasses.replace(args, max_iterations=4, log_dir=str(tmp_path / "b"), resume=str(final),
                                      eval_from=2.0), log=lambda s: None)
  after = load_checkpoint(resumed)["best_eval"]
  assert after == record or (after["iteration"] == 3 and after["handed_over"] > record["handed_over"])
  assert (tmp_path / "b" / "model_best.pt").exists() == (after != record)
  # resumed on other starts, the checkpoint's best is no bar: the run's own first evaluation is its model_best.pt
  other = load_bank(bank_file)
  save_bank(tmp_path / "other.npz", other.select(np.arange(len(other))[::-1]))
  capsys.readouterr()
  train(dataclasses.replace(args, max_iterations=4, log_dir=str(tmp_path / "c"), resume=str(final),
                            bank=str(tmp_path / "other.npz")), log=lambda s: None)
  assert "was judged from other starts; this run keeps its own model_best.pt" in capsys.readouterr().out
  assert load_checkpoint(tmp_path / "c" / "model_best.pt")["iteration"] == 3


@pytest.mark.slow
def test_stop_at_ends_the_run_after_the_evaluation_that_reaches_it(bank_file, tmp_path, monkeypatch):
  """The evaluations' figures are scripted (a 16-world run from scratch succeeds nowhere): the
  run stops after the one that reaches --stop-at and saves it; a resumed run whose checkpoint
  holds that best goes on until its own evaluation reaches it; without --stop-at, the budget."""
  import apricot.rl.train as train_module

  figures = []

  def scripted(cfg, bank, policy, handover=None):  # every successful end holds: handed over = success
    assert handover == "primitive_c"
    success = figures.pop(0)
    return {"success": success, "stage": 1.0, "return": 0.0, "held": 1.0, "tested": 8.0, "handed_over": success}

  monkeypatch.setattr(train_module, "same_start_eval", scripted)
  args = RunConfig(task="primitive_c", num_envs=16, device="cpu", max_iterations=5, log_dir=str(tmp_path / "a"),
                   bank=str(bank_file), eval_interval=1, eval_from=0.0, eval_envs=8, stop_at=0.6)
  lines, figures[:] = [], [0.2, 0.6, 0.9, 0.9, 0.9]
  final = train(args, log=lines.append)
  ckpt = load_checkpoint(final)
  assert ckpt["iteration"] == 1 and ckpt["best_eval"]["success"] == 0.6 and len(figures) == 3
  assert any("--stop-at 60 % reached after iteration 1: 60.0 %, handed over 60.0 % from 8 of the task's own starts"
             in s for s in lines), lines
  assert load_checkpoint(tmp_path / "a" / "model_best.pt")["iteration"] == 1
  figures[:] = [0.1, 0.65, 0.9]
  resumed = train(dataclasses.replace(args, log_dir=str(tmp_path / "b"), resume=str(final)), log=lambda s: None)
  assert load_checkpoint(resumed)["iteration"] == 3 and figures == [0.9]
  figures[:] = [0.2, 0.6, 0.9, 0.9, 0.9]
  whole = train(dataclasses.replace(args, log_dir=str(tmp_path / "c"), stop_at=None), log=lambda s: None)
  assert load_checkpoint(whole)["iteration"] == 4 and not figures


@pytest.mark.slow
def test_a_teacher_keeps_the_checkpoint_that_hands_on_most(bank_file, tmp_path, monkeypatch):
  """Scripted evaluations of a primitive_c run (primitive_d starts from its ends): model_best.pt
  follows success × the share of its ends that hold with the index finger lifted, not success,
  and --stop-at judges that figure; primitive_d, which hands nothing on, ranks by success."""
  import apricot.rl.train as train_module

  figures, asked = [], []

  def scripted(cfg, bank, policy, handover=None):
    asked.append(handover)
    success, held = figures.pop(0)
    out = {"success": success, "stage": 2.0, "return": 0.0}
    return out if handover is None else {**out, "held": held, "tested": 8.0, "handed_over": success * held}

  monkeypatch.setattr(train_module, "same_start_eval", scripted)
  args = RunConfig(task="primitive_c", num_envs=16, device="cpu", max_iterations=4, log_dir=str(tmp_path / "c"),
                   bank=str(bank_file), eval_interval=1, eval_from=0.0, eval_envs=8)
  figures[:] = [(0.5, 1.0), (1.0, 0.25), (0.75, 0.875), (1.0, 0.5)]  # handed over 0.5, 0.25, 0.66, 0.5
  lines = []
  final = train(args, log=lines.append)
  best = load_checkpoint(final)["best_eval"]
  assert best["iteration"] == 2 and best["success"] == 0.75 and asked == ["primitive_c"] * 4
  assert load_checkpoint(tmp_path / "c" / "model_best.pt")["iteration"] == 2
  assert any("model_best.pt: iteration 2, the best same-start handed-over so far (75.0 %, handed over 65.6 %" in s
             for s in lines), lines
  figures[:] = [(1.0, 0.5), (0.75, 1.0)]
  stopped = train(dataclasses.replace(args, log_dir=str(tmp_path / "s"), stop_at=0.7), log=lambda s: None)
  assert load_checkpoint(stopped)["iteration"] == 1 and not figures  # 100 % success alone did not stop it
  asked.clear()
  figures[:] = [(0.5, 0.0), (0.75, 0.0)]
  d = train(dataclasses.replace(args, task="primitive_d", log_dir=str(tmp_path / "d"), max_iterations=2),
            log=lambda s: None)
  assert asked == [None, None] and load_checkpoint(d)["best_eval"]["iteration"] == 1
