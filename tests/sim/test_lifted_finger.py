"""SceneConfig.lifted_finger: that finger's links touch nothing, the three others hold as before."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from apricot.sim.grasp import load_grasp, noisy_starts
from apricot.sim.scene import FINGER_LINKS, FINGERS, SceneConfig, build_spec
from apricot.sim.worlds import Sim, SimConfig


def _touching_links(lifted: int | None) -> np.ndarray:
  """Settle the grasp for 3 control steps in 2 worlds; [world, finger] = number of that finger's
  links in contact with the object (from the sim's per-link contact flags)."""
  sim = Sim(SimConfig(num_envs=2, device="cpu", seed=0, scene=SceneConfig(lifted_finger=lifted)),
            world_shapes=np.array([0, 4]))
  grasp = load_grasp()
  qpos = noisy_starts(grasp, sim, sim.world_shapes, np.random.default_rng(0), 0.0, 0.0)
  sim.qpos.copy_(torch.as_tensor(qpos, dtype=torch.float32))
  sim.ctrl.copy_(torch.as_tensor(np.tile(grasp.ctrl, (2, 1)), dtype=torch.float32))
  for _ in range(3):
    sim.step(graph=False)
  return sim.contacts.cpu().numpy().reshape(2, len(FINGERS), len(FINGER_LINKS)).sum(axis=2)


@pytest.mark.parametrize("finger", [0, 3])
def test_a_lifted_finger_touches_nothing_and_the_others_still_hold(finger):
  """At the grasp the thumb alone opposes I, M and R: lifted, the object leaves them all; with R
  lifted, T still opposes I and M and all three keep touching."""
  spec = build_spec(SceneConfig(lifted_finger=finger))
  for link in FINGER_LINKS:
    geom = spec.geom(f"{FINGERS[finger]}{link}")
    assert (geom.contype, geom.conaffinity) == (0, 0)
  assert build_spec().geom(f"{FINGERS[finger]}distal").contype != 0
  touching, lifted = _touching_links(None), _touching_links(finger)
  assert (touching > 0).all(), touching  # the grasp: every finger on the object
  assert (lifted[:, finger] == 0).all(), lifted
  others = [f for f in range(len(FINGERS)) if f != finger]
  assert (lifted[:, others] > 0).all() == (finger != 0), lifted
