"""`apricot play --video` and `--viewer` on the CPU: a short rollout written as GIF and MP4 at the
requested size and frame count, frames that follow the hand, and the live loop under a stand-in
viewer (pause, one step, restart)."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from PIL import Image, ImageSequence

from apricot.errors import ApricotError
from apricot.rl.policy import load_policy
from apricot.tools import video
from apricot.tools import viewer as live
from eval.test_evaluate import ckpts  # noqa: F401  (the 1-iteration checkpoints A … D, a fixture)

TILE = (160, 120)


def _gif_frames(path):
  with Image.open(path) as im:
    assert im.info["duration"] == 50  # 20 fps: the control rate
    return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


def _mp4_frames(path):
  ffmpeg = pytest.importorskip("imageio_ffmpeg")
  reader = ffmpeg.read_frames(str(path))
  meta = next(reader)
  w, h = meta["size"]
  assert meta["fps"] == pytest.approx(20.0)
  return [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in reader]


def _below_captions(frame):
  """Each tile's lower half: the hand and object, no caption text."""
  h = TILE[1]
  return np.concatenate([frame[r * h + h // 2:(r + 1) * h] for r in range(frame.shape[0] // h)]).astype(int)


# -- options and writers without a rollout ---------------------------------------------------

def test_size_and_camera_options():
  assert video.parse_size("480x360") == (480, 360) and video.parse_size("64X48") == (64, 48)
  for bad in ("480", "x360", "0x360", "480x-3", "10x10", "9000x100", "axb"):
    with pytest.raises(ApricotError, match="--size"):
      video.parse_size(bad)
  assert video.parse_camera(None) is None
  assert video.parse_camera("90,-20") == (90.0, -20.0, video.DEFAULT_VIEW[2])
  assert video.parse_camera("90,-20,0.5") == (90.0, -20.0, 0.5)
  for bad, message in (("1,2,3,4", "AZIMUTH"), ("1,nan", "finite"), ("1,2,-1", "positive"), ("front", "no such camera")):
    with pytest.raises(ApricotError, match=message):
      video.parse_camera(bad)
  with pytest.raises(ApricotError, match="even width and height"):
    video.check_video_path("v.mp4", (161, 120))
  with pytest.raises(ApricotError, match=r"\.gif, \.mp4"):
    video.check_video_path("v.avi", TILE)


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_frames_are_written_as_given(tmp_path, suffix):
  if suffix == ".mp4":
    pytest.importorskip("imageio_ffmpeg")
  rng = np.random.default_rng(0)
  frames = [np.full((48, 64, 3), 40 * i, np.uint8) for i in range(6)]
  frames[3][10:20, 10:30] = rng.integers(0, 255, (10, 20, 3))
  path = tmp_path / f"v{suffix}"
  assert video.write_video(path, iter(frames), 20.0) == 6
  got = _gif_frames(path) if suffix == ".gif" else _mp4_frames(path)
  assert len(got) == 6 and got[0].shape == (48, 64, 3)
  assert [round(float(np.median(g)) / 40) for g in got] == list(range(6))
  assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary file left


def test_no_rendering_backend_names_what_to_install(monkeypatch):
  monkeypatch.delenv("MUJOCO_GL", raising=False)
  monkeypatch.setattr(video, "_loadable", lambda names: False)
  video.gl_backend.cache_clear()
  try:
    with pytest.raises(ApricotError) as err:
      video.gl_backend()
  finally:
    video.gl_backend.cache_clear()
  assert "libegl1" in str(err.value) and "libosmesa6" in str(err.value) and "\n" not in str(err.value)
  monkeypatch.setenv("MUJOCO_GL", "wgl")
  with pytest.raises(ApricotError, match="egl or osmesa"):
    video.gl_backend()


def test_keys_pause_step_and_restart():
  c = live.Controls()
  assert c.take() == "step" and c.take() == "step"  # running: a step every iteration
  c.key(live.KEY_RIGHT)  # no single steps while running
  c.key(live.KEY_SPACE)
  assert c.paused and c.take() is None and c.take() is None
  c.key(live.KEY_RIGHT)
  c.key(live.KEY_RIGHT)
  assert [c.take(), c.take(), c.take()] == ["step", "step", None]
  c.key(live.KEY_BACKSPACE)
  assert c.take() == "restart" and c.take() is None and c.paused  # a restart keeps the pause
  c.key(live.KEY_R)
  c.key(live.KEY_SPACE)
  assert c.take() == "restart" and c.take() == "step"


class StandIn:
  """A viewer for the loop: runs `iterations` times, pressing `keys[i]` after iteration i and
  noting the world's step count and state at each sync."""

  def __init__(self, world, controls, iterations, keys=None):
    self.world, self.controls, self.left, self.keys = world, controls, iterations, keys or {}
    self.synced, self.qpos, self.texts, self.locked = [], [], [], False
    self._i = 0

  def is_running(self):
    return self._i < self.left

  @contextlib.contextmanager
  def lock(self):
    self.locked = True
    yield
    self.locked = False

  def set_texts(self, texts):
    self.texts.append(texts[2])

  def sync(self):
    assert not self.locked
    self.synced.append(self.world.steps)
    self.qpos.append(np.array(self.world.data.qpos))
    for k in self.keys.get(self._i, ()):
      self.controls.key(k)
    self._i += 1


class CountingWorld:
  """The LiveWorld interface with a counter for a state."""

  def __init__(self):
    self.steps, self.restarts = 0, 0
    self.data = type("D", (), {"qpos": np.zeros(1)})()

  def step(self):
    self.steps += 1

  def restart(self):
    self.steps, self.restarts = 0, self.restarts + 1

  def show(self):
    self.data.qpos = np.array([float(self.steps)])

  def caption(self, paused=False):
    return f"step {self.steps}" + (" paused" if paused else "")


def test_the_loop_follows_the_keys_with_a_stand_in_viewer():
  world, controls = CountingWorld(), live.Controls()
  keys = {2: [live.KEY_SPACE], 4: [live.KEY_RIGHT], 6: [live.KEY_R], 8: [live.KEY_SPACE]}
  view = StandIn(world, controls, 11, keys)
  live.run_loop(view, world, controls)
  # running 3 steps; paused (space after sync 2); one step; restart; paused still; running again
  assert view.synced == [1, 2, 3, 3, 3, 4, 4, 0, 0, 1, 2]
  assert world.restarts == 1 and [q[0] for q in view.qpos] == view.synced
  assert "paused" in view.texts[3] and "paused" not in view.texts[-1]


def test_tiles_show_each_world_under_its_caption(bank_report):
  bank, rows = bank_report.bank, [0, 1, 2]
  w, h = TILE
  with video.TiledRenderer(bank.shape_id[rows], TILE) as tiles:
    assert tiles.frame_size == (2 * w, 2 * h)  # three worlds: two columns, two rows
    text = tiles.frame(bank.qpos[rows], [video.caption(r, "s", "primitive_a", 7, 2) for r in rows])
    plain = tiles.frame(bank.qpos[rows], ["", "", ""])
  assert text.shape == (2 * h, 2 * w, 3) and text[h:, w:].max() == 0  # the fourth tile is empty
  for y, x in ((0, 0), (0, w), (h, 0)):
    corner = (slice(y, y + h // 4), slice(x, x + w // 2))
    white = lambda f: (f[corner].min(axis=-1) > 200).sum()  # noqa: E731
    assert white(text) > 20 and white(plain) == 0
    assert plain[y + h // 3:y + h, x:x + w].max() > 50  # the hand and object are drawn
  assert "R: stage 2 far side" in video.caption(0, "s", "primitive_a", 7, 2)
  assert "no crossing finger" in video.caption(0, "s", "baseline_a", 7, 0)


# -- a real rollout --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def recorded(ckpts, bank_report):  # noqa: F811
  """Primitive A then B over 3 worlds, worlds 0 and 2 recorded for 9 control steps."""
  bank = bank_report.bank.select(np.arange(3))
  policies = [load_policy(ckpts["A"]), load_policy(ckpts["B"])]
  rec, run = video.record(policies, bank, [0, 2], "cpu", 0, steps=9)
  return rec, run, bank


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_a_rollout_video_has_the_size_frames_and_motion(recorded, tmp_path, suffix):
  if suffix == ".mp4":
    pytest.importorskip("imageio_ffmpeg")
  rec, run, bank = recorded
  assert len(rec.frames) == len(rec.captions) == 10 and rec.tasks == ["primitive_a", "primitive_b"]
  assert all(0 <= s <= 3 for _, stage, _ in rec.captions for s in stage)
  path = tmp_path / f"roll{suffix}"
  frames, fps = video.render_video(path, rec, [0, 2], bank.shape_id[[0, 2]], TILE)
  assert (frames, fps) == (10, pytest.approx(20.0))
  got = _gif_frames(path) if suffix == ".gif" else _mp4_frames(path)
  assert len(got) == 10 and all(f.shape == (TILE[1], 2 * TILE[0], 3) for f in got)  # two tiles side by side
  hand = [_below_captions(f) for f in got]
  assert np.abs(hand[-1] - hand[0]).mean() > 0.2  # the hand moved
  assert max(np.abs(a - b).mean() for a, b in zip(hand, hand[1:])) > 0.05  # step by step
  assert bank.shape_id[0] != bank.shape_id[2]
  assert np.abs(got[0][:, :TILE[0]].astype(int) - got[0][:, TILE[0]:]).mean() > 0.3  # two shapes, two tiles
  assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


@pytest.mark.slow
def test_the_viewer_loop_plays_pauses_steps_and_restarts_a_real_world(ckpts, bank_report):  # noqa: F811
  bank = bank_report.bank.select(np.array([1]))
  world = live.LiveWorld([load_policy(ckpts["A"])], bank, "cpu", 0, world=1)
  start = world.qpos.copy()
  assert np.allclose(start, bank.qpos[0], atol=1e-6)
  controls = live.Controls()
  keys = {3: [live.KEY_SPACE], 5: [live.KEY_RIGHT], 7: [live.KEY_BACKSPACE], 8: [live.KEY_SPACE]}
  view = StandIn(world, controls, 11, keys)
  live.run_loop(view, world, controls)
  assert view.synced == [1, 2, 3, 4, 4, 4, 5, 5, 0, 1, 2]
  q = view.qpos
  assert np.abs(q[3] - q[0]).max() > 1e-4  # it moves while running
  assert np.array_equal(q[4], q[3]) and np.array_equal(q[5], q[3])  # paused: held
  assert np.abs(q[6] - q[5]).max() > 0  # one step
  assert np.allclose(q[8], start, atol=1e-6)  # restarted: the start state again
  assert "primitive_a  step 5" in view.texts[6] and "paused" in view.texts[6] and "world 1" in view.texts[0]
