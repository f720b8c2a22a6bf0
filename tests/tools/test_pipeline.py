"""`apricot pipeline` on the CPU with tiny settings: a real run that stops where an untrained
teacher leaves the next bank empty, its resumption (done stages skipped), the refusal of another
configuration, and the whole flow to the t-SNE with the chained banks and teachers b–d faked
(untrained primitives never succeed, so a real chain would stop at bank_b) and the grid's
30-shape grasp search replaced by its table."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import signal
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from apricot.cli import main
from apricot.errors import ApricotError
from apricot.eval import grid
from apricot.files import save_figure, save_text
from apricot.rl.checkpoint import load_checkpoint, save_checkpoint
from apricot.sim.bank import load_bank, save_bank
from apricot.sim.shapes import SHAPE_SETS
from apricot.tasks import get_task, tasks
from apricot.tools import pipeline

TINY = ["--device", "cpu", "--num-envs", "8", "--eval-envs", "8", "--max-iterations", "1", "--minutes-per-stage", "5",
        "--crossing-seeds", "0", "--per-shape", "1", "--set-teacher", "num_steps_per_env=8",
        "--set-student", "num_steps_per_env=8", "--set-student", "eval_interval=0", "--set-student", "save_interval=0"]


@pytest.fixture(scope="module", autouse=True)
def quick():
  """One torch thread (two shared cores), 20-step episodes for the primitives (every evaluation
  and chained bank is one episode per world), and the CLI's signal handlers put back."""
  threads, handlers = torch.get_num_threads(), {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
  torch.set_num_threads(1)
  with pytest.MonkeyPatch.context() as mp:
    for x in "abcd":
      name = f"primitive_{x}"
      mp.setitem(tasks(), name, dataclasses.replace(get_task(name), episode_length=20))
    yield
  torch.set_num_threads(threads)
  for s, h in handlers.items():
    signal.signal(s, h)


def _call(capsys, out, *extra) -> tuple[int, str, list[str]]:
  capsys.readouterr()
  code = main(["pipeline", "--out", str(out), *TINY, *extra])
  captured = capsys.readouterr()
  return code, captured.out, captured.err.strip().splitlines()


def _marker(out: Path, stage: str) -> dict:
  return json.loads((out / stage / "done.json").read_text())


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
  """A real first call: bank_a and teacher_a done, stopped at bank_b (teacher_a never succeeds)."""
  out = tmp_path_factory.mktemp("pipeline") / "skill"
  code = main(["pipeline", "--out", str(out), *TINY])
  return out, code


@pytest.mark.slow
def test_a_policy_that_never_succeeds_stops_the_pipeline_and_a_second_call_resumes_there(stopped, capsys):
  out, code = stopped
  assert code == 2
  assert {p.name for p in out.iterdir()} >= {"pipeline.json", "summary.md", "summary.json", "bank_a", "teacher_a"}
  for stage in ("bank_a", "teacher_a"):
    assert (out / stage / "done.json").is_file()
  assert not (out / "bank_b" / "done.json").exists() and not (out / "bank_b" / "bank.npz").exists()
  teacher = _marker(out, "teacher_a")
  assert teacher["iterations"] == 1 and teacher["samples"] == 1 * 8 * 8 and teacher["success"] == 0.0
  assert teacher["outputs"]["checkpoint"] == "teacher_a/run_1/model_final.pt"
  assert teacher["commands"][0].startswith("apricot train --task primitive_a --num-envs 8 --max-iterations 1")
  assert "--set num_steps_per_env=8" in teacher["commands"][0] and teacher["commands"][2].startswith("apricot eval")
  assert teacher["commands"][1] == (f"apricot export --checkpoint {out}/teacher_a/run_1/model_final.pt --policy "
                                    f"{out}/teacher_a/policy.pt")
  assert json.loads((out / "teacher_a" / "eval.json").read_text())["worlds"] == 8
  bank = _marker(out, "bank_a")
  assert len(load_bank(out / bank["outputs"]["bank"])) >= 1 and bank["iterations"] is None
  summary = json.loads((out / "summary.json").read_text())
  assert [r["status"] for r in summary["stages"][:4]] == ["done", "done", "stopped", "pending"]
  assert summary["stopped"]["stage"] == "bank_b" and summary["config"]["num_envs"] == 8
  md = (out / "summary.md").read_text()
  assert "| teacher_a | done | 1 | 64 |" in md and "stopped: stage bank_b: teacher_a (primitive_a) succeeded in 0" in md
  before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and "summary" not in p.name}

  code, text, err = _call(capsys, out)
  assert code == 2 and len(err) == 1
  assert "stage bank_b: teacher_a (primitive_a) succeeded in 0 of 8 episodes" in err[0]
  assert "--more-minutes teacher_a" in err[0]
  assert "resuming" in text and "at stage bank_b (2 of 15 stages done)" in text
  assert "== bank_a" not in text and "== teacher_a" not in text
  assert {p: p.stat().st_mtime_ns for p in before} == before  # nothing done was redone
  assert sorted(p.name for p in (out / "teacher_a").glob("run_*")) == ["run_1"]


@pytest.mark.slow
def test_a_pipeline_of_another_configuration_is_refused(stopped, capsys):
  out, _ = stopped
  stored = (out / "pipeline.json").read_text()
  code, _, err = _call(capsys, out, "--seed", "1", "--set-teacher", "reward.w_det=10.0")
  assert code == 2 and len(err) == 1
  assert "holds a pipeline of another configuration" in err[0] and "--seed (stored 0, given 1)" in err[0]
  assert "--set-teacher (stored num_steps_per_env=8, given num_steps_per_env=8 reward.w_det=10.0)" in err[0]
  assert "--num-envs" not in err[0] and (out / "pipeline.json").read_text() == stored


def _retasked(src: Path, task_name: str, iteration: int) -> dict:
  """A checkpoint of teacher_a's weights under another primitive's task and env config."""
  ck = load_checkpoint(src)
  task = get_task(task_name)
  meta = json.loads(ck["config"])
  meta["task"] = task.name
  meta["env"].update(crossing_finger=task.crossing_finger, reward=task.reward, episode_length=task.episode_length)
  return {**ck, "task": task.name, "config": json.dumps(meta), "iteration": iteration}


@pytest.mark.slow
def test_the_whole_flow_to_the_tsne_with_chained_banks_faked(stopped, tmp_path, capsys, monkeypatch):
  out = tmp_path / "skill"
  shutil.copytree(stopped[0], out)
  teacher_a = out / "teacher_a" / "run_1" / "model_final.pt"
  trained = []

  def fake_train(args, log=print, overwrite=False, pose_crossings=None):
    """A teacher without PPO: teacher_a's weights, one iteration on from the run it resumes."""
    trained.append(args)
    at = int(load_checkpoint(args.resume)["iteration"]) + 1 if args.resume else 0
    path = Path(args.log_dir) / "model_final.pt"
    path.parent.mkdir(parents=True)
    save_checkpoint(path, _retasked(args.resume or teacher_a, args.task, at))
    shutil.copy(path, path.parent / f"model_{at}.pt")  # the periodic checkpoint a run writes on its way
    if args.task == "primitive_b":  # a teacher whose training kept a best checkpoint
      save_checkpoint(path.parent / "model_best.pt", _retasked(teacher_a, args.task, at))
    return path

  def fake_chained_bank(checkpoint, task, bank, out_path, num_envs, device, seed, log=print):
    """Every episode 'succeeded': the predecessor's own starts stand in for its final states."""
    states = dataclasses.replace(load_bank(bank), source=f"{get_task(task).initial_states}@{Path(checkpoint).name}")
    save_bank(out_path, states)
    return states, SimpleNamespace(success=np.ones(len(states), dtype=bool))

  def fake_grid_report(policies, per_shape, batch, device, seed, metric, yaw_tolerance, csv_path, png_path,
                       json_path=None, log=print):
    """The grid's files from a table of no successes: generating held grasps of all 30 grid shapes
    takes longer than the rest of the flow (`apricot eval --grid` runs the real one in tests/eval)."""
    assert [(p.task, p.stage) for p in policies] == [(f"primitive_{x}", "student") for x in "abcd"]
    assert (per_shape, batch, metric) == (1, 8, "chain")
    rows = [{"shape": s.name, "depth": s.depth, "eps2": s.eps2, "trials": 1, "successes": 0, "rate": 0.0}
            for s in SHAPE_SETS["grid"]]
    save_text(csv_path, grid.grid_csv(rows))
    save_figure(grid.grid_figure(rows, "test"), png_path)
    save_text(json_path, json.dumps({"per_shape": rows}))
    return {"per_shape": rows}

  monkeypatch.setattr(pipeline, "train", fake_train)
  monkeypatch.setattr(pipeline, "chained_bank", fake_chained_bank)
  monkeypatch.setattr(pipeline, "grid_report", fake_grid_report)
  monkeypatch.setattr(pipeline, "TSNE_WORLDS", 9)
  monkeypatch.setattr(pipeline, "TSNE_ITERATIONS", 2)

  code, text, err = _call(capsys, out, "--more-minutes", "teacher_a")
  assert code == 0, err
  assert "teacher_a gets another budget" in text and "== bank_a" not in text
  assert [(a.task, a.max_iterations, a.resume is not None) for a in trained] == [
    ("primitive_a", 2, True), ("primitive_b", 1, False), ("primitive_c", 1, False), ("primitive_d", 1, False)]
  assert trained[1].bank == str(out / "bank_b" / "bank.npz") and trained[1].overrides == ("num_steps_per_env=8",)
  assert trained[1].crossing_seeds == 0 and trained[1].max_minutes == 5.0
  summary = json.loads((out / "summary.json").read_text())
  assert [r["status"] for r in summary["stages"]] == ["done"] * 15 and summary["stopped"] is None
  md = (out / "summary.md").read_text()
  assert md.count("| done |") == 15 and "| all done | 15 of 15 |" in md
  total = summary["total"]
  walls = [r["wall_seconds"] for r in summary["stages"]]
  assert total["done"] == 15 and total["wall_seconds"] == pytest.approx(sum(walls))
  assert total["samples"] == sum(r["samples"] or 0 for r in summary["stages"]) > 0
  # a done stage keeps what is read again, not the periodic checkpoints
  assert not [p.relative_to(out) for p in out.glob("*/run_*/model_*.pt") if p.stem[6:].isdigit()]
  assert "teacher_b: removed 1 periodic checkpoint (" in text
  assert (out / "teacher_b" / "run_1" / "model_best.pt").is_file()
  for kind, x in [("teacher", "b"), ("student", "d")]:  # the inference weights of what each stage hands on
    marker, kept = _marker(out, f"{kind}_{x}"), torch.load(out / f"{kind}_{x}" / "policy.pt", weights_only=True)
    assert marker["outputs"]["policy"] == f"{kind}_{x}/policy.pt" and "--policy" in marker["commands"][-2]
    handed = load_checkpoint(out / marker["outputs"]["checkpoint"])
    assert (kept["stage"], kept["task"], kept["iteration"]) == (kind, f"primitive_{x}", handed["iteration"])
    assert "critic_state_dict" not in kept and "optimizer_state_dict" not in kept and "curriculum" not in kept
  assert all((out / f"{kind}_{x}" / "run_1" / "model_final.pt").is_file()
             for kind in ("teacher", "student") for x in "bcd")

  a = _marker(out, "teacher_a")  # two budgets: run_1 (iteration 0), then run_2 resumed from it
  assert a["iterations"] == 2 and a["outputs"]["checkpoint"] == "teacher_a/run_2/model_final.pt"
  assert "--resume" in a["commands"][1] and a["notes"] == "2 runs, 2 budgets"
  runs = json.loads((out / "teacher_a" / "runs.json").read_text())
  assert [(r["round"], r["ended"], r["from_iteration"]) for r in runs] == [(1, "budget", 0), (2, "budget", 1)]
  for x in "abcd":
    student = _marker(out, f"student_{x}")  # distilled for real from the (faked) teachers
    assert student["iterations"] == 1 and student["samples"] == 64 and 0.0 <= student["success"] <= 1.0
    ck = load_checkpoint(out / student["outputs"]["checkpoint"])
    assert ck["stage"] == "student" and ck["task"] == f"primitive_{x}"
    distilled = json.loads(ck["config"])["student"]  # each task's student defaults, under --set-student
    assert (distilled["loss"], distilled["train_pi"]) == (("both", True) if x in "ab" else ("latent", False))
    assert distilled["num_steps_per_env"] == 8 and ("pi_state_dict" in ck) == (x in "ab")
    assert "--stage student --teacher" in student["commands"][0]
  assert _marker(out, "bank_c")["success"] == 1.0
  b = _marker(out, "teacher_b")  # judged, chained and distilled from its best checkpoint
  assert b["outputs"]["checkpoint"] == "teacher_b/run_1/model_best.pt" and "model_best.pt of iteration 0" in b["notes"]
  assert load_bank(out / "bank_c" / "bank.npz").source.endswith("@model_best.pt")
  assert _marker(out, "teacher_c")["outputs"]["checkpoint"] == "teacher_c/run_1/model_final.pt"

  chain = _marker(out, "chain_eval")
  assert set(chain["success"]) == {"teachers", "students"}
  reports = [json.loads((out / chain["outputs"][k]).read_text()) for k in ("teachers", "students")]
  assert reports[0]["per_world"]["shape"] == reports[1]["per_world"]["shape"] and reports[0]["worlds"] == 8
  assert [p["policy"] for p in reports[1]["primitives"]] == ["student"] * 4
  assert reports[0]["tasks"] == [f"primitive_{x}" for x in "abcd"]
  rows = list(csv.DictReader((out / "grid" / "grid.csv").open()))
  assert len(rows) == 30 and (out / "grid" / "grid.png").read_bytes()[:4] == b"\x89PNG"
  assert _marker(out, "grid")["success"] == 0.0 and "--per-shape 1 --num-envs 8" in _marker(out, "grid")["commands"][0]
  assert (out / "tsne" / "tsne.png").read_bytes()[:4] == b"\x89PNG"
  assert _marker(out, "tsne")["notes"] == "18 latents of student_a"

  before = {p: p.stat().st_mtime_ns for p in out.rglob("done.json")}
  code, text, _ = _call(capsys, out)
  assert code == 0 and "every stage" in text and "is done" in text and len(trained) == 4
  assert {p: p.stat().st_mtime_ns for p in before} == before
  code, _, err = _call(capsys, out, "--more-minutes", "teacher_b")
  assert code == 2 and len(err) == 1 and "--more-minutes teacher_b: bank_c, teacher_c" in err[0]


# -- without simulation ------------------------------------------------------------------------

def _stored(out: Path, **config) -> None:
  out.mkdir()
  cfg = pipeline.PipelineConfig(num_envs=8, eval_envs=8, **config)
  (out / "pipeline.json").write_text(json.dumps({"format": pipeline.FORMAT, "version": pipeline.VERSION,
                                                 "config": dataclasses.asdict(cfg)}))


def test_another_configuration_is_refused_naming_every_differing_key(tmp_path, capsys):
  out = tmp_path / "skill"
  _stored(out, set_teacher=("reward.w_det=10.0",))
  capsys.readouterr()
  assert main(["pipeline", "--out", str(out), "--device", "cpu", "--num-envs", "16", "--minutes-per-stage", "7"]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "--num-envs (stored 8, given 16)" in err[0]
  assert "--minutes-per-stage (stored 60, given 7)" in err[0]
  assert "--set-teacher" not in err[0] and sorted(p.name for p in out.iterdir()) == ["pipeline.json"]


@pytest.mark.parametrize("args, message, stored", [
  (["--more-minutes", "teacher_a"], "--more-minutes teacher_a: the stage is not done yet", True),
  (["--more-minutes", "bank_b"], "invalid choice: 'bank_b'", True),
  (["--set-teacher", "algorithm.no_such_key=1"], "no_such_key", False),
  (["--set-student", "learning_rate=fast"], "learning_rate", False),
  (["--stop-at", "1.5"], "expected a share in (0, 1], got 1.5", False),
  (["--set-teacher", "e:reward.w_span=2"], "a prefix names the primitive it is for", False),
  (["--set-teacher", "b:reward.no_such_key=2"], "no_such_key", False),
  (["--set-student", "d:loss=neither"], "loss", False),
])
def test_bad_input_is_one_line_and_changes_nothing(tmp_path, capsys, args, message, stored):
  """Checked before the folder is created or touched."""
  out = tmp_path / "skill"
  if stored:
    _stored(out)
  capsys.readouterr()
  assert main(["pipeline", "--out", str(out), "--device", "cpu", *args]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and message in err[0], err
  assert sorted(p.name for p in out.iterdir()) == ["pipeline.json"] if stored else not out.exists()


def test_a_prefixed_set_reaches_its_primitive_alone():
  cfg = pipeline.PipelineConfig(num_envs=8, eval_envs=8, set_teacher=("reward.w_det=10.0", "b:reward.w_span=2.0"),
                                set_student=("c:loss=both", "learning_rate=1e-3"))
  assert cfg.teacher_overrides("primitive_b") == ("reward.w_det=10.0", "reward.w_span=2.0")
  assert cfg.teacher_overrides("primitive_c") == ("reward.w_det=10.0",)
  assert cfg.student_config("primitive_c").loss == "both" and cfg.student_config("primitive_c").learning_rate == 1e-3
  assert cfg.student_config("primitive_d").loss == "latent"


def test_a_pipeline_stored_before_stop_at_resumes_without_it(tmp_path):
  out = tmp_path / "skill"
  _stored(out)
  stored = json.loads((out / "pipeline.json").read_text())
  del stored["config"]["stop_at"]  # a folder written before the option existed
  (out / "pipeline.json").write_text(json.dumps(stored))
  cfg, was_stored = pipeline.resolve_config(out, {"num_envs": 8}, {})
  assert was_stored and cfg.stop_at is None and cfg.num_envs == 8
  with pytest.raises(ApricotError, match=r"--stop-at \(stored none, given 0.9\)"):
    pipeline.resolve_config(out, {"stop_at": 0.9}, {})


def test_a_folder_that_is_no_pipeline_is_refused(tmp_path, capsys):
  (tmp_path / "notes.txt").write_text("mine")
  capsys.readouterr()
  assert main(["pipeline", "--out", str(tmp_path), "--device", "cpu"]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "holds files but no pipeline.json" in err[0]
  assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_a_teacher_stage_notes_its_hand_over_test():
  held = {"handover_finger": "T", "handover_lift": {"tested": 64, "ended": 55, "by_depth": {"20": [22, 22]}}}
  assert pipeline.handover_note(held) == "; T lifted: 55 of 64 ends end early"
  assert pipeline.handover_note({"handover_finger": None, "handover_lift": None}) == ""  # primitive_d: none follows


def test_stages_and_what_each_is_built_on():
  names = [s.name for s in pipeline.STAGES]
  assert names == ["bank_a", "teacher_a", "bank_b", "teacher_b", "bank_c", "teacher_c", "bank_d", "teacher_d",
                   "student_a", "student_b", "student_c", "student_d", "chain_eval", "grid", "tsne"]
  assert pipeline._dependents("teacher_d") == ["student_d", "chain_eval", "grid"]
  assert pipeline._dependents("student_a") == ["chain_eval", "grid", "tsne"]
  table = pipeline.format_summary({"stages": [
    {"stage": "teacher_a", "status": "done", "iterations": 1200, "samples": 117_964_800, "wall_seconds": 3723.4,
     "success": 0.125, "notes": "1 run"},
    {"stage": "chain_eval", "status": "done", "success": {"teachers": 0.5, "students": None}},
    {"stage": "grid", "status": "pending"}]})
  lines = table.splitlines()
  assert lines[2] == "| teacher_a | done | 1,200 | 117,964,800 | 1:02:03 | 12.5 % | 1 run |"
  assert lines[3] == "| chain_eval | done | — | — | — | teachers 50.0 %, students n/a |  |"
  assert lines[4] == "| grid | pending | — | — | — | — |  |"
  assert lines[5] == "| all done | 2 of 3 | 1,200 | 117,964,800 | 1:02:03 | | the sum of the done stages |"
