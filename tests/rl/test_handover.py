"""The hand-over test (apricot.rl.handover) on grasps whose answer is known, and the same-start
evaluation's hand-over figures."""

from __future__ import annotations

import numpy as np
import pytest

from apricot.rl.handover import lifted_hold, next_task
from apricot.rl.same_start import same_start_eval
from apricot.sim.worlds import SimConfig
from apricot.tasks import get_task


def test_the_hand_over_test_drops_a_grasp_whose_lone_finger_lifts(bank_report):
  """From the grasp (T alone on its face against I, M, R), the thumb lifted leaves nothing to hold the
  object against the other three, so every world ends early; the middle or the index finger lifted
  leaves T against two, which hold most (the next primitives' fingers after primitive_a, _b, _c; the
  grasp's thumb sits nearer the index finger's end of the face, so that without it some turn)."""
  ends = bank_report.bank.select(np.arange(8))
  assert lifted_hold("primitive_a", ends, "cpu", 0).tolist() == [1.0] * 8
  assert lifted_hold("primitive_b", ends, "cpu", 0).sum() <= 1
  assert lifted_hold("primitive_c", ends, "cpu", 0).sum() <= 3
  assert [next_task(f"primitive_{x}").crossing_finger for x in "abc"] == [0, 2, 1] and next_task("primitive_d") is None
  with pytest.raises(ValueError, match="primitive_d"):
    lifted_hold("primitive_d", ends, "cpu", 0)


@pytest.mark.slow
def test_a_same_start_evaluation_hands_on_what_holds(bank_report, monkeypatch):
  """Zero actions from the grasps 'succeed' where the env's success flag is forced: the hand-over
  test then runs on those worlds' ends (grasps held still, which drop with the thumb lifted), and
  handed_over = success × held; without a success nothing is tested and nothing handed over."""
  import torch

  import apricot.rl.same_start as same_start
  from apricot.env.vec_env import ApricotEnv

  bank = bank_report.bank.select(np.arange(8))
  task = get_task("primitive_a")
  cfg = task.env_config(SimConfig(num_envs=8, device="cpu"))
  zeros = lambda obs: torch.zeros(8, 13)  # noqa: E731
  plain = same_start_eval(cfg, bank, zeros)
  assert set(plain) == {"success", "stage", "return"}
  none = same_start_eval(cfg, bank, zeros, handover="primitive_a")
  assert none["success"] == 0.0 and (none["tested"], none["held"], none["handed_over"]) == (0.0, 0.0, 0.0)
  seen = []

  def lifted(task, ends, device, seed):
    seen.append((task, ends))
    return lifted_hold(task, ends, device, seed)

  real_step = ApricotEnv.step

  def step(self, actions):  # every second world is flagged successful, so its episode (zero actions) ends so
    out = real_step(self, actions)
    if not seen and self.cfg.crossing_finger == task.crossing_finger:
      self.success[::2] = 1
    return out

  monkeypatch.setattr(ApricotEnv, "step", step)
  monkeypatch.setattr(same_start, "lifted_hold", lifted)
  forced = same_start_eval(cfg, bank, zeros, handover="primitive_a")
  assert forced["success"] == 0.5 and forced["tested"] == 4.0 and [t for t, _ in seen] == ["primitive_a"]
  assert forced["held"] == 0.0 and forced["handed_over"] == 0.0  # the grasp drops with the thumb lifted
  assert len(seen[0][1]) == 4 and np.isfinite(seen[0][1].qpos).all()
