"""The student: φ's shape, latent-matching distillation with a frozen π, its checkpoints,
ONNX export, and bad input (one line, exit 2). One 1-iteration teacher for the whole file."""

from __future__ import annotations

import copy
import dataclasses
import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from apricot.cli import main
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.rl.models import TeacherActor
from apricot.rl.student import (StudentRunConfig, StudentConfig, StudentPolicy, TemporalEncoder, build_runner, build_teacher,
                             load_student, student_env_config, train_student)
from apricot.rl.same_start import same_start_eval
from apricot.rl.checkpoint import inference_weights, load_checkpoint, save_checkpoint
from apricot.rl.run import PersistentOverflow, RunConfig
from apricot.rl.train import train

pytestmark = pytest.mark.slow  # every test here trains a teacher or runs a CLI process


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
  """Two shared cores: torch's OpenMP threads otherwise spin against the simulator and other jobs."""
  threads = torch.get_num_threads()
  torch.set_num_threads(1)
  yield
  torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def teacher_file(bank_file, tmp_path_factory):
  log_dir = tmp_path_factory.mktemp("teacher")
  return train(RunConfig(task="primitive_a", num_envs=8, device="cpu", max_iterations=1, log_dir=str(log_dir),
                         bank=str(bank_file)), log=lambda s: None)


ITERATIONS = 10


@pytest.fixture(scope="module")
def distilled(teacher_file, bank_file, tmp_path_factory):
  """Ten iterations of distillation (seed 0), then one more rollout that is never fitted."""
  log_dir = tmp_path_factory.mktemp("student")
  cfg = StudentConfig(eval_interval=5, save_interval=0)
  runner = build_runner(StudentRunConfig(task="primitive_a", teacher=str(teacher_file), num_envs=8, device="cpu",
                                    max_iterations=ITERATIONS, seed=0, log_dir=str(log_dir), bank=str(bank_file),
                                    config=cfg), log=lambda s: None)
  teacher_before = {k: v.clone() for k, v in runner.teacher.state_dict().items()}
  encoder_before = copy.deepcopy(runner.policy.encoder.state_dict())
  records = runner.learn(ITERATIONS)
  runner.rollout()
  held_out = (runner.storage.observations["student"].flatten(0, 1).clone(),
              runner.storage.privileged_actions.flatten(0, 1).clone())
  runner.storage.clear()
  ckpt = log_dir / f"model_{ITERATIONS - 1}.pt"
  runner.save(str(ckpt))
  return SimpleNamespace(runner=runner, records=records, teacher_before=teacher_before,
                         encoder_before=encoder_before, held_out=held_out, ckpt=ckpt, log_dir=log_dir)


class FixedLatent(torch.nn.Module):
  def __init__(self, z):
    super().__init__()
    self.z = z

  def forward(self, frames):
    return self.z


def test_encoder_shape_range_and_latent_size_from_the_teacher(teacher_file):
  cfg = StudentConfig()
  enc = TemporalEncoder(42, 30, 8, cfg)
  x = torch.randn(5, 30, 42)
  z = enc(x)
  assert z.shape == (5, 8)
  assert torch.all(z.abs() < 1)
  assert torch.all(enc(1e4 * x).abs() <= 1)  # tanh: saturates, never leaves [−1, 1]
  with pytest.raises(ValueError, match="too short"):
    TemporalEncoder(42, 16, 8, cfg)

  # the latent size comes from the teacher's config: a teacher with 5 latents gets a 5-latent φ
  meta = json.loads(load_checkpoint(teacher_file)["config"])
  meta["train"]["actor"]["latent_dim"] = 5
  kwargs = {k: v for k, v in meta["train"]["actor"].items() if k != "class_name"}
  dims = {"frame": 42, "teacher_frames": 3, "privileged": 25, "actions": 13}
  obs = {"policy": torch.zeros(1, 126), "privileged": torch.zeros(1, 25)}
  from tensordict import TensorDict

  other = TeacherActor(TensorDict(obs, batch_size=[1]), {"actor": ["policy", "privileged"]}, "actor", 13, **kwargs)
  teacher = build_teacher(meta, other.state_dict(), dims, "cpu")
  policy = StudentPolicy(teacher, TemporalEncoder(42, 30, teacher.latent_dim, cfg), 30, 42)
  hist = torch.randn(4, 30 * 42)
  assert policy.latent(hist).shape == (4, 5)
  assert policy(hist).shape == (4, 13)


def test_student_pi_sees_what_the_teacher_saw(distilled):
  """With φ replaced by the teacher's own z, the student's actions are the teacher's: the same π,
  the same o_{t−2:t} (the last 3 of 30 frames) and the same normalisation."""
  runner = distilled.runner
  obs = runner.env.get_observations()
  assert obs["student"].shape == (8, 30 * 42)
  assert torch.equal(obs["student"][:, -3 * 42:], obs["policy"])
  with torch.no_grad():
    z = runner.teacher.encode(obs)
    probe = StudentPolicy(runner.teacher, FixedLatent(z), 30, 42)
    assert torch.allclose(probe(obs["student"]), runner.teacher(obs), atol=1e-6)
    assert torch.allclose(runner.policy.actions_with(obs["student"], z), runner.teacher(obs), atol=1e-6)
    assert torch.allclose(runner.policy.teacher_actions(obs["student"], z), runner.teacher(obs), atol=1e-6)


def test_distillation_lowers_the_latent_error(distilled):
  """The trained φ against the initial φ on the same held-out rollout (collected after training,
  never fitted): on-policy MSE per iteration also moves with the states the student visits."""
  hist, z = distilled.held_out
  policy = distilled.runner.policy
  with torch.no_grad():
    final = (policy.latent(hist) - z).square().mean().item()
    initial_encoder = copy.deepcopy(policy.encoder)
    initial_encoder.load_state_dict(distilled.encoder_before)
    initial = (initial_encoder(policy.normalized_frames(hist)) - z).square().mean().item()
  assert len(hist) == 8 * StudentConfig().num_steps_per_env
  assert final < 0.85 * initial, (initial, final)
  records = distilled.records
  assert [r["iteration"] for r in records] == list(range(ITERATIONS))
  assert all(np.isfinite(r["latent_mse"]) and np.isfinite(r["latent_mse_fit"]) for r in records)
  evals = [r for r in records if "Eval/teacher_success" in r]
  assert [r["iteration"] for r in evals] == [0, 5, ITERATIONS - 1]
  for key in ("success", "stage", "return"):  # measured once: fixed starts, frozen teacher
    assert len({r[f"Eval/teacher_{key}"] for r in evals}) == 1, key
  assert all(0 <= r["Eval/student_success"] <= 1 and 0 <= r["Eval/student_stage"] <= 3 for r in evals)
  assert all(np.isfinite(r["Eval/student_return"]) for r in evals)
  assert list(distilled.log_dir.glob("events.out.tfevents.*"))


@pytest.mark.parametrize("loss", ["latent", "action"])
def test_phi_descends_the_configured_loss(teacher_file, bank_file, tmp_path, loss):
  """One update of one minibatch: Adam's first step moves each weight of φ against the sign of
  its gradient, so the step's signs tell which loss φ descended (computed here independently)."""
  cfg = StudentConfig(loss=loss, num_learning_epochs=1, num_mini_batches=1, eval_interval=0, save_interval=0)
  runner = build_runner(StudentRunConfig(task="primitive_a", teacher=str(teacher_file), num_envs=8, device="cpu",
                                         max_iterations=1, seed=2, log_dir=str(tmp_path / "s"), bank=str(bank_file),
                                         config=cfg), log=lambda s: None)
  runner.rollout()
  hist, z = runner.storage.observations["student"].flatten(0, 1), runner.storage.privileged_actions.flatten(0, 1)
  probe = copy.deepcopy(runner.policy)
  probe.train()
  target = probe.teacher_actions(hist, z).detach()
  z_hat, actions = probe.act(hist)
  grads = {}
  for name, value in (("latent", (z_hat - z).square().mean()), ("action", (actions - target).square().mean())):
    grads[name] = torch.cat([g.flatten() for g in torch.autograd.grad(value, list(probe.encoder.parameters()),
                                                                       retain_graph=True)])
  before = torch.cat([p.detach().flatten().clone() for p in runner.policy.encoder.parameters()])
  torch.manual_seed(0)
  runner.update()
  step = torch.cat([p.detach().flatten() for p in runner.policy.encoder.parameters()]) - before
  other = "action" if loss == "latent" else "latent"
  moved = step.abs() > 1e-9
  agree = lambda g: (torch.sign(step[moved]) == -torch.sign(g[moved])).float().mean().item()  # noqa: E731
  assert agree(grads[loss]) > 0.99 and agree(grads[other]) < 0.9, (agree(grads[loss]), agree(grads[other]))


def test_train_pi_fits_the_students_own_pi_and_keeps_the_teachers(teacher_file, bank_file, tmp_path):
  """With train_pi the update moves φ and the student's copy of π, never the teacher's π (the
  target); the checkpoint carries that π, and the loaded student acts as the trained one."""
  cfg = StudentConfig(loss="both", train_pi=True, num_learning_epochs=1, num_mini_batches=1, eval_interval=0,
                      save_interval=0)
  runner = build_runner(StudentRunConfig(task="primitive_a", teacher=str(teacher_file), num_envs=8, device="cpu",
                                         max_iterations=1, seed=2, log_dir=str(tmp_path / "s"), bank=str(bank_file),
                                         config=cfg), log=lambda s: None)
  policy = runner.policy
  teacher_before = copy.deepcopy(runner.teacher.state_dict())
  pi_before = copy.deepcopy(policy.pi.state_dict())
  teacher_pi = policy.teacher.mlp.state_dict()
  assert all(torch.equal(pi_before[k], v) for k, v in teacher_pi.items())  # starts as the teacher's
  runner.rollout()
  hist, z = runner.storage.observations["student"].flatten(0, 1), runner.storage.privileged_actions.flatten(0, 1)
  runner.update()
  assert all(torch.equal(runner.teacher.state_dict()[k], v) for k, v in teacher_before.items())
  moved = [k for k, v in pi_before.items() if not torch.equal(policy.pi.state_dict()[k], v)]
  assert sorted(moved) == sorted(pi_before)
  with torch.no_grad():
    assert not torch.allclose(policy.actions_with(hist, z), policy.teacher_actions(hist, z))
  runner.save(str(tmp_path / "pi.pt"))
  ckpt = load_checkpoint(tmp_path / "pi.pt")
  loaded = load_student(ckpt)
  with torch.no_grad():
    assert torch.allclose(loaded(hist), policy(hist), atol=1e-6)
  shipped = inference_weights(ckpt)  # one π in the file: the student's, in the teacher's place
  assert shipped["pi_folded"] is True and "pi_state_dict" not in shipped
  with torch.no_grad():
    assert torch.allclose(load_student(shipped)(hist), policy(hist), atol=1e-6)
  del ckpt["pi_state_dict"]
  with pytest.raises(ApricotError, match="holds no pi_state_dict"):
    load_student(ckpt)


def test_pi_mu_and_normalisers_stay_frozen(distilled):
  after = distilled.runner.teacher.state_dict()
  assert after.keys() == distilled.teacher_before.keys()
  for name, before in distilled.teacher_before.items():
    assert torch.equal(after[name], before), name
  assert not any(p.requires_grad for p in distilled.runner.teacher.parameters())
  encoder = distilled.runner.policy.encoder.state_dict()
  changed = [k for k, v in distilled.encoder_before.items() if not torch.equal(encoder[k], v)]
  assert sorted(changed) == sorted(encoder)  # every φ tensor moved


def test_same_start_evaluation_is_reproducible(distilled):
  runner = distilled.runner
  cfg = runner.env.cfg
  a, b = ApricotEnv(cfg, runner.bank).get_observations(), ApricotEnv(cfg, runner.bank).get_observations()
  for group in a.keys():
    assert torch.equal(a[group], b[group]), group
  teacher = lambda obs: runner.teacher(obs)  # noqa: E731
  first = same_start_eval(cfg, runner.bank, teacher)
  assert same_start_eval(cfg, runner.bank, teacher) == first
  assert first == {k: distilled.records[0][f"Eval/teacher_{k}"] for k in ("success", "stage", "return")}


def test_env_follows_the_teacher_and_faults_stop_the_run(distilled, teacher_file):
  meta = json.loads(load_checkpoint(teacher_file)["config"])
  args = StudentRunConfig(task="primitive_a", teacher=str(teacher_file), num_envs=4, device="cpu")
  cfg = student_env_config(meta, args, 30)
  stored = meta["env"]["sim"]
  assert (cfg.history, cfg.sim.num_envs, cfg.sim.nconmax, cfg.sim.njmax) == (30, 4, stored["nconmax"], stored["njmax"])
  assert cfg.reward == meta["env"]["reward"] and cfg.action_scale == meta["env"]["action_scale"]
  bigger = student_env_config(meta, dataclasses.replace(args, nconmax=stored["nconmax"] + 8, njmax=1), 30)
  assert (bigger.sim.nconmax, bigger.sim.njmax) == (stored["nconmax"] + 8, stored["njmax"])

  runner = distilled.runner
  faults = runner.env.episode_stats.faults
  try:
    for _ in range(2):
      faults[1] = runner.env.num_envs * runner.cfg.num_steps_per_env
      runner.faults.check()
    faults[1] = runner.env.num_envs * runner.cfg.num_steps_per_env
    with pytest.raises(PersistentOverflow, match="nconmax"):
      runner.faults.check()
  finally:
    faults.zero_()
    runner.faults.streak = 0


def test_the_best_student_is_kept(distilled):
  evals = [(r["Eval/student_success"], r["iteration"]) for r in distilled.records if "Eval/student_success" in r]
  assert [it for _, it in evals] == [0, 5, ITERATIONS - 1]
  best = max(v for v, _ in evals)
  first_best = next(it for v, it in evals if v == best)  # a tie keeps the earlier student
  kept = load_checkpoint(distilled.log_dir / "model_best.pt")
  assert kept["iteration"] == first_best and kept["best_student_success"] == best
  assert load_checkpoint(distilled.ckpt)["best_student_success"] == best


def test_a_student_chains_on_its_own_history(distilled, teacher_file, bank_report):
  """`apricot states --from-checkpoint STUDENT.pt`: the student acts from its 30-frame history,
  so its episodes are its own (not the teacher's) and repeat from the same seed; the bank is
  its successful final states; the order of the primitives is checked as for a teacher."""
  from apricot.eval.rollout import chain_bank

  bank, finals = chain_bank(distilled.ckpt, "primitive_b", bank_report.bank, 4, "cpu", seed=3)
  _, repeat = chain_bank(distilled.ckpt, "primitive_b", bank_report.bank, 4, "cpu", seed=3)
  _, by_teacher = chain_bank(teacher_file, "primitive_b", bank_report.bank, 4, "cpu", seed=3)
  assert finals.steps >= 1 and np.isfinite(finals.qpos).all()
  np.testing.assert_array_equal(finals.qpos, repeat.qpos)
  assert not np.array_equal(finals.qpos, by_teacher.qpos), "the teacher's episodes, not the student's"
  assert len(bank) == int(finals.success.sum()) and bank.source == f"primitive_a@{distilled.ckpt.name}:iteration" \
    f"{ITERATIONS - 1}"
  with pytest.raises(ApricotError, match="primitive_c starts from primitive_b's final states"):
    chain_bank(distilled.ckpt, "primitive_c", bank_report.bank, 4, "cpu")


def test_student_checkpoint_resumes(distilled, teacher_file, bank_file, tmp_path, capsys):
  ckpt = load_checkpoint(distilled.ckpt)
  assert ckpt["format"] == "apricot-checkpoint" and ckpt["version"] == 1
  assert ckpt["stage"] == "student" and ckpt["task"] == "primitive_a" and ckpt["iteration"] == ITERATIONS - 1
  assert json.loads(ckpt["teacher_config"])["task"] == "primitive_a"
  steps = [s["step"].item() for s in ckpt["optimizer_state_dict"]["state"].values()]
  per_iteration = StudentConfig().num_learning_epochs * StudentConfig().num_mini_batches
  assert steps and set(steps) == {ITERATIONS * per_iteration}

  code = main(["train", "--task", "primitive_a", "--stage", "student", "--teacher", str(teacher_file),
               "--resume", str(distilled.ckpt), "--max-iterations", str(ITERATIONS + 1), "--num-envs", "4",
               "--device", "cpu", "--bank", str(bank_file), "--log-dir", str(tmp_path), "--matmul", "fp32"])
  assert code == 0
  assert f"at iteration {ITERATIONS}" in capsys.readouterr().out
  final = load_checkpoint(tmp_path / "model_final.pt")
  assert final["iteration"] == ITERATIONS and json.loads(final["config"])["args"]["matmul"] == "fp32"
  assert final["best_student_success"] >= ckpt["best_student_success"] >= 0  # the best carries over
  steps = [s["step"].item() for s in final["optimizer_state_dict"]["state"].values()]
  assert set(steps) == {(ITERATIONS + 1) * per_iteration}


def test_export_matches_onnxruntime(distilled, tmp_path):
  ort = pytest.importorskip("onnxruntime")
  out = tmp_path / "student.onnx"
  assert main(["export", "--checkpoint", str(distilled.ckpt), "--onnx", str(out)]) == 0
  session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
  (inp,), (outp,) = session.get_inputs(), session.get_outputs()
  assert inp.shape[1] == 30 * 42 and outp.shape[1] == 13
  policy = load_student(load_checkpoint(distilled.ckpt))
  rng = np.random.default_rng(0)
  for batch in (1, 7):
    x = rng.normal(scale=0.5, size=(batch, 30 * 42)).astype(np.float32)
    got = session.run(None, {inp.name: x})[0]
    with torch.no_grad():
      want = policy(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
  assert sorted(p.name for p in tmp_path.iterdir()) == ["student.onnx"]


def _tampered(path, out, change):
  ckpt = load_checkpoint(path)
  change(ckpt)
  save_checkpoint(out, ckpt)
  return out


def _narrow_latent(ckpt):
  sd = ckpt["encoder_state_dict"]
  sd["proj.weight"], sd["proj.bias"] = sd["proj.weight"][:4].clone(), sd["proj.bias"][:4].clone()


@pytest.fixture
def bad_files(distilled, teacher_file, tmp_path):
  corrupt = tmp_path / "corrupt.pt"
  corrupt.write_bytes(distilled.ckpt.read_bytes()[:200])
  return {
    "{teacher}": str(teacher_file),
    "{student}": str(distilled.ckpt),
    "{other_task}": str(_tampered(teacher_file, tmp_path / "b.pt", lambda c: c.update(task="primitive_b"))),
    "{narrow}": str(_tampered(distilled.ckpt, tmp_path / "narrow.pt", _narrow_latent)),
    "{corrupt}": str(corrupt),
    "{tmp}": str(tmp_path),
  }


TRAIN = ["train", "--task", "primitive_a", "--num-envs", "4", "--device", "cpu", "--max-iterations", "20",
         "--log-dir", "{tmp}/logs"]


@pytest.mark.parametrize("args, message", [
  (TRAIN + ["--stage", "student"], "needs --teacher"),
  (TRAIN + ["--stage", "student", "--teacher", "{other_task}"], "of task 'primitive_b'"),
  (TRAIN + ["--stage", "student", "--teacher", "{student}"], "needs a teacher checkpoint"),
  (TRAIN + ["--stage", "student", "--teacher", "{teacher}", "--resume", "{narrow}"], "outputs 4 latents"),
  (TRAIN + ["--stage", "student", "--teacher", "{teacher}", "--resume", "{teacher}"], "needs a student checkpoint"),
  (TRAIN + ["--stage", "student", "--teacher", "{tmp}/nope.pt"], "not found"),
  (TRAIN + ["--stage", "student", "--teacher", "{teacher}", "--stop-at", "0.9", "--set", "eval_interval=0"],
   "which eval_interval=0 turns off"),
  (["export", "--checkpoint", "{teacher}", "--onnx", "{tmp}/out.onnx"], "is a teacher checkpoint"),
  (["export", "--checkpoint", "{tmp}/nope.pt", "--onnx", "{tmp}/out.onnx"], "not found"),
  (["export", "--checkpoint", "{corrupt}", "--onnx", "{tmp}/out.onnx"], "cannot be read safely"),
  (["export", "--checkpoint", "{student}", "--onnx", "{tmp}/missing/out.onnx"], "output folder does not exist"),
])
def test_bad_input_is_one_line_and_exit_2(bad_files, tmp_path, capsys, args, message):
  before = sorted(p.name for p in tmp_path.iterdir())
  for key, value in bad_files.items():
    args = [a.replace(key, value) for a in args]
  capsys.readouterr()
  assert main(args) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], lines
  assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no temp file left


def test_export_of_a_teacher_from_a_real_process(teacher_file, tmp_path):
  proc = subprocess.run([sys.executable, "-m", "apricot.cli", "export", "--checkpoint", str(teacher_file),
                         "--onnx", str(tmp_path / "t.onnx")], capture_output=True, text=True, timeout=300)
  assert proc.returncode == 2
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and "teacher checkpoint" in lines[0], proc.stderr
  assert not (tmp_path / "t.onnx").exists()


def test_stop_at_ends_the_distillation_at_its_share_of_the_teacher(teacher_file, bank_file, tmp_path, monkeypatch):
  """Scripted evaluations: the teacher 80 %, then the student 50 %, 79 % (≥ 0.98 × 80 %), ...; the
  run stops after the second and says so; without --stop-at it runs its iterations."""
  import apricot.rl.student as student_module

  figures = []
  monkeypatch.setattr(student_module, "same_start_eval",
                      lambda cfg, bank, policy: {"success": figures.pop(0), "stage": 1.0, "return": 0.0})
  args = StudentRunConfig(task="primitive_a", teacher=str(teacher_file), num_envs=4, device="cpu", max_iterations=4,
                          log_dir=str(tmp_path / "a"), bank=str(bank_file), stop_at=0.98,
                          config=StudentConfig(eval_interval=1, save_interval=0))
  lines, figures[:] = [], [0.8, 0.5, 0.79, 0.9, 0.9]
  final = train_student(args, log=lines.append)
  assert load_checkpoint(final)["iteration"] == 1 and figures == [0.9, 0.9]
  assert any("--stop-at 98 % reached after iteration 1: the student 79.0 %, the teacher 80.0 % from the same starts "
             "(ratio 0.99)" in s for s in lines), lines
  figures[:] = [0.8, 0.5, 0.79, 0.9, 0.9]
  whole = train_student(dataclasses.replace(args, log_dir=str(tmp_path / "b"), stop_at=None), log=lambda s: None)
  assert load_checkpoint(whole)["iteration"] == 3 and not figures
