"""`apricot curves`: logged scalars of a run and its resumed run, merged by iteration."""

from __future__ import annotations

import csv
import os
import time

import pytest
from torch.utils.tensorboard import SummaryWriter

from apricot.cli import main


def _write_run(folder, steps, stage_of, mtime):
  folder.mkdir(parents=True)
  writer = SummaryWriter(log_dir=str(folder))
  for s in steps:
    writer.add_scalar("Episode/mean_stage", stage_of(s), s)
    writer.add_scalar("Termination/dropped", 0.5, s)
  writer.close()
  for f in folder.iterdir():
    os.utime(f, (mtime, mtime))


def test_a_resumed_run_merges_by_iteration_and_the_later_file_wins(tmp_path, capsys):
  now = time.time()
  _write_run(tmp_path / "first", range(0, 5), lambda s: 0.1 * s, now - 100)
  _write_run(tmp_path / "resumed", range(4, 8), lambda s: 1.0 + s, now)
  out_csv, out_png = tmp_path / "c.csv", tmp_path / "c.png"
  assert main(["curves", str(tmp_path / "resumed"), str(tmp_path / "first"), "--csv", str(out_csv), "--png", str(out_png)]) == 0
  rows = list(csv.DictReader(out_csv.open()))
  assert [int(r["iteration"]) for r in rows] == list(range(8))
  stage = [float(r["Episode/mean_stage"]) for r in rows]
  assert stage[:4] == pytest.approx([0.0, 0.1, 0.2, 0.3])
  assert stage[4:] == pytest.approx([5.0, 6.0, 7.0, 8.0])  # iteration 4 from the later file
  assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
  assert "iterations 0..7 from 2 event file(s)" in capsys.readouterr().out


@pytest.mark.parametrize("case, message", [
  ("missing", "run folder not found"),
  ("empty", "no tensorboard event files"),
  ("corrupt", "no scalars logged"),
  ("no_output", "nothing to write"),
])
def test_bad_input_is_one_clear_line(case, message, tmp_path, capsys):
  run = tmp_path / "run"
  if case != "missing":
    run.mkdir()
  if case == "corrupt":
    (run / "events.out.tfevents.1.host").write_bytes(b"not an event file")
  if case == "no_output":
    _write_run(tmp_path / "ok", range(2), float, time.time())
    run = tmp_path / "ok"
  args = [str(run)] + ([] if case == "no_output" else ["--csv", str(tmp_path / "x.csv")])
  assert main(["curves", *args]) == 2
  err = capsys.readouterr().err.strip()
  assert message in err and len(err.splitlines()) == 1
  assert not (tmp_path / "x.csv").exists()


def test_the_figure_shows_what_the_run_logged():
  from apricot.tools.curves import figure

  teacher = {"Episode/success_rate": {0: 0.0, 1: 0.5}, "Termination/roll": {0: 0.2, 1: 0.1}}
  student = {**teacher, "Loss/latent_mse": {i: 1.0 / (i + 1) for i in range(10)},
             "Eval/student_success": {0: 0.3, 9: 0.7}, "Eval/teacher_success": {0: 0.7, 9: 0.7}}
  titles = lambda fig: [ax.get_title() for ax in fig.axes]
  t, s = titles(figure(teacher, "t")), titles(figure(student, "s"))
  assert not any("latent" in x or "same starts" in x for x in t)
  assert len(s) == len(t) + 2 and "latent" in s[0] and "same starts" in s[1]
  evals = figure(student, "s").axes[1].lines
  assert [ln.get_label() for ln in evals] == ["student_success", "teacher_success"]
  assert all(ln.get_marker() == "o" for ln in evals)  # two evaluations in ten iterations: marked points
  assert figure(student, "s").axes[0].lines[0].get_marker() in (None, "None", "")
