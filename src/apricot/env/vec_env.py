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
from apricot.kernels import baseline_reward as brw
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

  def __init__(self, cfg: EnvConfig, bank: Bank, start_rows: np.ndarray | None = None, archive_capacity: int = 0):
    """`start_rows[w]`, if given, is the bank row world w starts its first episode from (with
    that row's shape and friction): how a chain continues each world where the previous
    primitive left it. Otherwise worlds get shapes round-robin and random rows of their shape.
    `archive_capacity` reserves room for a start-state curriculum's archive beside the bank
    (`set_archive`); restarts draw from it with the share it is given."""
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
    self.params = brw.make_rotation_params(**cfg.reward) if self.rotation else rw.make_params(**cfg.reward)
    # the contact forces cost a launch per step: computed only where r_load is paid
    self._charges_load = not self.rotation and self.params.w_load != 0.0 and self.params.next_finger >= 0.0
    self.term_names = brw.BASELINE_TERM_NAMES if self.rotation else rw.TERM_NAMES
    self.penalty_term = "drop" if self.rotation else "term"
    """The term that carries the termination penalty, which an overflowing world pays too."""
    self.termination_penalty = float(cfg.reward["c_drop"] if self.rotation else cfg.reward["c_term"])
    self.grasp_pos = wp.vec3(*load_grasp().object_pos.astype(np.float32))

    order = np.argsort(bank.shape_id, kind="stable").astype(np.int32)
    counts = np.bincount(bank.shape_id, minlength=len(ALL_SHAPES)).astype(np.int32)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    sq = shape_params(world_shapes)
    self.own_bank_size = len(bank)
    """Start rows below this are the task's own bank; the archive's follow."""
    self.archive_capacity = int(archive_capacity)
    pad = lambda a: np.concatenate([a, np.zeros((self.archive_capacity, *a.shape[1:]), a.dtype)])  # noqa: E731
    with wp.ScopedDevice(sim.device):
      self.bank = DeviceBank.from_numpy(pad(bank.qpos), pad(bank.qvel), pad(bank.ctrl), sim.device,
                                        contacts=pad(bank.contacts.astype(np.int32)))
      self._bank_start_side = wp.array(np.ascontiguousarray(pad(bank.start_side), dtype=np.float32), dtype=float)
      self._bank_stage = wp.array(np.ascontiguousarray(pad(bank.stage), dtype=np.int32), dtype=int)
      cap = max(1, self.archive_capacity)
      self._archive_start, self._archive_count = (wp.zeros(len(ALL_SHAPES), dtype=int) for _ in range(2))
      self._archive_cdf, self._archive_row = wp.zeros(cap, dtype=float), wp.zeros(cap, dtype=int)
      self._archive_share = wp.zeros(1, dtype=float)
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
      self._side, self._dz, self._dplane, self._dtop = z(n, 4), z(n, 4), z(n, 4), z(n, 4)
      self._dx, self._theta = z(n, 4), z(n, 4)
      self._touch = z(n, 4, dtype=int)
      self._order_ok, self._all_touch, self._desired = z(n, dtype=int), z(n, dtype=int), z(n, dtype=int)
      self._reward, self._terms = z(n), z(n, len(self.term_names))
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
    self.start_stage = t(self._stage)
    """The crossing stage each world carries into its next step (a bank's crossing start sets it)."""
    self.start_row = t(self._reset_src)
    """The start-pool row each world's current episode started from (< own_bank_size: the bank)."""
    self.side, self.touch, self.theta = t(self._side), t(self._touch), t(self._theta)
    self.order_ok = t(self._order_ok)
    """1 where, seen from above, the tips sit clockwise T, I, M, R (the desired contact-state's order)."""
    self.dz = t(self._dz)
    """How far each tip's centre is below the object's upper surface (m; > 0 below it)."""
    self.history, self.privileged = t(self._history), t(self._privileged)
    self.final_qpos, self.final_qvel, self.final_ctrl = t(self._final_qpos), t(self._final_qvel), t(self._final_ctrl)
    self.final_contacts, self.final_success = t(self._final_contacts), t(self._final_success)
    self.final_friction = t(self._final_friction)
    """The state each world was in when its last episode ended (before the restart)."""
    self._graph = None
    self.step_hooks: list = []
    """Called as hook(env) after every step's graph, before the step returns (e.g. a curriculum
    harvesting states); torch work on the device only, no host synchronisation."""
    # every world starts from a stored state of its own shape
    self._draw_starts(force=True)
    if start_rows is not None:
      self._reset_src.assign(start_rows.astype(np.int32))
    self._restart_worlds(keep_friction=start_rows is not None)
    self.episode_stats = EpisodeStats(self)

  @property
  def rng_counter(self) -> int:
    """The env's random stream position (reset draws, friction, joint noise), for checkpoints."""
    return int(self._counter.numpy()[0])

  @rng_counter.setter
  def rng_counter(self, value: int) -> None:
    self._counter.assign(np.array([value], dtype=np.int32))

  # -- the phases of one step, captured together as one graph -----------------------------

  def _draw_starts(self, force: bool = False) -> None:
    s = self.sim
    ep.episode(max_episode_length=self.cfg.episode_length, max_speed=self.cfg.max_speed,
               overflow_mask=BUFFER_OVERFLOW, overflow_penalty=self.termination_penalty,
               penalty_term=self.term_names.index(self.penalty_term), seed=self.cfg.sim.seed, force_reset=int(force),
               world_shape=self._world_shape, bank_start=self._bank_start, bank_count=self._bank_count,
               bank_order=self._bank_order, archive_start=self._archive_start, archive_count=self._archive_count,
               archive_cdf=self._archive_cdf, archive_row=self._archive_row, archive_share=self._archive_share,
               terminated=self._terminated, qpos=s.data.qpos, qvel=s.data.qvel,
               overflow=s.data.overflow, counter=self._counter, episode_length=self._episode_length,
               reward=self._reward, terms=self._terms, time_out=self._time_out, done=self._done,
               broken=self._broken, reset_src=self._reset_src, device=s.device)

  def _restart_worlds(self, keep_friction: bool = False) -> None:
    """Worlds with done != 0 take their drawn bank state; then observations for everyone."""
    s, d = self.sim, self.sim.data
    ep.keep_final(object_geom=s.object_geom, geom_friction=s.model.geom_friction, done=self._done,
                  success=self._success, qpos=d.qpos, qvel=d.qvel, ctrl=d.ctrl, link_contact=s.link_contact,
                  final_qpos=self._final_qpos, final_qvel=self._final_qvel, final_ctrl=self._final_ctrl,
                  final_contacts=self._final_contacts, final_success=self._final_success,
                  final_friction=self._final_friction, device=s.device)
    lo, hi = self.cfg.sim.friction_range
    if not keep_friction:
      ep.randomize_friction(object_geom=s.object_geom, low=lo, high=hi, seed=self.cfg.sim.seed, done=self._done,
                            counter=self._counter, geom_friction=s.model.geom_friction, device=s.device)
    s.reset_wp(self._done, self._reset_src, self.bank)
    mjw.kinematics(s.model, d)  # restarted worlds; the others' poses are unchanged by it
    cs.record_start(object_body=s.object_body, tip_sites=self._tip_sites, xpos=d.xpos, xmat=d.xmat,
                    site_xpos=d.site_xpos, reset_mask=self._done, reset_src=self._reset_src,
                    bank_start_side=self._bank_start_side, bank_stage=self._bank_stage, start_side=self._start_side,
                    init_pos=self._init_pos, init_xmat=self._init_xmat, stage=self._stage, device=s.device)
    if self.rotation:
      brw.rotation_start(restart=self._done, qpos=d.qpos, nhand=s.nhand, total_yaw=self._total_yaw,
                        prev_yaw=self._prev_yaw, prev_q=self._prev_q, device=s.device)
    ob.observe(nhand=s.nhand, object_body=s.object_body, object_geom=s.object_geom, joint_noise=self.cfg.joint_noise,
               seed=self.cfg.sim.seed + 1, grasp_pos=self.grasp_pos, half_extents=self._half_extents, eps=self._eps,
               geom_friction=s.model.geom_friction, ctrl=d.ctrl, qpos=d.qpos, last_action=self._last_action,
               xpos=d.xpos, xquat=d.xquat, link_contact=s.link_contact, restart=self._done, counter=self._counter,
               history=self._history, privileged=self._privileged, device=s.device)
    ep.advance_counter(counter=self._counter, device=s.device)

  def apply_actions(self) -> None:
    """Phase 1: the actions in `actions_buf` become joint targets (Δq, clipped to the ranges)."""
    d = self.sim.data
    ep.apply_actions(action_scale=self.cfg.action_scale, ctrl_lo=self._ctrl_lo, ctrl_hi=self._ctrl_hi,
                     actions=self._actions, ctrl=d.ctrl, last_action=self._last_action, device=self.sim.device)

  def physics(self) -> None:
    """Phase 2: the physics substeps and link contact flags, then the poses of the state they
    produced (mjw.step leaves those of the state before its last integration); the task
    kernels and the observations read these."""
    self.sim.physics_step()
    mjw.kinematics(self.sim.model, self.sim.data)

  def task(self) -> None:
    """Phase 3: contact-state, reward and termination."""
    s, d = self.sim, self.sim.data
    if self._charges_load:
      s.finger_forces_step()
    cs.contact_state(object_body=s.object_body, tip_sites=self._tip_sites, tip_radius=self._tip_radius,
                     crossing_finger=self.cfg.crossing_finger, half_extents=self._half_extents, eps=self._eps,
                     xpos=d.xpos, xmat=d.xmat, site_xpos=d.site_xpos, site_xmat=d.site_xmat,
                     link_contact=s.link_contact, start_side=self._start_side, stage=self._stage, side=self._side,
                     dz=self._dz, dplane=self._dplane, dtop=self._dtop, dx=self._dx, theta=self._theta,
                     touch=self._touch, order_ok=self._order_ok, all_touch=self._all_touch, desired=self._desired,
                     stage_out=self._stage_out, device=s.device)
    outputs = dict(reward=self._reward, terms=self._terms, terminated=self._terminated, cause=self._cause,
                   success=self._success)
    if self.rotation:
      brw.rotation_reward(params=self.params, object_body=s.object_body, nhand=s.nhand, xpos=d.xpos, xmat=d.xmat,
                         qpos=d.qpos, init_pos=self._init_pos, init_xmat=self._init_xmat, side=self._side,
                         start_side=self._start_side, all_touch=self._all_touch, order_ok=self._order_ok,
                         total_yaw=self._total_yaw, prev_yaw=self._prev_yaw, prev_q=self._prev_q, **outputs,
                         device=s.device)
    else:
      rw.reward(params=self.params, crossing_finger=self.cfg.crossing_finger, object_body=s.object_body,
                tip_sites=self._tip_sites, xpos=d.xpos, xmat=d.xmat, site_xpos=d.site_xpos, init_pos=self._init_pos,
                init_xmat=self._init_xmat,
                stage_out=self._stage_out, dplane=self._dplane, dtop=self._dtop, dx=self._dx, theta=self._theta,
                touch=self._touch, side=self._side, finger_force=s.finger_force, **outputs, device=s.device)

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
    for hook in self.step_hooks:
      hook(self)
    extras = {"time_outs": self.time_outs.clone(), "log": self.episode_stats.update(self)}
    return self.get_observations(), self.rewards.clone(), self.dones.clone(), extras

  def set_archive(self, qpos: torch.Tensor, qvel: torch.Tensor, ctrl: torch.Tensor, contacts: torch.Tensor,
                  shape_id: torch.Tensor, start_side: torch.Tensor, stage: torch.Tensor, weight: torch.Tensor,
                  share: float) -> None:
    """Put m <= archive_capacity states (device tensors, rows) into the start pool after the
    bank; restarts then draw from them with probability `share`, a state of the world's shape by
    `weight`. In place: the captured step keeps reading the same buffers."""
    m = len(qpos)
    if m > self.archive_capacity:
      raise ApricotError(f"{m} archive states do not fit the reserved {self.archive_capacity}")
    if not 0.0 <= share <= 1.0:
      raise ApricotError(f"archive share must be in [0, 1], got {share}")
    t, dev, lo = wp.to_torch, self.device, self.own_bank_size
    for dst, src in ((self.bank.qpos, qpos), (self.bank.qvel, qvel), (self.bank.ctrl, ctrl),
                     (self.bank.contacts, contacts), (self._bank_start_side, start_side), (self._bank_stage, stage)):
      view = t(dst)
      view[lo:lo + m] = src.to(device=dev, dtype=view.dtype)
    sid = shape_id.to(device=dev, dtype=torch.int64)
    order = torch.argsort(sid, stable=True)
    counts = torch.bincount(sid, minlength=len(ALL_SHAPES))
    starts = torch.cumsum(counts, 0) - counts
    w = weight.to(device=dev, dtype=torch.float32)[order].clamp(min=0.0)
    prefix = torch.cat([torch.zeros(1, device=dev), torch.cumsum(w, 0)])
    cdf = prefix[1:] - torch.repeat_interleave(prefix[starts], counts)  # a running sum per shape segment
    t(self._archive_cdf)[:m] = cdf
    t(self._archive_row)[:m] = (order + lo).to(torch.int32)
    t(self._archive_start).copy_(starts.to(torch.int32))
    t(self._archive_count).copy_(counts.to(torch.int32))
    t(self._archive_share).fill_(float(share) if m else 0.0)

  def buffer_peaks(self) -> tuple[int, int]:
    """(most contacts in one world, most constraint rows in one world) at the current state."""
    d = self.sim.data
    nacon = int(d.nacon.numpy()[0])
    worlds = d.contact.worldid.numpy()[: min(nacon, d.naconmax)]
    peak_con = int(np.bincount(worlds, minlength=1).max()) if len(worlds) else 0
    return peak_con, int(self.sim.nefc.max())

  def overflow_report(self) -> str:
    """What filled up, with the observed peaks, naming the setting to raise."""
    d = self.sim.data
    peak_con, peak_efc = self.buffer_peaks()
    return (f"contact/constraint buffers overflow persistently: peak {peak_con} contacts in one world "
            f"(nconmax {self.cfg.sim.nconmax} per world, {d.naconmax} shared), peak {peak_efc} constraint rows "
            f"(njmax {self.cfg.sim.njmax}); raise --nconmax / --njmax")

  def reset(self) -> tuple[TensorDict, dict]:
    return self.get_observations(), {}
