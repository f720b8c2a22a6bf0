"""A run folder belongs to one run: an occupied folder is refused, --overwrite clears it (never
an input), a second concurrent run fails at start, a stale lock is taken over with a note."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from apricot.cli import main
from apricot.rl.run_folder import LOCK_NAME, RunFolderError, claim_run_folder


def test_a_folder_holding_a_run_is_refused_naming_resume(tmp_path):
  (tmp_path / "model_final.pt").write_bytes(b"run 1")
  with pytest.raises(RunFolderError, match="already holds a run.*--resume .*fresh folder.*--overwrite"):
    claim_run_folder(tmp_path)
  assert (tmp_path / "model_final.pt").read_bytes() == b"run 1" and not (tmp_path / LOCK_NAME).exists()


def test_overwrite_clears_the_old_run_but_never_an_input(tmp_path):
  (tmp_path / "model_3.pt").write_bytes(b"old")
  (tmp_path / "events.out.tfevents.1.host.0").write_bytes(b"old")
  (tmp_path / "notes.txt").write_text("mine")
  with pytest.raises(RunFolderError, match="--resume .* which --overwrite would delete"):
    claim_run_folder(tmp_path, overwrite=True, inputs={"--resume": str(tmp_path / "model_3.pt")})
  assert (tmp_path / "model_3.pt").exists()
  notes = []
  with claim_run_folder(tmp_path, overwrite=True, log=notes.append):
    assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK_NAME, "notes.txt"]
  assert "removed the previous run's 2" in notes[0]
  assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_a_second_run_into_a_locked_folder_fails_at_start(tmp_path):
  with claim_run_folder(tmp_path / "run"):
    with pytest.raises(RunFolderError, match="in use by another run \\(pid"):
      claim_run_folder(tmp_path / "run")
  with claim_run_folder(tmp_path / "run"):  # released: free again
    pass


def test_a_stale_lock_is_taken_over_with_a_note(tmp_path):
  (tmp_path / LOCK_NAME).write_text("pid 999999 on elsewhere\n")  # written, never flocked: its process is gone
  notes = []
  with claim_run_folder(tmp_path, log=notes.append):
    assert (tmp_path / LOCK_NAME).read_text().startswith("pid ")
  assert notes and "stale lock" in notes[0] and "pid 999999" in notes[0]


def test_a_log_dir_that_cannot_be_created_is_one_error(tmp_path):
  (tmp_path / "file").write_text("x")
  with pytest.raises(RunFolderError, match="cannot be created|not a folder"):
    claim_run_folder(tmp_path / "file" / "run")
  with pytest.raises(RunFolderError, match="not a folder"):
    claim_run_folder(tmp_path / "file")


def test_a_folder_created_for_a_run_that_fails_is_removed(tmp_path):
  folder = claim_run_folder(tmp_path / "new")
  folder.release()
  assert not (tmp_path / "new").exists()


def test_train_refuses_an_occupied_log_dir_before_any_work(tmp_path, capsys, bank_file):
  run = tmp_path / "run"
  run.mkdir()
  (run / "model_final.pt").write_bytes(b"the first run")
  capsys.readouterr()
  assert main(["train", "--task", "primitive_c", "--num-envs", "4", "--device", "cpu", "--log-dir", str(run),
               "--bank", str(bank_file)]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "already holds a run" in err[0] and "--resume" in err[0]
  assert sorted(p.name for p in run.iterdir()) == ["model_final.pt"]


@pytest.mark.slow
def test_two_concurrent_runs_into_one_folder(tmp_path, bank_file):
  """A run holds the folder (here a process that claimed it); `apricot train` into it fails at
  start with one line, and the holder's files stay."""
  holder = subprocess.Popen([sys.executable, "-c",
                             "import sys, time; from apricot.rl.run_folder import claim_run_folder\n"
                             f"f = claim_run_folder({str(tmp_path / 'run')!r}); print('held', flush=True); "
                             "time.sleep(120)"], stdout=subprocess.PIPE, text=True)
  try:
    assert holder.stdout.readline().strip() == "held"
    start = time.time()
    out = subprocess.run([sys.executable, "-m", "apricot.cli", "train", "--task", "primitive_c", "--num-envs", "4",
                          "--device", "cpu", "--log-dir", str(tmp_path / "run"), "--bank", str(bank_file)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and f"in use by another run (pid {holder.pid}" in lines[0]
    assert "Learning iteration" not in out.stdout and time.time() - start < 120
  finally:
    holder.kill()
    holder.wait()
  # the holder was killed: its lock is stale now and the next run takes it over
  notes = []
  with claim_run_folder(tmp_path / "run", log=notes.append):
    pass
  assert "stale lock" in notes[0]
