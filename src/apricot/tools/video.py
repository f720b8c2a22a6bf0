"""`apricot play --video`: chosen worlds of a rollout (one policy or a chain) rendered with
MuJoCo's own offscreen renderer and written as a GIF or an MP4.

The rollout runs where --device says; the frames are drawn on the CPU afterwards from the
recorded qpos. Each chosen world gets the host model of its own object shape
(`tools.usd.world_model`, as the USD recorder does), a host MjData and a `mujoco.Renderer`; the
worlds are tiled into one frame per control step, each tile captioned with the world, its
primitive, the control step and the crossing finger's contact-state stage (the env's
`stage`, kernels/contact_state.py `stage_out`). A world whose episode ended holds its final
state, as in the USD stage.

The GL context: MUJOCO_GL if it is set, else EGL, else OSMesa (Mesa renders both without a
display). MuJoCo picks its context class once, when it is imported, and apricot imports it
long before a command runs, so the class chosen here is handed to each Renderer as it is built.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import importlib
import math
import os
import re
from pathlib import Path

import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from apricot.env.stats import CAUSES
from apricot.errors import ApricotError
from apricot.eval.chain import model_info, run_chain
from apricot.files import atomic_write
from apricot.kernels.contact_state import FINGER_NAMES
from apricot.sim.grasp import load_grasp
from apricot.sim.shapes import ALL_SHAPES
from apricot.tasks import get_task
from apricot.tools.usd import Recorder, world_model

VIDEO_SUFFIXES = (".gif", ".mp4")
DEFAULT_SIZE = (480, 360)
"""Pixels per world tile (width, height)."""
SIDE_RANGE = (32, 4096)
DEFAULT_VIEW = (150.0, -20.0, 0.45)
"""Free camera (azimuth, elevation [deg], distance [m]) around the held object: the crossing
fingers' side and the object's top face in view."""
LOOK_ABOVE = 0.09
"""m above the grasp's object position the camera looks at: the object and the fingertips."""
STAGE_NAMES = ("not crossed", "over the top", "far side", "attached")
"""stage_out 0..3 (kernels/contact_state.py)."""
BACKENDS = {
  "egl": (("libEGL.so.1", "libEGL.so"), "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri"),
  "osmesa": (("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"), "apt-get install libosmesa6"),
}
"""MUJOCO_GL value: (the libraries it loads, the Debian packages that provide them)."""
INSTALL_HINT = ("install Mesa's EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) or OSMesa "
                "(apt-get install libosmesa6, then set MUJOCO_GL=osmesa)")
MP4_HINT = 'writing .mp4 needs imageio-ffmpeg: pip install -e ".[video]" (or write a .gif)'


# -- options ---------------------------------------------------------------------------------

def parse_size(text: str) -> tuple[int, int]:
  """'WxH' → (W, H): pixels of one world's tile."""
  m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text or "")
  lo, hi = SIDE_RANGE
  if not m:
    raise ApricotError(f"--size needs WIDTHxHEIGHT in pixels (e.g. 480x360), got {text!r}")
  w, h = int(m.group(1)), int(m.group(2))
  if not (lo <= w <= hi and lo <= h <= hi):
    raise ApricotError(f"--size {text}: width and height must be {lo}..{hi} pixels")
  return w, h


def parse_camera(text: str | None):
  """None (the default view), a camera name of the scene, or 'AZIMUTH,ELEVATION[,DISTANCE]'
  (degrees, degrees, m) of a free camera around the held object."""
  if text is None:
    return None
  parts = [p.strip() for p in text.split(",")]
  try:
    values = [float(p) for p in parts]
  except ValueError:
    if len(parts) > 1:
      raise ApricotError(f"--camera needs AZIMUTH,ELEVATION[,DISTANCE] in degrees and metres, got {text!r}") from None
    mjm = model_info()[0]
    names = [mjm.camera(i).name for i in range(mjm.ncam)]
    if text not in names:
      have = f"its cameras: {', '.join(names)}" if names else "it has none"
      raise ApricotError(f"--camera {text!r}: the scene has no such camera ({have}); "
                         "give AZIMUTH,ELEVATION[,DISTANCE] for a free camera")
    return text
  if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
    raise ApricotError(f"--camera needs AZIMUTH,ELEVATION[,DISTANCE] (2 or 3 finite numbers), got {text!r}")
  if len(values) == 3 and values[2] <= 0:
    raise ApricotError(f"--camera distance must be positive, got {values[2]:g}")
  return (values[0], values[1], values[2] if len(values) == 3 else DEFAULT_VIEW[2])


def set_camera(cam: mujoco.MjvCamera, model: mujoco.MjModel, spec=None) -> mujoco.MjvCamera:
  """Point `cam` (a renderer's or the viewer's) as `spec` says (see parse_camera)."""
  if isinstance(spec, str):
    cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, spec)
    return cam
  az, el, dist = spec or DEFAULT_VIEW
  mujoco.mjv_defaultFreeCamera(model, cam)
  cam.lookat[:] = load_grasp().object_pos + np.array([0.0, 0.0, LOOK_ABOVE])
  cam.azimuth, cam.elevation, cam.distance = az, el, dist
  return cam


def check_video_path(path: Path, size: tuple[int, int]) -> None:
  """A suffix we write, and what writing it needs, before any work starts."""
  suffix = Path(path).suffix.lower()
  if suffix not in VIDEO_SUFFIXES:
    raise ApricotError(f"--video must end in {', '.join(VIDEO_SUFFIXES)}, got {Path(path).name}")
  if suffix == ".mp4":
    if size[0] % 2 or size[1] % 2:
      raise ApricotError(f"--size {size[0]}x{size[1]}: an .mp4 (H.264, yuv420p) needs an even width and height")
    _ffmpeg()


def _ffmpeg():
  try:
    import imageio_ffmpeg
  except ImportError:
    raise ApricotError(MP4_HINT) from None
  return imageio_ffmpeg


# -- the GL context --------------------------------------------------------------------------

def _loadable(names) -> bool:
  for name in names:
    try:
      ctypes.CDLL(name)
      return True
    except OSError:
      pass
  return False


@functools.lru_cache(maxsize=1)
def gl_backend() -> tuple[str, type]:
  """(MUJOCO_GL name, GLContext class) offscreen frames are drawn with: MUJOCO_GL's if set,
  else EGL, else OSMesa, whichever can make a context. ApricotError naming what to install if
  none can. Probing loads PyOpenGL's platform for good, so only the one chosen is tried."""
  want = os.environ.get("MUJOCO_GL", "").strip().lower()
  if want and want not in (*BACKENDS, "glfw"):
    raise ApricotError(f"MUJOCO_GL={want} cannot render offscreen frames: set MUJOCO_GL to egl or osmesa, or unset it")
  if want:
    backend = want
    if want in BACKENDS and not _loadable(BACKENDS[want][0]):
      raise ApricotError(f"MUJOCO_GL={want} but {BACKENDS[want][0][0]} is not installed: {BACKENDS[want][1]}")
  else:
    found = [b for b, (libs, _) in BACKENDS.items() if _loadable(libs)]
    if not found:
      raise ApricotError(f"no OpenGL library for offscreen rendering (neither EGL nor OSMesa): {INSTALL_HINT}")
    backend = found[0]
  try:
    cls = importlib.import_module(f"mujoco.{backend}").GLContext
    probe = cls(8, 8)
    probe.make_current()
    probe.free()
  except Exception as exc:  # a missing driver shows up as any of several error types
    why = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
    raise ApricotError(f"MUJOCO_GL={backend} could not make an OpenGL context ({why}); {INSTALL_HINT}") from None
  return backend, cls


@contextlib.contextmanager
def _context_class(cls):
  """mujoco.Renderer builds its context from the class MuJoCo chose at import; use ours."""
  holder = importlib.import_module(mujoco.Renderer.__module__).gl_context
  old = getattr(holder, "GLContext", None)
  holder.GLContext = cls
  try:
    yield
  finally:
    holder.GLContext = old


def new_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
  _, cls = gl_backend()
  model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
  model.vis.global_.offheight = max(model.vis.global_.offheight, height)
  try:
    with _context_class(cls):
      return mujoco.Renderer(model, height=height, width=width)
  except Exception as exc:
    raise ApricotError(f"could not start MuJoCo's renderer at {width}x{height}: {str(exc).strip()[:160]}") from None


# -- what the rollout did, per frame ----------------------------------------------------------

class CaptionRecorder(Recorder):
  """The USD recorder's qpos frames, plus per frame and chosen world: the primitive it is in,
  the crossing finger's stage now and how its episode ended ('' while it runs)."""

  def __init__(self, worlds, start_qpos: np.ndarray, tasks: list[str], max_steps: int | None = None):
    super().__init__(worlds, start_qpos, max_steps)
    self.tasks = list(tasks)
    n = len(self.worlds)
    self._primitive, self._stage, self._outcome = np.zeros(n, int), np.zeros(n, int), [""] * n
    self.captions = [self._snapshot()]
    """Per frame: (primitive index, stage, outcome) per chosen world."""

  def _snapshot(self):
    return self._primitive.copy(), self._stage.copy(), list(self._outcome)

  def __call__(self, env, ids: np.ndarray, new) -> bool:
    fresh = env is not self._env
    before = None if fresh else self._ended.copy()
    stop = super().__call__(env, ids, new)
    if fresh:  # the worlds that go on start the next primitive
      before = np.array([j < 0 for j in self._local])
      self._primitive[~before] = len(self.stage_starts) - 1
      for k in np.flatnonzero(~before):
        self._outcome[k] = ""
    moving = [k for k in range(len(self.worlds)) if not before[k]]
    if moving:
      rows = [self._local[k] for k in moving]
      self._stage[moving] = env.stage[rows].cpu().numpy()
      ended = new[rows].cpu().numpy()
      ok = ((env.final_success[rows] != 0) & (env.broken[rows] == 0)).cpu().numpy()
      cause, broken = env.cause[rows].cpu().numpy(), env.broken[rows].cpu().numpy()
      for k, e, s, c, b in zip(moving, ended, ok, cause, broken):
        if e:
          self._outcome[k] = outcome(bool(s), int(c), bool(b))
    self.captions.append(self._snapshot())
    return stop


def outcome(success: bool, cause: int, broken: bool) -> str:
  if success:
    return "succeeded"
  why = ["broken"] if broken else [c for b, c in enumerate(CAUSES) if cause & (1 << b)]
  return f"failed ({', '.join(why) or 'not reached'})"


def caption(world: int, shape: str, task: str, step: int, stage: int, result: str = "") -> str:
  """The lines drawn on a world's tile (and shown in the viewer)."""
  finger = get_task(task).crossing_finger
  crossing = "no crossing finger" if finger is None else f"{FINGER_NAMES[finger]}: stage {stage} {STAGE_NAMES[stage]}"
  return "\n".join([f"world {world}  {shape}", f"{task}  step {step}", crossing] + ([result] if result else []))


@functools.lru_cache(maxsize=8)
def _font(height: int):
  try:
    return ImageFont.load_default(size=max(9, height // 26))
  except TypeError:  # Pillow before 10.1: one bitmap size
    return ImageFont.load_default()


def draw_caption(img: np.ndarray, text: str) -> np.ndarray:
  """`text` at the tile's top left, white on a dark box."""
  im = Image.fromarray(img)
  draw = ImageDraw.Draw(im, "RGBA")
  font, pad = _font(img.shape[0]), max(2, img.shape[0] // 90)
  box = draw.multiline_textbbox((2 * pad, 2 * pad), text, font=font, spacing=pad)
  draw.rectangle((box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad), fill=(0, 0, 0, 150))
  draw.multiline_text((2 * pad, 2 * pad), text, font=font, fill=(255, 255, 255, 255), spacing=pad)
  return np.asarray(im)


# -- frames and files ------------------------------------------------------------------------

class TiledRenderer:
  """One offscreen renderer per chosen world (each its own object shape), tiled into one frame:
  ceil(sqrt(n)) columns, worlds left to right, top to bottom."""

  def __init__(self, shape_ids, size: tuple[int, int] = DEFAULT_SIZE, camera=None):
    self.width, self.height = size
    n = len(shape_ids)
    self.cols = math.ceil(math.sqrt(n))
    self.rows = math.ceil(n / self.cols)
    mjm = model_info()[0]
    self._tiles = []
    try:
      for s in shape_ids:
        m = world_model(mjm, int(s))
        r = new_renderer(m, self.width, self.height)
        self._tiles.append((m, mujoco.MjData(m), r, set_camera(mujoco.MjvCamera(), m, camera)))
    except BaseException:
      self.close()
      raise

  @property
  def frame_size(self) -> tuple[int, int]:
    return self.cols * self.width, self.rows * self.height

  def frame(self, qpos: np.ndarray, captions: list[str]) -> np.ndarray:
    """(H, W, 3) uint8: world k's tile shows qpos[k] under captions[k]."""
    out = np.zeros((self.rows * self.height, self.cols * self.width, 3), np.uint8)
    for k, ((m, d, r, cam), q, text) in enumerate(zip(self._tiles, qpos, captions)):
      d.qpos[:] = q
      mujoco.mj_forward(m, d)
      r.update_scene(d, camera=cam)
      y, x = divmod(k, self.cols)
      out[y * self.height:(y + 1) * self.height, x * self.width:(x + 1) * self.width] = draw_caption(r.render(), text)
    return out

  def close(self) -> None:
    for _, _, r, _ in self._tiles:
      r.close()
    self._tiles = []

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()


def write_video(path: Path, frames, fps: float) -> int:
  """Write the frames (an iterable of equal (H, W, 3) uint8 arrays, drawn as they are written)
  as a GIF (Pillow) or an MP4 (H.264 through imageio-ffmpeg's ffmpeg); atomic. Returns the frame count."""
  count = 0

  def counted():
    nonlocal count
    for f in frames:
      count += 1
      yield f

  if Path(path).suffix.lower() == ".gif":
    atomic_write(path, lambda tmp: _write_gif(tmp, counted(), fps))
  else:
    atomic_write(path, lambda tmp: _write_mp4(tmp, counted(), fps))
  return count


def _write_gif(tmp: str, frames, fps: float) -> None:
  # Quantised as they come: a palette frame holds a third of an RGB one.
  images = [Image.fromarray(f).quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
            for f in frames]
  if not images:
    raise ApricotError("no frames to write")
  images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000.0 / fps), loop=0)


def _write_mp4(tmp: str, frames, fps: float) -> None:
  writer = None
  try:
    for f in frames:
      if writer is None:  # the size comes with the first frame
        writer = _ffmpeg().write_frames(tmp, (f.shape[1], f.shape[0]), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                        quality=8, macro_block_size=1, ffmpeg_log_level="error",
                                        output_params=["-f", "mp4"])
        writer.send(None)
      writer.send(np.ascontiguousarray(f))
    if writer is None:
      raise ApricotError("no frames to write")
  finally:
    if writer is not None:
      writer.close()


def record(policies, bank, worlds, device, seed: int, steps: int | None = None):
  """Run the policies in sequence over the worlds of `bank`, recording `worlds`.
  Returns (the CaptionRecorder, the ChainRun)."""
  rec = CaptionRecorder(worlds, bank.qpos, [p.task for p in policies], steps)
  return rec, run_chain(policies, bank, device, seed, on_step=rec, lift_worlds=0)


def render_video(path: Path, rec: CaptionRecorder, worlds, shape_ids, size=DEFAULT_SIZE, fps: float | None = None,
                 camera=None) -> tuple[int, float]:
  """The recorded rollout as a video at `fps` (default: real time, the control rate).
  Returns (frames, fps)."""
  fps = float(fps or 1.0 / rec.dt)
  names = [ALL_SHAPES[int(s)].name for s in shape_ids]

  def frames(tiles):
    for t, (qpos, (prim, stage, result)) in enumerate(zip(rec.frames, rec.captions)):
      yield tiles.frame(qpos, [caption(int(w), names[k], rec.tasks[prim[k]], t, int(stage[k]), result[k])
                               for k, w in enumerate(worlds)])

  with TiledRenderer(shape_ids, size, camera) as tiles:
    return write_video(path, frames(tiles), fps), fps


def play_video(policies, bank, worlds, path: Path, device, seed: int, steps: int | None = None, size=DEFAULT_SIZE,
               fps: float | None = None, camera=None):
  """Roll out and write the video. Returns (the recorder, the ChainRun, frames, fps)."""
  rec, run = record(policies, bank, worlds, device, seed, steps)
  frames, fps = render_video(path, rec, worlds, bank.shape_id[worlds], size, fps, camera)
  return rec, run, frames, fps
