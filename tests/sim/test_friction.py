"""Every world's drawn object friction is the friction of its hand-object contacts."""

from __future__ import annotations

import numpy as np
import torch

from apricot.sim.grasp import load_grasp, noisy_starts
from apricot.sim.scene import OBJECT_GEOM, SceneConfig, build_spec
from apricot.sim.worlds import Sim, SimConfig


def _object_contacts(sim: Sim):
  """Settle the grasp in every world for 3 control steps; (world, dim, friction) of each contact
  with the object."""
  grasp = load_grasp()
  qpos = noisy_starts(grasp, sim, sim.world_shapes, np.random.default_rng(0), 0.0, 0.0)
  sim.qpos.copy_(torch.as_tensor(qpos, dtype=torch.float32))
  sim.ctrl.copy_(torch.as_tensor(np.tile(grasp.ctrl, (sim.cfg.num_envs, 1)), dtype=torch.float32))
  for _ in range(3):
    sim.step(graph=False)
  d = sim.data
  n = min(int(d.nacon.numpy()[0]), d.naconmax)
  with_object = (d.contact.geom.numpy()[:n] == sim.object_geom).any(axis=1)
  return (d.contact.worldid.numpy()[:n][with_object], d.contact.dim.numpy()[:n][with_object],
          d.contact.friction.numpy()[:n][with_object])


def test_contacts_use_the_worlds_object_friction():
  """Worlds with object friction 0.7 and 1.3 (the hand's geoms have 1.0): MuJoCo's default
  max() would give 1.0 and 1.3; the object's geom priority gives each world its own."""
  friction = np.array([0.7, 1.3, 0.7, 1.3], dtype=np.float32)
  sim = Sim(SimConfig(num_envs=4, device="cpu", seed=0), world_shapes=np.array([0, 0, 4, 4]),
            world_friction=friction)
  world, dim, mu = _object_contacts(sim)
  assert len(world) >= 4 and set(world) == {0, 1, 2, 3}
  np.testing.assert_allclose(mu[:, 0], friction[world], rtol=1e-6)
  np.testing.assert_allclose(mu[:, 1], friction[world], rtol=1e-6)
  assert (dim == 3).all()  # point contacts by default


def test_torsional_friction_is_a_scene_setting():
  """object_condim=4: every hand-object contact gets a torsional row with the scene's coefficient
  (the sliding one still the world's draw)."""
  friction = np.array([0.7, 1.3], dtype=np.float32)
  scene = SceneConfig(object_condim=4, object_torsional_friction=0.02)
  assert build_spec(scene).geom(OBJECT_GEOM).condim == 4 and build_spec().geom(OBJECT_GEOM).condim == 3
  sim = Sim(SimConfig(num_envs=2, device="cpu", seed=0, scene=scene), world_shapes=np.array([0, 4]),
            world_friction=friction)
  world, dim, mu = _object_contacts(sim)
  assert set(world) == {0, 1}
  assert (dim == 4).all()
  np.testing.assert_allclose(mu[:, 0], friction[world], rtol=1e-6)
  np.testing.assert_allclose(mu[:, 2], 0.02, rtol=1e-6)
