"""The APriCoT environment: an rsl-rl VecEnv over the batched simulator.

One env step is four public phases, all on the device and captured together as one graph
(CUDA graph on GPU, warp's CPU capture on CPU), with no host synchronisation:
  apply_actions  actions → joint targets
  physics        6 physics steps + link contact flags, kinematics of the new state
  task           contact-state, reward and termination
  episode        episode clock → masked resets from the bank → kinematics → start records →
                 observations
Torch sees zero-copy views of every buffer; the step only copies the actions in.
"""

from __future__ import annotations

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

from apricot.sim.bank import Bank
from apricot.errors import ApricotError
from apricot.sim.grasp import load_grasp
from apricot.kernels import contact_state as cs
from apricot.kernels import episode as ep
from apricot.kernels import observation as ob
from apricot.kernels import reward as rw
from apricot.sim.shapes import ALL_SHAPES, shape_params
from apricot.env.config import EnvConfig
from apricot.env.stats import EpisodeStats
from apricot.sim.worlds import NLINKS, DeviceBank, Sim

BUFFER_OVERFLOW = (int(mjw.OverflowType.NEFC) | int(mjw.OverflowType.NJMAX_NNZ) | int(mjw.OverflowType.BROADPHASE)
                   | int(mjw.OverflowType.NARROWPHASE) | int(mjw.OverflowType.CCD) | int(mjw.OverflowType.EPA_HORIZON))
"""MuJoCo-Warp overflow bits that mean a full contact/constraint buffer (not solver iteration caps)."""


class ApricotEnv:
  """rsl-rl VecEnv: observation groups 'policy' (o_{t−2:t}), 'privileged' (h_t) and,
  with history > teacher_frames, 'student' (o_{t−H+1:t})."""

  def __init__(self, cfg: EnvConfig, bank: Bank, start_rows: np.ndarray | None = None):
    """`start_rows[w]`, if given, is the bank row world w starts its first episode from (with
    that row's shape and friction): how a chain continues each world where the previous
    primitive left it. Otherwise worlds get shapes round-robin and random rows of their shape."""
    if cfg.reward_kind not in ("apricot", "rotation"):
      raise ApricotError(f"reward_kind must be 'apricot' or 'rotation', got {cfg.reward_kind!r}")
    if not 0 <= cfg.crossing_finger <= 3:
      raise ApricotError(f"crossing_finger must be 0..3, got {cfg.crossing_finger}")
    if cfg.episode_length <= 0:
      raise ApricotError(f"episode_length must be positive, got {cfg.episode_length}")
    if cfg.history < cfg.teacher_frames:
      raise ApricotError(f"history ({cfg.history}) must hold at least teacher_frames ({cfg.teacher_frames})")
    self.cfg = cfg
    rng = np.random.default_rng(cfg.sim.seed)
    friction = None
    if start_rows is not None:
      start_rows = np.asarray(start_rows, dtype=np.int64)
      if start_rows.shape != (cfg.sim.num_envs,) or start_rows.min() < 0 or start_rows.max() >= len(bank):
        raise ApricotError(f"start_rows must be {cfg.sim.num_envs} row indices into a bank of {len(bank)} states")
      world_shapes, friction = bank.shape_id[start_rows], bank.friction[start_rows]
    else:
      present = np.unique(bank.shape_id)
      world_shapes = present[rng.permutation(np.arange(cfg.sim.num_envs) % len(present))]
    self.sim = sim = Sim(cfg.sim, world_shapes=world_shapes, world_friction=friction)
    sizes = (bank.qpos.shape[1], bank.qvel.shape[1], bank.ctrl.shape[1])
    if sizes != (sim.mjm.nq, sim.mjm.nv, sim.mjm.nu):
      raise ApricotError(f"bank states have (nq, nv, nu) = {sizes}; the model has "
                         f"{(sim.mjm.nq, sim.mjm.nv, sim.mjm.nu)}")
    self.num_envs = n = cfg.sim.num_envs
    self.num_actions = sim.mjm.nu
    self.max_episode_length = cfg.episode_length
    self.device = sim.torch_device
    self.frame_dim = 2 * sim.mjm.nu + sim.nhand
    self.rotation = cfg.reward_kind == "rotation"
    self.params = rw.make_rotation_params(**cfg.reward) if self.rotation else rw.make_params(**cfg.reward)
    self.term_names = rw.BASELINE_TERM_NAMES if self.rotation else rw.TERM_NAMES
    self.grasp_pos = wp.vec3(*load_grasp().object_pos.astype(np.float32))

    order = np.argsort(bank.shape_id, kind="stable").astype(np.int32)
    counts = np.bincount(bank.shape_id, minlength=len(ALL_SHAPES)).astype(np.int32)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    sq = shape_params(world_shapes)
    with wp.ScopedDevice(sim.device):
      self.bank = DeviceBank.from_numpy(bank.qpos, bank.qvel, bank.ctrl, sim.device, contacts=bank.contacts)
      self._bank_start_side = wp.array(np.ascontiguousarray(bank.start_side, dtype=np.float32), dtype=float)
      self._bank_stage = wp.array(np.ascontiguousarray(bank.stage, dtype=np.int32), dtype=int)
      self._bank_order, self._bank_start, self._bank_count = (wp.array(a, dtype=int) for a in (order, starts, counts))
      self._world_shape = wp.array(world_shapes.astype(np.int32), dtype=int)
      self._half_extents = wp.array(sq[:, :3], dtype=wp.vec3)
      self._eps = wp.array(sq[:, 3:5], dtype=wp.vec2)
      self._ctrl_lo = wp.array(sim.mjm.actuator_ctrlrange[:, 0].astype(np.float32), dtype=float)
      self._ctrl_hi = wp.array(sim.mjm.actuator_ctrlrange[:, 1].astype(np.float32), dtype=float)
      self._tip_sites = wp.array(sim.tip_sites, dtype=int)
      self._tip_radius = wp.array(sim.tip_radius, dtype=float)
      z = lambda *shape, dtype=float: wp.zeros(shape, dtype=dtype)  # noqa: E731
      self._actions, self._last_action = z(n, self.num_actions), z(n, self.num_actions)
      self._counter = z(1, dtype=int)
      self._stage, self._stage_out = z(n, dtype=int), z(n, dtype=int)
      self._start_side = z(n, 4)
      self._init_pos, self._init_xmat = z(n, dtype=wp.vec3), z(n, dtype=wp.mat33)
      self._side, self._dz, self._dtop, self._dfar = z(n, 4), z(n, 4), z(n, 4), z(n, 4)
      self._dx, self._theta = z(n, 4), z(n, 4)
      self._touch = z(n, 4, dtype=int)
      self._order_ok, self._all_touch, self._desired = z(n, dtype=int), z(n, dtype=int), z(n, dtype=int)
      self._reward, self._terms = z(n), z(n, len(self.term_names))
      self._det_prev = z(n)
      self._total_yaw, self._prev_yaw, self._prev_q = z(n), z(n), z(n, sim.nhand)
      self._terminated, self._cause, self._success = z(n, dtype=int), z(n, dtype=int), z(n, dtype=int)
      self._episode_length, self._time_out = z(n, dtype=int), z(n, dtype=int)
      self._done, self._broken, self._reset_src = z(n, dtype=int), z(n, dtype=int), z(n, dtype=int)
      self._final_qpos, self._final_qvel = z(n, sim.mjm.nq), z(n, sim.mjm.nv)
      self._final_ctrl, self._final_contacts = z(n, sim.mjm.nu), z(n, NLINKS, dtype=int)
      self._final_success, self._final_friction = z(n, dtype=int), z(n)
      self._history = z(n, cfg.history, self.frame_dim)
      self._privileged = z(n, ob.PRIV_DIM)
    t = wp.to_torch
    self.actions_buf = t(self._actions)
    self.rewards, self.terms = t(self._reward), t(self._terms)
    self.episode_length_buf = t(self._episode_length)
    self.dones, self.time_outs, self.broken = t(self._done), t(self._time_out), t(self._broken)
    self.terminated, self.cause, self.success = t(self._terminated), t(self._cause), t(self._success)
    self.stage, self.start_side = t(self._stage_out), t(self._start_side)
    self.history, self.privileged = t(self._history), t(self._privileged)
    self.final_qpos, self.final_qvel, self.final_ctrl = t(self._final_qpos), t(self._final_qvel), t(self._final_ctrl)
    self.final_contacts, self.final_success = t(self._final_contacts), t(self._final_success)
    self.final_friction = t(self._final_friction)
    """The state each world was in when its last episode ended (before the restart)."""
    self._graph = None
    self.episode_stats = EpisodeStats(n, self.device, self.term_names)
    # every world starts from a stored state of its own shape
    self._draw_starts(force=True)
    if start_rows is not None:
      self._reset_src.assign(start_rows.astype(np.int32))
    self._restart_worlds(keep_friction=start_rows is not None)

  @property
  def rng_counter(self) -> int:
    """The env's random stream position (reset draws, friction, joint noise), for checkpoints."""
    return int(self._counter.numpy()[0])

  @rng_counter.setter
  def rng_counter(self, value: int) -> None:
    self._counter.assign(np.array([value], dtype=np.int32))

  # -- the phases of one step, captured together as one graph -----------------------------

  def _launch(self, kernel, inputs, outputs=()):
    wp.launch(kernel, dim=self.num_envs, inputs=inputs, outputs=list(outputs), device=self.sim.device)

  def _draw_starts(self, force: bool = False) -> None:
    s = self.sim
    self._launch(ep.episode_kernel,
                 [self.cfg.episode_length, self.cfg.max_speed, BUFFER_OVERFLOW, self.cfg.sim.seed, int(force),
                  self._world_shape,
                  self._bank_start, self._bank_count, self._bank_order, self._terminated, s.data.qpos, s.data.qvel,
                  s.data.overflow, self._counter],
                 [self._episode_length, self._reward, self._terms, self._time_out, self._done, self._broken,
                  self._reset_src])

  def _restart_worlds(self, keep_friction: bool = False) -> None:
    """Worlds with done != 0 take their drawn bank state; then observations for everyone."""
    s, d = self.sim, self.sim.data
    self._launch(ep.keep_final_kernel,
                 [s.object_geom, s.model.geom_friction, self._done, self._success, d.qpos, d.qvel, d.ctrl,
                  s.link_contact],
                 [self._final_qpos, self._final_qvel, self._final_ctrl, self._final_contacts, self._final_success,
                  self._final_friction])
    lo, hi = self.cfg.sim.friction_range
    if not keep_friction:
      self._launch(ep.randomize_friction_kernel, [s.object_geom, lo, hi, self.cfg.sim.seed, self._done, self._counter],
                   [s.model.geom_friction])
    s.reset_wp(self._done, self._reset_src, self.bank)
    mjw.kinematics(s.model, d)  # restarted worlds; the others' poses are unchanged by it
    self._launch(cs.record_start_kernel, [s.object_body, self._tip_sites, d.xpos, d.xmat, d.site_xpos, self._done,
                                          self._reset_src, self._bank_start_side, self._bank_stage],
                 [self._start_side, self._init_pos, self._init_xmat, self._stage])
    if self.rotation:
      self._launch(rw.rotation_start_kernel, [self._done, d.qpos, s.nhand],
                   [self._total_yaw, self._prev_yaw, self._prev_q])
    else:
      self._launch(rw.restart_potential_kernel, [self._done], [self._det_prev])
    self._launch(ob.observe_kernel,
                 [s.nhand, s.object_body, s.object_geom, self.cfg.joint_noise, self.cfg.sim.seed + 1, self.grasp_pos,
                  self._half_extents, self._eps, s.model.geom_friction, d.ctrl, d.qpos, self._last_action, d.xpos,
                  d.xquat, s.link_contact, self._done, self._counter],
                 [self._history, self._privileged])
    wp.launch(ep.advance_counter_kernel, dim=1, inputs=[self._counter], device=s.device)

  def apply_actions(self) -> None:
    """Phase 1: the actions in `actions_buf` become joint targets (Δq, clipped to the ranges)."""
    d = self.sim.data
    self._launch(ep.apply_actions_kernel, [self.cfg.action_scale, self._ctrl_lo, self._ctrl_hi, self._actions],
                 [d.ctrl, self._last_action])

  def physics(self) -> None:
    """Phase 2: the physics substeps and link contact flags, then the poses of the state they
    produced (mjw.step leaves those of the state before its last integration); the task
    kernels and the observations read these."""
    self.sim.physics_step()
    mjw.kinematics(self.sim.model, self.sim.data)

  def task(self) -> None:
    """Phase 3: contact-state, reward and termination."""
    s, d = self.sim, self.sim.data
    self._launch(cs.contact_state_kernel,
                 [s.object_body, self._tip_sites, self._tip_radius, self.cfg.crossing_finger, self._half_extents,
                  self._eps, d.xpos, d.xmat, d.site_xpos, d.site_xmat, s.link_contact, self._start_side, self._stage],
                 [self._side, self._dz, self._dtop, self._dfar, self._dx, self._theta, self._touch, self._order_ok,
                  self._all_touch, self._desired, self._stage_out])
    outputs = [self._reward, self._terms, self._terminated, self._cause, self._success]
    if self.rotation:
      self._launch(rw.rotation_reward_kernel,
                   [self.params, s.object_body, s.nhand, d.xpos, d.xmat, d.qpos, self._init_pos, self._init_xmat,
                    self._side, self._start_side, self._all_touch, self._order_ok, self._total_yaw, self._prev_yaw,
                    self._prev_q], outputs)
    else:
      self._launch(rw.reward_kernel,
                   [self.params, self.cfg.crossing_finger, s.object_body, d.xpos, d.xmat, self._init_pos,
                    self._init_xmat, self._stage_out, self._dz, self._dtop, self._dfar, self._dx, self._theta,
                    self._det_prev], outputs)

  def episode(self) -> None:
    """Phase 4: episode clock, broken-world check and reset draws, masked resets from the bank,
    start records and observations."""
    self._draw_starts()
    self._restart_worlds()

  def phases(self) -> dict:
    """The step's phases in order, by name: what the captured graph runs, and what `apricot
    bench` captures and times one by one."""
    return {"apply_actions": self.apply_actions, "physics": self.physics, "task": self.task,
            "episode": self.episode}

  def launch_step(self) -> None:
    """Run every phase once, from the one graph captured at the first call."""
    with wp.ScopedDevice(self.sim.device):
      if self._graph is None:
        self._run_phases()  # compile every kernel before capture
        with wp.ScopedCapture() as capture:
          self._run_phases()
        self._graph = capture.graph
      else:
        wp.capture_launch(self._graph)

  def _run_phases(self) -> None:
    for phase in self.phases().values():
      phase()

  # -- VecEnv interface ------------------------------------------------------------------

  def get_observations(self) -> TensorDict:
    # Copies, never views of the env's buffers: the captured step rewrites those in place, and
    # rsl-rl keeps this TensorDict as o_t of the transition until after the next step.
    n, k = self.num_envs, self.cfg.teacher_frames
    groups = {"policy": self.history[:, -k:].clone().reshape(n, -1), "privileged": self.privileged.clone()}
    if self.cfg.history > k:
      groups["student"] = self.history.reshape(n, -1).clone()
    return TensorDict(groups, batch_size=[n], device=self.device)

  def step(self, actions: torch.Tensor):
    self.actions_buf.copy_(actions)
    self.launch_step()
    extras = {"time_outs": self.time_outs.clone(), "log": self.episode_stats.update(self)}
    return self.get_observations(), self.rewards.clone(), self.dones.clone(), extras

  def overflow_report(self) -> str:
    """What filled up, with the observed peaks, naming the setting to raise."""
    d = self.sim.data
    nacon = int(d.nacon.numpy()[0])
    worlds = d.contact.worldid.numpy()[: min(nacon, d.naconmax)]
    peak_con = int(np.bincount(worlds, minlength=1).max()) if len(worlds) else 0
    peak_efc = int(self.sim.nefc.max())
    return (f"contact/constraint buffers overflow persistently: peak {peak_con} contacts in one world "
            f"(nconmax {self.cfg.sim.nconmax} per world, {d.naconmax} shared), peak {peak_efc} constraint rows "
            f"(njmax {self.cfg.sim.njmax}); raise --nconmax / --njmax")

  def reset(self) -> tuple[TensorDict, dict]:
    return self.get_observations(), {}
