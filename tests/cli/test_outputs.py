"""No input is ever an output, and every write is atomic: same path in and out, devices and
folders as outputs, symbolic links, file modes, a full disk, out-of-range seeds."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest

from apricot.cli import main
from apricot.errors import ApricotError
from apricot.files import FileWriteError, atomic_write, save_text


def _one_line_exit_2(capsys, args, message):
  capsys.readouterr()
  assert main([str(a) for a in args]) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], lines
  assert "Traceback" not in lines[0]


@pytest.mark.parametrize("make_args", [
  lambda f: ["export", "--checkpoint", f, "--onnx", f],
  lambda f: ["scene", "--out", f, "--bank", f],
  lambda f: ["states", "--from-checkpoint", f, "--task", "primitive_b", "--out", f],
  lambda f: ["crossing-starts", "--bank", f, "--out", f],
  lambda f: ["eval", "--checkpoint", f, "--json", f],
  lambda f: ["compare", "--method", f"x={f}", "--csv", f],
  lambda f: ["tsne", "--checkpoint", f, "--out", f],
  lambda f: ["play", "--checkpoint", f, "--usd", f],
  lambda f: ["grasp-search", "--init", f, "--out", f],
])
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(tmp_path, capsys, make_args):
  f = tmp_path / "input.bin"
  f.write_bytes(b"precious")
  _one_line_exit_2(capsys, make_args(f), "is the input")
  assert f.read_bytes() == b"precious" and sorted(tmp_path.iterdir()) == [f]


def test_an_output_through_a_link_or_a_hard_link_to_the_input_is_refused(tmp_path, capsys):
  f = tmp_path / "bank.npz"
  f.write_bytes(b"precious")
  (tmp_path / "link.xml").symlink_to(f)
  os.link(f, tmp_path / "hard.xml")
  _one_line_exit_2(capsys, ["scene", "--out", tmp_path / "link.xml", "--bank", f], "is the input")
  _one_line_exit_2(capsys, ["scene", "--out", tmp_path / "hard.xml", "--bank", f], "is the input")
  _one_line_exit_2(capsys, ["eval", "--checkpoint", f, "--json", tmp_path / "a.json", "--csv", tmp_path / "a.json"],
                   "are the same file")
  assert f.read_bytes() == b"precious"


def test_curves_refuses_to_write_over_an_event_file(tmp_path, capsys):
  event = tmp_path / "events.out.tfevents.1.host.0"
  event.write_bytes(b"events")
  _one_line_exit_2(capsys, ["curves", tmp_path, "--csv", event], "event file")
  assert event.read_bytes() == b"events"


@pytest.mark.parametrize("target, message", [("/dev/null", "a device, not a regular file"),
                                             ("{tmp}", "is a folder")])
def test_devices_and_folders_are_refused_as_outputs(tmp_path, capsys, target, message):
  _one_line_exit_2(capsys, ["scene", "--out", target.replace("{tmp}", str(tmp_path))], message)


def test_devices_and_folders_are_refused_as_inputs(tmp_path, capsys):
  _one_line_exit_2(capsys, ["scene", "--out", tmp_path / "s.xml", "--bank", tmp_path], "is a folder, not a regular file")
  _one_line_exit_2(capsys, ["export", "--checkpoint", "/dev/zero", "--onnx", tmp_path / "o.onnx"], "a device")


@pytest.mark.parametrize("value", ["-1", "2147483648", "1e3", "seven"])
def test_seeds_outside_int32_are_refused(tmp_path, capsys, value):
  _one_line_exit_2(capsys, ["states", "--num-envs", "2", "--out", tmp_path / "b.npz", "--seed", value], "seed")
  assert not (tmp_path / "b.npz").exists()


def test_atomic_write_keeps_the_mode_and_writes_through_a_link(tmp_path):
  target = tmp_path / "real.txt"
  target.write_text("old")
  target.chmod(0o644)
  link = tmp_path / "link.txt"
  link.symlink_to(target)
  save_text(link, "new")
  assert link.is_symlink() and target.read_text() == "new"
  assert target.stat().st_mode & 0o777 == 0o644
  fresh = tmp_path / "fresh.txt"
  save_text(fresh, "x")
  umask = os.umask(0)
  os.umask(umask)
  assert fresh.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
  assert sorted(p.name for p in tmp_path.iterdir()) == ["fresh.txt", "link.txt", "real.txt"]


def test_atomic_write_refuses_a_device():
  with pytest.raises(FileWriteError, match="a device"):
    save_text("/dev/null", "x")


@pytest.mark.parametrize("error", [OSError(errno.ENOSPC, "No space left on device"),
                                   OSError(errno.EDQUOT, "Disk quota exceeded")])
def test_a_full_disk_leaves_the_old_file_whole_and_is_one_error(tmp_path, error):
  path = tmp_path / "ckpt.pt"
  path.write_bytes(b"old checkpoint")

  def write(tmp):
    Path(tmp).write_bytes(b"half")
    raise error

  with pytest.raises(FileWriteError, match="previous file is unchanged") as info:
    atomic_write(path, write)
  assert isinstance(info.value, ApricotError) and "\n" not in str(info.value)
  assert path.read_bytes() == b"old checkpoint" and sorted(tmp_path.iterdir()) == [path]


def test_a_full_disk_during_a_command_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, bank_file):
  """`apricot scene` writes atomically now: the injected write error leaves the old scene."""
  import apricot.files as files

  out = tmp_path / "scene.xml"
  out.write_text("<mujoco/>")

  def full(fd):
    raise OSError(errno.ENOSPC, "No space left on device")

  monkeypatch.setattr(files.os, "fsync", full)
  _one_line_exit_2(capsys, ["scene", "--out", out, "--bank", bank_file], "No space left on device")
  assert out.read_text() == "<mujoco/>" and sorted(tmp_path.iterdir()) == [out]


def test_a_torch_write_failure_on_a_full_disk_is_reported_as_such(tmp_path, monkeypatch):
  """torch.save to a path reports a full disk as a RuntimeError of its stream writer."""
  import apricot.files as files

  def fail(tmp):
    raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598")

  monkeypatch.setattr(files, "_out_of_space", lambda folder: True)
  with pytest.raises(FileWriteError, match="no space left"):
    atomic_write(tmp_path / "x.pt", fail)
  assert not list(tmp_path.iterdir())


def test_a_chain_judged_by_the_half_turn_must_be_whole():
  from apricot.cli.evaluate import check_half_turn

  class P:
    def __init__(self, task):
      self.task = task

  with pytest.raises(ApricotError, match="does not go on to primitive_d"):
    check_half_turn([P("primitive_a"), P("primitive_b"), P("primitive_c")])
  with pytest.raises(ApricotError, match="does not go from the grasp"):
    check_half_turn([P("primitive_b"), P("primitive_c"), P("primitive_d")])
  check_half_turn([P(t) for t in ("primitive_a", "primitive_b", "primitive_c", "primitive_d")])
  check_half_turn([P("baseline_a")])
  check_half_turn([P("primitive_a")])  # one policy is judged as it is


def test_the_scene_writer_is_atomic(tmp_path, monkeypatch):
  import apricot.sim.scene as scene

  out = tmp_path / "scene.xml"
  out.write_text("old")
  monkeypatch.setattr(scene, "save_text", lambda path, text: (_ for _ in ()).throw(FileWriteError("full")))
  with pytest.raises(FileWriteError):
    scene.write_scene_xml(out)
  assert out.read_text() == "old"
  np.testing.assert_equal(sorted(tmp_path.iterdir()), [out])
