"""Simulation core: the authored model, per-world shapes, stepping, resets, graph capture."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from apricot.sim.scene import FINGERS, OBJECT_GEOM, SceneConfig, SceneError, build_spec
from apricot.sim.shapes import ALL_SHAPES, shape_ids
from apricot.sim.worlds import DeviceBank, Sim, SimConfig, SimError


def test_model_counts(sim):
  m = sim.mjm
  hand_joints = [m.joint(j).name for j in range(m.njnt) if m.jnt_type[j] != 0]  # 0 = free
  assert len(hand_joints) == 16
  assert m.nu == 13
  assert m.nmesh == len(ALL_SHAPES)
  assert all(m.mesh_vertnum[i] <= 250 for i in range(m.nmesh))
  assert m.opt.timestep == pytest.approx(1 / 120)


def test_only_hand_object_and_tip_pairs_collide(sim):
  m = sim.mjm
  obj = m.geom(OBJECT_GEOM).id
  tips = {m.geom(f"{f}distal").id for f in FINGERS}
  for a in range(m.ngeom):
    for b in range(a + 1, m.ngeom):
      if m.geom_bodyid[a] == m.geom_bodyid[b]:
        continue
      filt = (m.geom_contype[a] & m.geom_conaffinity[b]) or (m.geom_contype[b] & m.geom_conaffinity[a])
      expected = (obj in (a, b)) or (a in tips and b in tips)
      assert bool(filt) == expected, (m.geom(a).name, m.geom(b).name)


def test_each_world_has_its_own_shape_and_friction(sim):
  fields = {k: getattr(sim.model, k).numpy() for k in ("geom_dataid", "geom_size", "body_mass", "geom_friction")}
  for w, sid in enumerate(sim.world_shapes):
    assert fields["geom_dataid"][w, sim.object_geom] == sid
    assert fields["geom_friction"][w, sim.object_geom, 0] == pytest.approx(sim.world_friction[w])
  assert len(set(fields["body_mass"][:, sim.object_body].round(6))) == 4
  assert np.all((sim.world_friction >= 0.7) & (sim.world_friction <= 1.3))
  # the object's half-extent along x follows the world's shape (geom aabb in the geom frame)
  aabb = sim.model.geom_aabb.numpy()[:, sim.object_geom, 1]
  for w, sid in enumerate(sim.world_shapes):
    assert sorted(aabb[w]) == pytest.approx(sorted(ALL_SHAPES[sid].half_extents), abs=1.5e-3)


def _grasp_start(sim):
  from apricot.sim.grasp import load_grasp, noisy_starts

  g = load_grasp()
  return g, noisy_starts(g, sim, np.zeros(sim.cfg.num_envs, dtype=int), np.random.default_rng(0), 0.0, 0.0)


def test_different_shapes_behave_differently():
  """Identical start pose, commands and friction in every world: the fingers close further on
  the thin shapes than on the thick ones, so contact geometry and joint angles differ."""
  sim = Sim(SimConfig(num_envs=8, device="cpu", seed=2), world_shapes=np.array([0, 0, 4, 4, 8, 8, 20, 20]),
            world_friction=np.ones(8))
  g, qpos = _grasp_start(sim)
  sim.qpos.copy_(torch.as_tensor(qpos, dtype=torch.float32))
  sim.qvel.zero_()
  sim.ctrl.copy_(torch.as_tensor(np.tile(g.ctrl, (sim.cfg.num_envs, 1)), dtype=torch.float32))
  for _ in range(10):
    sim.step(graph=False)
  q = sim.qpos.numpy()
  same = np.abs(q[0] - q[1]).max()  # same shape: identical worlds stay identical
  diff = np.abs(q[0, :sim.nhand] - q[4, :sim.nhand]).max()  # depth 20 mm vs 35 mm
  assert same < 1e-6
  assert diff > 1e-2, diff


def test_masked_reset_restores_the_stored_state(sim):
  n = sim.cfg.num_envs
  rng = np.random.default_rng(5)
  bank_q = np.tile(sim.mjm.qpos0, (3, 1)).astype(np.float32)
  bank_q[:, : sim.nhand] += rng.uniform(-0.1, 0.1, (3, sim.nhand)).astype(np.float32)
  bank_v = rng.normal(size=(3, sim.mjm.nv)).astype(np.float32)
  bank_c = rng.uniform(0, 0.5, (3, sim.mjm.nu)).astype(np.float32)
  bank = DeviceBank.from_numpy(bank_q, bank_v, bank_c, sim.device)
  for _ in range(2):
    sim.step()
  before = (sim.qpos.clone(), sim.qvel.clone(), sim.ctrl.clone())
  mask = torch.tensor([1, 0, 1, 0, 0, 1, 0, 0], dtype=torch.int32)
  src = torch.tensor([2, 0, 0, 0, 0, 1, 0, 0], dtype=torch.int32)
  sim.reset(mask, src, bank)
  sim.synchronize()
  for w in range(n):
    if mask[w]:
      assert torch.equal(sim.qpos[w], torch.from_numpy(bank_q[src[w]]))
      assert torch.equal(sim.qvel[w], torch.from_numpy(bank_v[src[w]]))
      assert torch.equal(sim.ctrl[w], torch.from_numpy(bank_c[src[w]]))
    else:
      assert torch.equal(sim.qpos[w], before[0][w])
      assert torch.equal(sim.qvel[w], before[1][w])
      assert torch.equal(sim.ctrl[w], before[2][w])


def test_graph_step_equals_eager_step(sim, bank_report):
  b = bank_report.bank
  rows = np.arange(sim.cfg.num_envs) % len(b)
  bank = DeviceBank.from_numpy(b.qpos[rows], b.qvel[rows], b.ctrl[rows], sim.device)
  everyone = torch.ones(sim.cfg.num_envs, dtype=torch.int32)
  index = torch.arange(sim.cfg.num_envs, dtype=torch.int32)
  results = []
  for graph in (False, True):
    sim.reset(everyone, index, bank)
    for _ in range(3):
      sim.step(graph=graph)
    sim.synchronize()
    results.append((sim.qpos.clone(), sim.qvel.clone(), sim.contacts.clone()))
  for eager, captured in zip(*results):
    assert torch.equal(eager, captured)


def test_held_grasps_show_four_finger_contacts(bank_report):
  b = bank_report.bank
  assert len(b) > 0
  assert np.all(b.contacts.reshape(len(b), 4, 3).any(axis=2))


def test_random_actions_keep_every_world_stable(bank_report):
  """Scaled-down stability check: random Δq (±0.1 rad per control step, clipped to the
  joint ranges) from held grasps; no world may go non-finite or blow up."""
  from apricot.sim.stability import random_action_rollout

  result = random_action_rollout(bank_report.bank, num_envs=8, steps=100, device="cpu", seed=3)
  assert result.unstable == 0, result


def test_bad_inputs_raise_clear_errors(tmp_path):
  with pytest.raises(SimError, match="positive"):
    Sim(SimConfig(num_envs=0, device="cpu"))
  with pytest.raises(SimError, match="unknown shape id 99"):
    Sim(SimConfig(num_envs=2, device="cpu"), world_shapes=np.array([0, 99]))
  with pytest.raises(SceneError, match="not found"):
    build_spec(SceneConfig(hand_xml=str(tmp_path / "missing.xml")))
  bad = tmp_path / "bad.xml"
  bad.write_text("<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody></mujoco>")
  with pytest.raises(SceneError, match="malformed"):
    build_spec(SceneConfig(hand_xml=str(bad)))
  assert len(shape_ids("train")) == 9 and len(shape_ids("grid")) == 30


def test_each_fingers_actuators_move_that_finger_alone(sim):
  """finger_actuators by name, checked by what they move: raising one finger's targets moves its
  own tip and leaves the other three where they were (a CPU MuJoCo model, no object contact)."""
  import mujoco

  from apricot.sim.scene import finger_actuators

  groups = [finger_actuators(sim.mjm, f) for f in range(4)]
  assert sorted(i for g in groups for i in g) == list(range(sim.mjm.nu))
  m = mujoco.MjModel.from_xml_string(sim.spec.to_xml())
  m.geom_contype[:] = 0
  m.geom_conaffinity[:] = 0
  for f, ids in enumerate(groups):
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    d.ctrl[:] = lo + 0.3 * (hi - lo)
    for _ in range(400):
      mujoco.mj_step(m, d)
    before = d.site_xpos[sim.tip_sites].copy()
    d.ctrl[ids] = lo[ids] + 0.7 * (hi[ids] - lo[ids])
    for _ in range(400):
      mujoco.mj_step(m, d)
    moved = np.linalg.norm(d.site_xpos[sim.tip_sites] - before, axis=1)
    assert moved[f] > 5e-3 and np.all(np.delete(moved, f) < 1e-4), (f, moved)
