"""`apricot play --viewer`: one world of a rollout (one policy or a chain) live in MuJoCo's
passive viewer, with keys to pause, step and restart it.

The world is simulated on its own (one-world env, the same start state as world w of `--video`
or `--usd`, its own observation noise) and shown through a host MjData of its object shape
(`tools.usd.world_model`). A chain goes on to the next primitive from a successful episode's
final state, as `apricot eval` does; a failed episode, or the last primitive's end, holds the
final state until a restart. The loop takes any viewer-like object (`is_running()`, `sync()`,
`lock()`), so it runs headless in tests.
"""

from __future__ import annotations

import os
import sys
import threading
import time

import mujoco
import numpy as np
import torch

from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.eval.chain import model_info
from apricot.rl.policy import Actor
from apricot.sim.bank import Bank
from apricot.sim.shapes import ALL_SHAPES
from apricot.tools.usd import world_model
from apricot.tools.video import caption, outcome, set_camera

KEY_SPACE, KEY_RIGHT, KEY_BACKSPACE, KEY_R = 32, 262, 259, 82
"""GLFW key codes the viewer hands to key_callback."""


class LiveWorld:
  """One world stepped on demand: `model`/`data` are what the viewer shows."""

  def __init__(self, policies, bank: Bank, device, seed: int, world: int = 0, max_steps: int | None = None):
    if len(bank) != 1:
      raise ApricotError(f"the viewer plays one world, got {len(bank)} start states")
    self.policies, self.start, self.device, self.seed = list(policies), bank, device, seed
    self.world, self.max_steps = world, max_steps
    self.shape = ALL_SHAPES[int(bank.shape_id[0])].name
    self.model = world_model(model_info()[0], int(bank.shape_id[0]))
    self.data = mujoco.MjData(self.model)
    self.restart()

  def restart(self) -> None:
    """Back to the first primitive at the start state."""
    self.primitive, self.steps, self.stage, self.result = 0, 0, 0, ""
    self._begin(self.start)

  def _begin(self, bank: Bank) -> None:
    policy = self.policies[self.primitive]
    self.env = ApricotEnv(policy.env_config(1, self.device, self.seed), bank, start_rows=np.arange(1))
    self.actor = Actor(policy, self.env)
    self.obs = self.env.get_observations()
    self.dt = float(self.env.sim.mjm.opt.timestep) * self.env.sim.cfg.decimation
    self.qpos = self.env.sim.qpos[0].cpu().numpy().astype(np.float64)

  @property
  def stopped(self) -> bool:
    return bool(self.result) or (self.max_steps is not None and self.steps >= self.max_steps)

  def step(self) -> bool:
    """One control step; False (and nothing done) once the world has stopped."""
    if self.stopped:
      return False
    env = self.env
    with torch.inference_mode():
      self.obs, _, dones, _ = env.step(self.actor.act(self.obs))
    self.steps += 1
    self.stage = int(env.stage[0])
    if not bool(dones[0]):
      self.qpos = env.sim.qpos[0].cpu().numpy().astype(np.float64)
      return True
    self.qpos = env.final_qpos[0].cpu().numpy().astype(np.float64)
    ok = bool(env.final_success[0]) and not bool(env.broken[0])
    if ok and self.primitive + 1 < len(self.policies):
      pick = lambda t: t[:1].cpu().numpy()  # noqa: E731
      nxt = Bank(qpos=pick(env.final_qpos), qvel=pick(env.final_qvel), ctrl=pick(env.final_ctrl),
                 shape_id=self.start.shape_id.copy(), friction=pick(env.final_friction),
                 contacts=pick(env.final_contacts).astype(np.int8), source=self.policies[self.primitive].task)
      self.primitive += 1
      self._begin(nxt)
    else:
      self.result = outcome(ok, int(env.cause[0]), bool(env.broken[0]))
    return True

  def show(self, data: mujoco.MjData | None = None) -> None:
    """The current state into the viewer's MjData (call under the viewer's lock)."""
    d = self.data if data is None else data
    d.qpos[:] = self.qpos
    mujoco.mj_forward(self.model, d)

  def caption(self, paused: bool = False) -> str:
    text = caption(self.world, self.shape, self.policies[self.primitive].task, self.steps, self.stage, self.result)
    return text + ("\npaused: right arrow steps, space runs" if paused else "")


class Controls:
  """What the keys ask for: set on the viewer's thread, taken by the loop."""

  def __init__(self, paused: bool = False):
    self.paused = paused
    self._steps, self._restart = 0, False
    self._lock = threading.Lock()

  def key(self, keycode: int) -> None:
    """key_callback: space pauses/resumes, right arrow steps once while paused, backspace or R
    restarts the world."""
    with self._lock:
      if keycode == KEY_SPACE:
        self.paused = not self.paused
        self._steps = 0
      elif keycode == KEY_RIGHT and self.paused:
        self._steps += 1
      elif keycode in (KEY_BACKSPACE, KEY_R):
        self._restart = True

  def take(self) -> str | None:
    """'restart', 'step' or None (paused, no step asked for)."""
    with self._lock:
      if self._restart:
        self._restart = False
        return "restart"
      if not self.paused:
        return "step"
      if self._steps:
        self._steps -= 1
        return "step"
      return None


def run_loop(viewer, world, controls: Controls, pace: float | None = None, clock=time.monotonic,
             sleep=time.sleep) -> None:
  """Step the world while the viewer runs, one control step per iteration unless paused;
  `pace` seconds per iteration at most as fast (real time: the control dt), None: no waiting.
  The env steps outside the viewer's lock; only the copy into its MjData is under it."""
  texts = getattr(viewer, "set_texts", None)
  while viewer.is_running():
    start = clock()
    todo = controls.take()
    if todo == "restart":
      world.restart()
    elif todo == "step":
      world.step()
    with viewer.lock():
      world.show()
    if texts is not None:
      texts((None, None, world.caption(controls.paused), None))
    viewer.sync()
    if pace:
      sleep(max(0.0, pace - (clock() - start)))


def check_display() -> None:
  """The viewer opens a window: refuse early where none can open."""
  if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    raise ApricotError("--viewer needs a display (DISPLAY is not set); record the rollout with --video OUT.mp4 instead")


def view(policies, bank: Bank, device, seed: int, world: int = 0, steps: int | None = None, camera=None) -> LiveWorld:
  """Open the passive viewer on one world and run it live until the window closes."""
  import mujoco.viewer

  live = LiveWorld(policies, bank, device, seed, world, steps)
  controls = Controls()
  live.show()
  try:
    handle = mujoco.viewer.launch_passive(live.model, live.data, key_callback=controls.key)
  except Exception as exc:
    raise ApricotError(f"--viewer could not open MuJoCo's viewer: {str(exc).strip()[:200]}") from None
  with handle:
    with handle.lock():
      set_camera(handle.cam, live.model, camera)
    run_loop(handle, live, controls, pace=live.dt)
  return live
