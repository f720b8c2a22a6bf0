"""The contact-state and reward kernels inside the captured env step give the same values as
the same kernels launched on their own for the same state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp

from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.kernels import contact_state as cs
from apricot.kernels import reward as rw
from apricot.sim.worlds import SimConfig


@pytest.mark.parametrize("det_to_face", [0.0, 1.0])
def test_in_loop_values_equal_standalone_kernels(bank_report, test_seed, det_to_face):
  n = 8
  reward = rw.params_to_dict(rw.params_abc(det_to_face=det_to_face))
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=n, device="cpu", seed=test_seed % 1000), reward=reward),
                   bank_report.bank)
  assert rw.params_to_dict(env.params) == reward, f"APRICOT_TEST_SEED={test_seed}: the env's reward parameters"
  gen = torch.Generator().manual_seed(test_seed)
  for _ in range(4):  # past the first (capturing) step: the replayed graph is under test
    env.step(0.3 * torch.randn(n, env.num_actions, generator=gen))
  stage_before = env._stage.numpy().copy()
  init_pos, init_xmat = env._init_pos.numpy().copy(), env._init_xmat.numpy().copy()
  start_side = env._start_side.numpy().copy()
  env.step(0.3 * torch.randn(n, env.num_actions, generator=gen))
  keep = ~env.dones.numpy().astype(bool)  # restarted worlds hold a new state now
  assert keep.sum() >= 4, f"APRICOT_TEST_SEED={test_seed}: too many restarts to compare"

  s, d = env.sim, env.sim.data
  z = lambda *shape, dtype=float: wp.zeros(shape, dtype=dtype, device="cpu")  # noqa: E731
  stage = wp.array(stage_before, dtype=int, device="cpu")
  outs = dict(side=z(n, 4), dz=z(n, 4), dplane=z(n, 4), dtop=z(n, 4), dx=z(n, 4), theta=z(n, 4),
              touch=z(n, 4, dtype=int), order_ok=z(n, dtype=int), all_touch=z(n, dtype=int), desired=z(n, dtype=int),
              stage_out=z(n, dtype=int))
  cs.contact_state(object_body=s.object_body, tip_sites=env._tip_sites, tip_radius=env._tip_radius,
                   crossing_finger=env.cfg.crossing_finger, half_extents=env._half_extents, eps=env._eps, xpos=d.xpos,
                   xmat=d.xmat, site_xpos=d.site_xpos, site_xmat=d.site_xmat, link_contact=s.link_contact,
                   start_side=wp.array(start_side, dtype=float, device="cpu"), stage=stage, **outs, device="cpu")
  for name, arr in outs.items():
    in_loop = getattr(env, f"_{name}").numpy()
    np.testing.assert_array_equal(arr.numpy()[keep], in_loop[keep], err_msg=f"{name} APRICOT_TEST_SEED={test_seed}")
  np.testing.assert_array_equal(stage.numpy()[keep], env._stage.numpy()[keep])

  reward, terms = z(n), z(n, len(rw.TERM_NAMES))
  term, cause, success = z(n, dtype=int), z(n, dtype=int), z(n, dtype=int)
  rw.reward(params=env.params, crossing_finger=env.cfg.crossing_finger, object_body=s.object_body,
            tip_sites=env._tip_sites, xpos=d.xpos, xmat=d.xmat, site_xpos=d.site_xpos,
            init_pos=wp.array(init_pos, dtype=wp.vec3, device="cpu"),
            init_xmat=wp.array(init_xmat, dtype=wp.mat33, device="cpu"), stage_out=outs["stage_out"],
            dplane=outs["dplane"], dtop=outs["dtop"], dx=outs["dx"], theta=outs["theta"], touch=outs["touch"],
            side=outs["side"], finger_force=s.finger_force, reward=reward, terms=terms,
            terminated=term, cause=cause, success=success, device="cpu")
  np.testing.assert_array_equal(reward.numpy()[keep], env.rewards.numpy()[keep])
  np.testing.assert_array_equal(terms.numpy()[keep], env.terms.numpy()[keep])
  np.testing.assert_array_equal(success.numpy()[keep], env.success.numpy()[keep])
  # the det term reads dplane with det_to_face = 0 and dtop with 1 (both paid at stages 0 and 1)
  f, s_now = env.cfg.crossing_finger, outs["stage_out"].numpy()
  paid = keep & (s_now <= 1)
  dist = (outs["dtop"] if det_to_face else outs["dplane"]).numpy()[:, f]
  np.testing.assert_allclose(terms.numpy()[paid, 0], -env.params.w_det * dist[paid], rtol=1e-6, atol=1e-9)


def test_the_fingers_forces_are_computed_in_the_step_only_where_r_load_is_paid(bank_report, test_seed):
  """With w_load > 0 the captured step fills the per-finger normal forces (the grasp bank's fingers
  press the object) and the load term reads them; with w_load = 0 the step skips them."""
  n = 8
  for w_load, charged in ((0.0, False), (0.05, True)):
    reward = rw.params_to_dict(rw.params_abc(w_load=w_load, next_finger=1.0))
    env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=n, device="cpu", seed=test_seed % 1000), reward=reward),
                     bank_report.bank)
    for _ in range(3):
      env.step(torch.zeros(n, env.num_actions))
    forces = env.sim.forces.numpy()
    tag = f"APRICOT_TEST_SEED={test_seed}, w_load {w_load}"
    assert env._charges_load == charged, tag
    if charged:
      assert (forces > 0).sum() >= n, f"{tag}: no finger presses the object"
      at3 = env._stage_out.numpy() == 3
      k = rw.TERM_NAMES.index("load")
      np.testing.assert_allclose(env.terms.numpy()[:, k], np.where(at3, -w_load * forces[:, 1], 0.0), rtol=1e-5,
                                 atol=1e-7, err_msg=tag)
    else:
      assert not forces.any(), f"{tag}: forces computed though nothing charges them"
