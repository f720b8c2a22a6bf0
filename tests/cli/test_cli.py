"""The command line: a bank written by `apricot states`, and bad input (one line, exit 2)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from apricot.cli import main
from apricot.sim.bank import BANK_VERSION, BankError, load_bank, save_bank


def _run(*args):
  return subprocess.run([sys.executable, "-m", "apricot.cli", *args], capture_output=True, text=True, timeout=600)


def test_states_writes_a_loadable_bank(tmp_path, capsys):
  out = tmp_path / "bank.npz"
  assert main(["states", "--num-envs", "9", "--out", str(out), "--device", "cpu", "--seed", "4"]) == 0
  text = capsys.readouterr().out
  assert "d20.0_e0.1" in text and "wrote" in text
  bank = load_bank(out, nq=23, nv=22, nu=13)
  assert len(bank) >= 1
  assert bank.qpos.shape[1] == 23 and bank.contacts.shape[1] == 12
  assert np.all((bank.friction >= 0.7) & (bank.friction <= 1.3))


@pytest.mark.parametrize("args, message", [
  (["states", "--num-envs", "0", "--out", "{tmp}/b.npz"], "positive integer"),
  (["states", "--num-envs", "-3", "--out", "{tmp}/b.npz"], "positive integer"),
  (["states", "--num-envs", "many", "--out", "{tmp}/b.npz"], "positive integer"),
  (["states", "--num-envs", "4", "--out", "{tmp}/missing/b.npz"], "output folder does not exist"),
  (["states", "--num-envs", "4", "--out", "{tmp}/b.npz", "--shape-set", "blobs"], "unknown shape set"),
  (["states", "--num-envs", "4", "--out", "{tmp}/b.npz", "--device", "tpu"], "unknown device"),
  (["frobnicate"], "invalid choice"),
])
@pytest.mark.slow
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
  existing = tmp_path / "b.npz"
  existing.write_bytes(b"keep me")
  args = [a.replace("{tmp}", str(tmp_path)) for a in args]
  proc = _run(*args)
  assert proc.returncode == 2, proc.stderr
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], proc.stderr
  assert "Traceback" not in proc.stderr
  assert existing.read_bytes() == b"keep me"


@pytest.mark.slow
def test_cuda_without_gpu_is_a_clear_error(tmp_path):
  import warp as wp

  if wp.is_cuda_available():
    pytest.skip("a GPU is present")
  proc = _run("states", "--num-envs", "2", "--out", str(tmp_path / "b.npz"), "--device", "cuda")
  assert proc.returncode == 2 and "no CUDA device" in proc.stderr
  assert not (tmp_path / "b.npz").exists()


def test_bank_files_are_validated(tmp_path, bank_report):
  good = tmp_path / "good.npz"
  save_bank(good, bank_report.bank)
  assert len(load_bank(good, nq=23)) == len(bank_report.bank)
  with pytest.raises(BankError, match="nq|shape"):
    load_bank(good, nq=30)
  old = tmp_path / "old.npz"
  data = dict(np.load(good))
  data["version"] = np.array(BANK_VERSION + 1)
  np.savez(old, **data)
  with pytest.raises(BankError, match="version"):
    load_bank(old)
  data["version"] = np.array(1)  # made from the grasp before the upright search
  np.savez(old, **data)
  with pytest.raises(BankError, match="made before the upright grasp.*apricot states --out"):
    load_bank(old)
  corrupt = tmp_path / "corrupt.npz"
  corrupt.write_bytes(good.read_bytes()[:100])
  with pytest.raises(BankError, match="not a readable"):
    load_bank(corrupt)
  with pytest.raises(BankError, match="not found"):
    load_bank(tmp_path / "nope.npz")
  pickled = tmp_path / "pickled.npz"
  np.savez(pickled, format=np.array("apricot-bank"), version=np.array(BANK_VERSION), qpos=np.array([object()]))
  with pytest.raises(BankError):
    load_bank(pickled)


def test_scene_writes_an_mjcf_with_a_held_grasp_keyframe(tmp_path, bank_file, bank_report):
  import mujoco

  out = tmp_path / "scene.xml"
  assert main(["scene", "--out", str(out), "--bank", str(bank_file)]) == 0
  m = mujoco.MjModel.from_xml_path(str(out))
  assert m.nkey == 1 and m.nmesh == 33 and m.nu == 13
  row = int(np.flatnonzero(bank_report.bank.shape_id == 0)[0])
  # MJCF stores 6 significant digits
  np.testing.assert_allclose(m.key_qpos[0], bank_report.bank.qpos[row], rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(m.key_ctrl[0], bank_report.bank.ctrl[row], rtol=1e-5, atol=1e-6)
  plain = tmp_path / "plain.xml"
  assert main(["scene", "--out", str(plain)]) == 0
  assert mujoco.MjModel.from_xml_path(str(plain)).nkey == 0


# -- apricot play --video / --viewer: bad input before any rollout -----------------------------

PLAY_BAD = [
  (["--video", "{tmp}/nowhere/v.gif"], "output folder does not exist"),
  (["--video", "{tmp}/v.avi"], "--video must end in .gif, .mp4"),
  (["--video", "{tmp}/v.gif", "--size", "480"], "--size needs WIDTHxHEIGHT"),
  (["--video", "{tmp}/v.gif", "--size", "0x360"], "width and height must be 32..4096"),
  (["--video", "{tmp}/v.mp4", "--size", "481x360"], "needs an even width and height"),
  (["--video", "{tmp}/v.gif", "--worlds", "0,4", "--num-envs", "3"], "needs at least 5 worlds"),
  (["--video", "{tmp}/v.gif", "--worlds", "2,2"], "distinct non-negative indices"),
  (["--video", "{tmp}/v.gif", "--camera", "1,2,3,4"], "AZIMUTH,ELEVATION[,DISTANCE]"),
  (["--video", "{tmp}/v.gif", "--camera", "front"], "the scene has no such camera"),
  (["--video", "{tmp}/v.gif", "--viewer"], "give one of --usd FILE, --video FILE or --viewer, not --video and --viewer"),
  ([], "give one of --usd FILE, --video FILE or --viewer"),
  (["--usd", "{tmp}/r.usd", "--size", "64x48"], "--size and --fps go with --video"),
  (["--viewer", "--worlds", "0,1"], "--viewer shows one world"),
  (["--video", "{ckpt}"], "is the input"),
]


@pytest.mark.parametrize("args, message", PLAY_BAD, ids=[f"play-{i}" for i in range(len(PLAY_BAD))])
def test_play_video_and_viewer_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
  ckpt = tmp_path / "A.pt"
  ckpt.write_bytes(b"a checkpoint")
  before = sorted(tmp_path.iterdir())
  args = [a.format(tmp=tmp_path, ckpt=ckpt) for a in args]
  assert main(["play", "--checkpoint", str(ckpt), *args, "--device", "cpu"]) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], lines
  assert sorted(tmp_path.iterdir()) == before and ckpt.read_bytes() == b"a checkpoint"  # nothing written


def test_play_without_a_rendering_backend_or_a_display_says_what_is_missing(tmp_path, capsys, monkeypatch):
  from apricot.tools import video

  ckpt = tmp_path / "A.pt"
  ckpt.write_bytes(b"a checkpoint")
  monkeypatch.delenv("MUJOCO_GL", raising=False)
  monkeypatch.setattr(video, "_loadable", lambda names: False)
  video.gl_backend.cache_clear()
  try:
    assert main(["play", "--checkpoint", str(ckpt), "--video", str(tmp_path / "v.gif"), "--device", "cpu"]) == 2
  finally:
    video.gl_backend.cache_clear()
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and "no OpenGL library" in lines[0] and "libegl1" in lines[0] and "libosmesa6" in lines[0]
  monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # the video extra not installed
  assert main(["play", "--checkpoint", str(ckpt), "--video", str(tmp_path / "v.mp4"), "--device", "cpu"]) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and 'pip install -e ".[video]"' in lines[0], lines
  monkeypatch.delenv("DISPLAY", raising=False)
  monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
  assert main(["play", "--checkpoint", str(ckpt), "--viewer", "--device", "cpu"]) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and "--viewer needs a display" in lines[0], lines
  assert sorted(tmp_path.iterdir()) == [ckpt]
