"""Evaluation on the CPU: the half-turn metric on scripted states, how a chain carries its
worlds from one primitive to the next, and every command (eval, eval --grid, tsne, play)
end to end with 1-iteration checkpoints, plus bad input (one line, exit 2, no files left)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import torch
import warp as wp

from apricot.cli import main
from apricot.eval import chain as ev
from apricot.eval import grid
from apricot.eval import halfturn as ht
from apricot.kernels.contact_state import clockwise_order_ok
from apricot.rl.checkpoint import load_checkpoint, save_checkpoint
from apricot.rl.policy import load_policy
from apricot.rl.run import RunConfig
from apricot.rl.train import train
from apricot.sim.shapes import ALL_SHAPES, SHAPE_SETS
from apricot.sim.worlds import SimConfig
from apricot.tasks import get_task


# -- fixtures: a 1-iteration primitive_a teacher, the same weights as B, C and D, a student ----

@pytest.fixture(scope="module")
def ckpts(tmp_path_factory, bank_file):
  """A.pt trained for one PPO iteration; B, C, D carry its weights with their own task and env
  config (crossing finger, reward), which is all a chain needs of them."""
  folder = tmp_path_factory.mktemp("ckpts")
  a = train(RunConfig(task="primitive_a", num_envs=8, device="cpu", max_iterations=1, log_dir=str(folder / "a"),
                      bank=str(bank_file)), log=lambda s: None)
  ck = load_checkpoint(a)
  paths = {"A": folder / "A.pt"}
  save_checkpoint(paths["A"], ck)
  for name in "BCD":
    task = get_task(f"primitive_{name.lower()}")
    meta = json.loads(ck["config"])
    meta["task"] = task.name
    meta["env"].update(crossing_finger=task.crossing_finger, reward=task.reward, episode_length=task.episode_length)
    paths[name] = folder / f"{name}.pt"
    save_checkpoint(paths[name], {**ck, "task": task.name, "config": json.dumps(meta)})
  return paths


@pytest.fixture(scope="module")
def student(tmp_path_factory, ckpts, bank_file):
  from apricot.rl.student import StudentConfig, StudentRunConfig, train_student

  folder = tmp_path_factory.mktemp("student")
  cfg = StudentConfig(num_steps_per_env=4, num_learning_epochs=1, num_mini_batches=1, eval_interval=0,
                      save_interval=0)
  return train_student(StudentRunConfig(task="primitive_a", teacher=str(ckpts["A"]), num_envs=4, device="cpu",
                                   max_iterations=1, log_dir=str(folder), bank=str(bank_file), config=cfg),
                       log=lambda s: None)


def _chain(ckpts, names="ABCD"):
  return ",".join(str(ckpts[n]) for n in names)


# -- the half-turn metric on scripted states -------------------------------------------------

def _yaw_quat(deg):
  h = math.radians(deg) / 2
  return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])


def _about_x(deg):
  h = math.radians(deg) / 2
  return np.array([math.cos(h), math.sin(h), 0.0, 0.0])


@pytest.fixture(scope="module")
def held(bank_report):
  """A real held grasp: the object's start quaternion and the fingertips in its frame."""
  mjm, sites, oq = ev.model_info()
  q = bank_report.bank.qpos[:1].astype(np.float64)
  return q[0, oq + 3:oq + 7], ht.tips_in_object_frame(mjm, sites, oq, q)[0]


def _after_turn(q0, tips0, deg):
  """The object yawed by `deg` about the vertical with the hand back in its start posture: in
  the object frame the world-fixed tips turn by −deg about z."""
  c, s = math.cos(math.radians(-deg)), math.sin(math.radians(-deg))
  rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
  return ht.quat_mul(_yaw_quat(deg), q0), tips0 @ rz.T


def _judge(q0, q1, tips, touch=(1, 1, 1, 1)):
  ok, err = ht.half_turn_success(q0[None], q1[None], tips[None], np.array([touch], bool))
  return bool(ok[0]), math.degrees(err[0])


def test_the_start_grasp_is_the_initial_grasp_type(held):
  q0, tips0 = held
  assert ht.initial_grasp(tips0[None], np.ones((1, 4), bool))[0]
  assert tips0[0, 0] < 0 < tips0[1:, 0].min()  # thumb on −x, I/M/R on +x


@pytest.mark.parametrize("deg, passes", [(180, True), (-180, True), (170, True), (193, True), (150, False),
                                         (210, False), (0, False), (90, False)])
def test_half_turn_needs_180_degrees_within_tolerance(held, deg, passes):
  q0, tips0 = held
  q1, tips1 = _after_turn(q0, tips0, deg)
  ok, err = _judge(q0, q1, tips1)
  assert ok is passes
  assert err == pytest.approx(abs(((deg - 180) + 180) % 360 - 180), abs=1e-6)


def test_a_dropped_object_fails(held):
  q0, tips0 = held
  q1, tips1 = _after_turn(q0, tips0, 180)
  tumbled = ht.quat_mul(q1, _about_x(80))
  assert not _judge(q0, tumbled, tips1 + np.array([0, 0, 0.3]), (0, 0, 0, 0))[0]
  assert not _judge(q0, q1, tips1, (0, 0, 0, 0))[0]  # right yaw and tip geometry, but nothing touches
  assert not _judge(q0, q1, tips1, (1, 1, 1, 0))[0]  # the ring finger let go


def test_a_swapped_finger_order_fails(held):
  q0, tips0 = held
  q1, tips1 = _after_turn(q0, tips0, 180)
  assert _judge(q0, q1, tips1)[0]
  assert not _judge(q0, q1, tips1[[0, 2, 1, 3]])[0]  # I and M exchanged: T, M, I, R
  assert not _judge(q0, q1, tips1[[0, 3, 2, 1]])[0]  # counter-clockwise T, R, M, I
  wrong_side = tips1.copy()
  wrong_side[0, 0] *= -1  # the thumb on the fingers' face
  assert not _judge(q0, q1, wrong_side)[0]


@pytest.mark.parametrize("tilt, shift, passes", [(0, 0, True), (14, 0, True), (16, 0, False), (0, 0.019, True),
                                                  (0, 0.021, False)])
def test_a_half_turn_ends_upright_and_where_it_started(held, tilt, shift, passes):
  """Each primitive bounds roll and drift from its own start only: the chain's test bounds the
  tilt (15°) and the shift (2 cm) from the chain's start."""
  q0, tips0 = held
  q1, tips1 = _after_turn(q0, tips0, 180)
  q1 = ht.quat_mul(_about_x(tilt), q1)  # about the world x, after the turn
  p0 = np.array([[0.01, 0.02, -0.03]])
  ok, _ = ht.half_turn_success(q0[None], q1[None], tips1[None], np.ones((1, 4), bool), ht.HalfTurnConfig(), p0,
                               p0 + np.array([[0.0, shift * 0.6, shift * 0.8]]))
  assert bool(ok[0]) is passes
  assert math.degrees(ht.tilt_between(q0[None], q1[None])[0]) == pytest.approx(tilt, abs=1e-6)


def test_tilt_is_how_far_the_vertical_is_turned(test_seed):
  """Against rotation matrices (MuJoCo's quat2Mat): the angle between the world vertical and
  R_end R_startᵀ applied to it; a further yaw about the vertical changes nothing."""
  rng = np.random.default_rng(test_seed)
  q0, q1 = (q / np.linalg.norm(q, axis=1, keepdims=True) for q in rng.normal(size=(2, 32, 4)))
  want = []
  for a, b in zip(q0, q1):
    ra, rb = np.zeros(9), np.zeros(9)
    mujoco.mju_quat2Mat(ra, a)
    mujoco.mju_quat2Mat(rb, b)
    moved = rb.reshape(3, 3) @ ra.reshape(3, 3).T @ np.array([0.0, 0.0, 1.0])
    want.append(math.acos(np.clip(moved[2], -1, 1)))
  assert np.allclose(ht.tilt_between(q0, q1), want, atol=1e-7)
  yaw = np.stack([np.full(32, math.cos(0.35)), np.zeros(32), np.zeros(32), np.full(32, math.sin(0.35))], 1)
  assert np.allclose(ht.tilt_between(q0, ht.quat_mul(yaw, q1)), want, atol=1e-7)
  assert np.allclose(ht.tilt_between(q0, ht.quat_mul(yaw, q0)), 0.0, atol=1e-7)


def test_yaw_is_the_twist_about_the_vertical(test_seed):
  rng = np.random.default_rng(test_seed)
  q0 = rng.normal(size=(64, 4))
  q0 /= np.linalg.norm(q0, axis=1, keepdims=True)
  yaw = rng.uniform(-math.pi, math.pi, 64)
  q1 = ht.quat_mul(np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1), q0)
  assert np.allclose(ht.wrap_angle(ht.yaw_between(q0, q1) - yaw), 0, atol=1e-9)
  assert np.allclose(ht.wrap_angle(ht.yaw_between(q0, -q1) - yaw), 0, atol=1e-9)  # q and −q: one rotation


@wp.kernel
def _order_kernel(tips: wp.array2d(dtype=wp.vec3), out: wp.array(dtype=int)):
  w = wp.tid()
  out[w] = clockwise_order_ok(tips[w, 0], tips[w, 1], tips[w, 2], tips[w, 3])


def test_numpy_order_test_matches_the_contact_state_kernel(test_seed, held):
  rng = np.random.default_rng(test_seed)
  tips = np.concatenate([rng.normal(scale=0.03, size=(400, 4, 3)),
                         held[1][None] + rng.normal(scale=0.002, size=(100, 4, 3))]).astype(np.float32)
  out = wp.zeros(len(tips), dtype=int, device="cpu")
  wp.launch(_order_kernel, dim=len(tips), inputs=[wp.array(tips, dtype=wp.vec3, device="cpu")], outputs=[out], device="cpu")
  got = ht.clockwise_order(tips.astype(np.float64))
  assert np.array_equal(got, out.numpy() != 0)
  assert 0.05 < got.mean() < 0.9  # both outcomes are exercised


def test_host_fingertips_match_the_batched_simulator(bank_report):
  from apricot.env.config import EnvConfig
  from apricot.env.vec_env import ApricotEnv

  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=4, device="cpu")), bank_report.bank, start_rows=np.arange(4))
  s = env.sim
  pos, mat = s.xpos[:, s.object_body].numpy(), s.xmat[:, s.object_body].numpy().reshape(-1, 3, 3)
  want = np.einsum("wkj,wji->wki", s.site_xpos[:, s.tip_sites].numpy() - pos[:, None], mat)
  mjm, sites, oq = ev.model_info()
  got = ht.tips_in_object_frame(mjm, sites, oq, s.qpos.numpy().astype(np.float64))
  assert np.allclose(got, want, atol=2e-5)
  env.step(torch.zeros(4, env.num_actions))  # the contact-state kernel's sides, after a step that resets no world
  assert not env.dones.any() and np.array_equal(ev.tip_sides(s.qpos.numpy()), env.side.numpy())
  assert set(np.unique(env.side.numpy())) == {-1.0, 1.0}


# -- the chain carries each world on -------------------------------------------------------

@pytest.mark.slow
def test_chain_continues_each_surviving_world_where_it_stopped(ckpts, bank_report, monkeypatch):
  """A 1-iteration policy never succeeds, so success is forced for even worlds (the hand-over
  under test, not the skill); each primitive must start them exactly from their last state."""
  from apricot.eval import rollout

  real, seen = rollout.first_episode, []

  def forced(env, actor, on_step=None):
    start = {"qpos": env.sim.qpos.numpy().copy(), "shape": env.sim.world_shapes.copy(),
             "friction": env.sim.world_friction.copy(), "finger": env.cfg.crossing_finger}
    ep = real(env, actor, on_step)
    ep.success = np.arange(env.num_envs) % 2 == 0
    seen.append((start, ep))
    return ep

  lifts = []

  def lifted(task, ends, device, seed):  # the hand-over test on the first lift_worlds successful ends
    return lifts.append((task, ends.qpos.copy())) or np.array([1.0, 0.0, 1.0])[:len(ends)]

  monkeypatch.setattr(rollout, "first_episode", forced)
  monkeypatch.setattr(ev, "lifted_hold", lifted)
  bank = bank_report.bank.select(np.arange(8))
  policies = [load_policy(ckpts[n]) for n in "ABCD"]
  run = ev.run_chain(policies, bank, "cpu", 0, lift_worlds=3)
  assert [(t, len(q)) for t, q in lifts] == [("primitive_a", 3), ("primitive_b", 2), ("primitive_c", 1)]
  for (_, q), (_, ep) in zip(lifts, seen):
    assert np.array_equal(q, ep.qpos[ep.success][:len(q)])
  assert np.array_equal(run.lift_ended[0], [1, np.nan, 0, np.nan, 1, np.nan, np.nan, np.nan], equal_nan=True)
  assert np.array_equal(run.lift_ended[1], [1, np.nan, np.nan, np.nan, 0, np.nan, np.nan, np.nan], equal_nan=True)
  assert np.isnan(run.lift_ended[3]).all()  # nothing follows primitive_d
  assert [len(start["qpos"]) for start, _ in seen] == [8, 4, 2, 1]
  assert [start["finger"] for start, _ in seen] == [3, 0, 2, 1]  # R, T, M, I cross in turn
  assert np.allclose(seen[0][0]["qpos"], bank.qpos)
  ids = np.arange(8)
  for (start, _), (_, prev) in zip(seen[1:], seen[:-1]):
    keep = prev.success
    assert np.array_equal(start["qpos"], prev.qpos[keep])
    assert np.array_equal(start["shape"], bank.shape_id[ids[keep]])
    assert np.allclose(start["friction"], prev.friction[keep])
    ids = ids[keep]
  assert np.array_equal(run.started.sum(axis=1), [8, 4, 2, 1])
  assert np.array_equal(np.flatnonzero(run.started[1]), [0, 2, 4, 6])
  assert np.array_equal(run.last_qpos[[1, 3, 5, 7]], seen[0][1].qpos[[1, 3, 5, 7]])  # failed in A, stayed there
  assert np.array_equal(run.last_qpos[0], seen[3][1].qpos[0])
  oq = ev.model_info()[2]
  for i, (start, ep) in enumerate(seen):  # each primitive's end, from the chain's start
    rows = np.flatnonzero(run.started[i])
    np.testing.assert_allclose(run.shift[i, rows], np.linalg.norm(ep.qpos[:, oq:oq + 3] - bank.qpos[rows, oq:oq + 3],
                                                                  axis=1), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(run.tilt[i, rows], ht.tilt_between(bank.qpos[rows, oq + 3:oq + 7],
                                                                  ep.qpos[:, oq + 3:oq + 7]), atol=1e-6)
    # each primitive's turn, from its own start (the previous one's end)
    np.testing.assert_allclose(run.turn[i, rows], ht.yaw_between(start["qpos"][:, oq + 3:oq + 7],
                                                                 ep.qpos[:, oq + 3:oq + 7]), atol=1e-5)
  mjm, sites, _ = ev.model_info()
  for i, (start, ep) in enumerate(seen[:3]):  # the lone finger once the next primitive's finger lifts
    rows, lifted = np.flatnonzero(run.started[i]), (0, 2, 1)[i]
    tips = ht.tips_in_object_frame(mjm, sites, oq, ep.qpos.astype(np.float64))
    for w, t in zip(rows, tips):
      side = np.where(t[:, 0] >= 0, 1, -1)
      stay = [f for f in range(4) if f != lifted]
      lone = [f for f in stay if all(side[f] != side[g] for g in stay if g != f)]  # differs from the other two
      want = np.nan
      if lone:
        pair = t[[g for g in stay if g != lone[0]], 1]
        want = max(t[lone[0], 1] - pair.max(), pair.min() - t[lone[0], 1], 0.0)
      np.testing.assert_allclose(run.handover_gap[i, w], want, atol=1e-9, err_msg=f"primitive {i}, world {w}")
  assert np.isnan(run.handover_gap[3]).all()  # nothing follows primitive_d
  report = ev.summarize(run, "chain", ht.HalfTurnConfig(), policies)
  assert report["primitives"][0]["mean_tilt_deg"] == pytest.approx(
    math.degrees(run.tilt[0, run.success[0]].mean()))
  assert report["primitives"][1]["mean_turn_deg"] == pytest.approx(
    math.degrees(run.turn[1, run.success[1] & run.started[1]].mean()))
  assert "turn the object" in ev.format_report(report)
  for i, p in enumerate(report["primitives"][:3]):  # untrained, the three others may all be on one side: NaN
    gaps = run.handover_gap[i][run.success[i] & run.started[i]]
    assert (p["handover_gap_mm"] is None) == bool(np.isnan(gaps).all())
    if p["handover_gap_mm"] is not None:
      assert p["handover_gap_mm"] == pytest.approx(1000 * np.nanmean(gaps))
  assert report["primitives"][3]["handover_gap_mm"] is None
  placed = dataclasses.replace(run, handover_gap=run.handover_gap.copy())
  placed.handover_gap[0] = np.where(np.arange(8) % 2 == 0, 0.012, 0.030)  # the even worlds succeeded: 12 mm
  a = ev.summarize(placed, "chain", ht.HalfTurnConfig(), policies)
  assert a["primitives"][0]["handover_finger"] == "T" and a["primitives"][0]["handover_gap_mm"] == pytest.approx(12.0)
  assert "with T lifted, the lone finger of their ends lies 12.0 mm outside the span" in ev.format_report(a)
  lift, depth = a["primitives"][0]["handover_lift"], f"{1000 * ALL_SHAPES[bank.shape_id[0]].depth:g}"
  assert (lift["tested"], lift["ended"], lift["by_depth"][depth][0] >= 1) == (3, 2, True)
  assert [sum(c) for c in zip(*lift["by_depth"].values())] == [2, 3]
  assert "held with T lifted (zero actions, colliding with nothing), 2 of 3 of their ends end early" in \
    ev.format_report(a)
  assert a["primitives"][3]["handover_lift"] is None
  assert report["chain"]["survived"] == 1  # world 0; 2 fails in B (2nd of 0, 2, 4, 6), 4 in C (2nd of 0, 4)
  assert report["per_world"]["failed_at"][:5] == [None, "primitive_a", "primitive_b", "primitive_a", "primitive_c"]
  assert [p["started"] for p in report["primitives"]] == [8, 4, 2, 1]
  # world 2 missed primitive_b's contact-state with the ring finger gone round to its other side
  alt = dataclasses.replace(run, moved=np.zeros_like(run.moved), terminated=run.terminated.copy(),
                            broken=run.broken.copy())
  alt.terminated[1, 2] = alt.broken[1, 2] = False
  alt.moved[1, 2, 3] = alt.moved[1, 2, 0] = True  # the thumb, primitive_b's own crossing finger, does not count
  summary = ev.summarize(alt, "chain", ht.HalfTurnConfig(), policies)
  assert summary["primitives"][1]["not_reached_moved"] == {"I": 0, "M": 0, "R": 1}
  assert "on the other side of the mid-plane than they began (not the desired contact-state): R 1" in \
    ev.format_report(summary)


@pytest.mark.slow
def test_an_episode_reports_its_highest_stage_and_mean_pointing_angles(ckpts, bank_report):
  """first_episode's per-world highest stage and mean pointing angles equal those recorded after
  every step, over the steps of each world's first episode (its ending step included)."""
  from apricot.env.vec_env import ApricotEnv
  from apricot.eval import rollout
  from apricot.rl.policy import Actor

  policy = load_policy(ckpts["A"])
  bank = bank_report.bank.select(np.arange(6))
  env = ApricotEnv(policy.env_config(6, "cpu", 3), bank, start_rows=np.arange(6))
  steps = []
  ep = rollout.first_episode(env, Actor(policy, env).act, lambda env, new: steps.append(
    (env.theta.numpy().copy(), env.stage.numpy().copy(), env.dones.numpy().copy())) and False)
  theta, stage, done = (np.array([s[k] for s in steps]) for k in range(3))
  first_done = np.where(done.any(axis=0), done.argmax(axis=0), len(steps) - 1)
  for w in range(6):
    upto = slice(0, first_done[w] + 1)
    np.testing.assert_allclose(ep.pointing[w], theta[upto, w].astype(np.float64).mean(axis=0), rtol=1e-5, atol=1e-6)
    assert ep.highest_stage[w] == stage[upto, w].max(), (w, ep.highest_stage, stage[upto, w])
  assert np.all((ep.pointing >= 0) & (ep.pointing <= np.pi))
  report = ev.summarize(ev.run_chain([policy], bank, "cpu", 3), "primitive", ht.HalfTurnConfig(), [policy])
  p = report["primitives"][0]
  assert set(p["pointing_deg"]) == set("TIMR") and 0.0 <= p["mean_highest_stage"] <= 3.0
  assert "mean pointing angles" in ev.format_report(report)


# -- the commands end to end -----------------------------------------------------------------

@pytest.mark.slow
def test_eval_chain_writes_a_report(ckpts, tmp_path, capsys):
  out = tmp_path / "chain.json"
  assert main(["eval", "--chain", _chain(ckpts), "--num-envs", "9", "--device", "cpu", "--json", str(out)]) == 0
  text = capsys.readouterr().out
  assert "chain success" in text and "primitive_d" in text
  r = json.loads(out.read_text())
  assert r["tasks"] == ["primitive_a", "primitive_b", "primitive_c", "primitive_d"] and r["worlds"] == 9
  assert r["source"] == "train" and sorted({s["shape"] for s in r["per_shape"]}) == sorted(
    s.name for s in ALL_SHAPES[:9])
  a = r["primitives"][0]
  assert a["started"] == 9 and a["succeeded"] + a["terminated"] + a["causes"]["broken"] + \
    a["causes"]["not_reached"] >= 9
  assert r["chain"]["successes"] == sum(r["per_world"]["success"]) == 0  # one PPO iteration cannot turn it
  errs = [e for e in r["per_world"]["yaw_error_deg"] if e is not None]
  assert errs and r["chain"]["mean_final_yaw_error_deg"] == pytest.approx(np.mean(errs), abs=1e-2)
  assert r["chain"]["yaw_tolerance_deg"] == 15.0


@pytest.mark.slow
def test_single_checkpoint_under_both_metrics(ckpts, bank_file, tmp_path):
  """The baseline path: one policy, one episode, judged by the half-turn metric."""
  prim, chain = tmp_path / "p.json", tmp_path / "c.json"
  base = ["eval", "--checkpoint", str(ckpts["A"]), "--bank", str(bank_file), "--num-envs", "6", "--device", "cpu"]
  assert main([*base, "--json", str(prim)]) == 0
  assert main([*base, "--metric", "chain", "--yaw-tolerance", "20", "--json", str(chain)]) == 0
  p, c = json.loads(prim.read_text()), json.loads(chain.read_text())
  assert "chain" not in p and p["metric"] == "primitive" and p["source"] == "bank"
  assert p["primitives"][0]["succeeded"] == sum(p["per_world"]["success"])
  assert c["chain"]["yaw_tolerance_deg"] == 20.0 and c["chain"]["successes"] == 0
  failed = c["per_world"]["failed_at"]
  assert sum(f is not None for f in failed) == c["primitives"][0]["terminated"] + c["primitives"][0]["causes"]["broken"]
  assert c["chain"]["survived"] == 6 - sum(f is not None for f in failed)


@pytest.mark.slow
def test_compare_runs_every_method_from_the_same_states(ckpts, student, tmp_path, capsys):
  """APriCoT's chain, a baseline and a student in one table (the baseline: A's weights under
  baseline_a's task and env, with a short episode to keep the test quick)."""
  ck = load_checkpoint(ckpts["A"])
  meta, task = json.loads(ck["config"]), get_task("baseline_a")
  meta["task"] = task.name
  meta["env"].update(reward=task.reward, reward_kind=task.reward_kind, episode_length=30)
  base = tmp_path / "baseline_a.pt"
  save_checkpoint(base, {**ck, "task": task.name, "config": json.dumps(meta)})
  out_csv, out_json = tmp_path / "t.csv", tmp_path / "t.json"
  assert main(["compare", "--method", f"apricot={_chain(ckpts)}", "--method", f"andrychowicz={base}",
               "--method", f"student_a={student}", "--num-envs", "6", "--device", "cpu", "--csv", str(out_csv),
               "--json", str(out_json)]) == 0
  text = capsys.readouterr().out
  assert "chain success = yaw 180° ± 15°" in text and "andrychowicz" in text
  rows = list(csv.DictReader(out_csv.open()))
  assert [r["method"] for r in rows] == ["apricot", "andrychowicz", "student_a"]
  assert rows[0]["policies"] == "primitive_a→primitive_b→primitive_c→primitive_d (teacher)"
  assert rows[2]["policies"] == "primitive_a (student)"
  r = json.loads(out_json.read_text())
  shapes = [rep["per_world"]["shape"] for rep in r["reports"].values()]
  assert all(s == shapes[0] for s in shapes) and len(shapes[0]) == 6
  for row, rep in zip(r["table"], r["reports"].values()):
    assert row["successes"] == rep["chain"]["successes"] == 0 and row["worlds"] == 6
    assert row["dropped"] == sum(p["causes"]["dropped"] for p in rep["primitives"])
  assert r["reports"]["andrychowicz"]["tasks"] == ["baseline_a"]


@pytest.mark.slow
def test_student_checkpoint_evaluates(student, bank_file, tmp_path):
  out = tmp_path / "s.json"
  assert main(["eval", "--checkpoint", str(student), "--bank", str(bank_file), "--num-envs", "4", "--device", "cpu",
               "--metric", "chain", "--json", str(out)]) == 0
  r = json.loads(out.read_text())
  assert r["primitives"][0]["policy"] == "student" and r["worlds"] == 4


@pytest.mark.slow
def test_grid_writes_csv_and_heat_map(ckpts, tmp_path):
  table, png = tmp_path / "grid.csv", tmp_path / "grid.png"
  assert main(["eval", "--grid", "--chain", _chain(ckpts), "--per-shape", "1", "--num-envs", "16", "--device", "cpu",
               "--csv", str(table), "--png", str(png)]) == 0
  rows = list(csv.DictReader(table.open()))
  assert list(rows[0]) == ["depth", "eps2", "trials", "successes", "rate"] and len(rows) == 30
  assert {(float(r["depth"]), float(r["eps2"])) for r in rows} == {(s.depth, s.eps2) for s in ALL_SHAPES
                                                                   if s in SHAPE_SETS["grid"]}
  assert all(int(r["trials"]) <= 1 for r in rows) and sum(int(r["trials"]) for r in rows) >= 25
  assert all(int(r["successes"]) == 0 for r in rows)
  assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_grid_figure_prints_every_cell():
  rows = [{"depth": d, "eps2": e, "trials": 10, "successes": k, "rate": k / 10}
          for k, (d, e) in enumerate((d, e) for d in (0.02, 0.035) for e in (0.1, 1.0))]
  rows[-1].update(trials=0, successes=0, rate=None)
  fig = grid.grid_figure(rows, "test")
  texts = sorted(t.get_text() for t in fig.axes[0].texts)
  assert texts == sorted(["0%\n0/10", "10%\n1/10", "20%\n2/10", "n/a"])
  from matplotlib.backends.backend_agg import FigureCanvasAgg

  names = " → ".join(f"primitive_{x} (primitive_{x}_teacher.pt)" for x in "abcd")  # what eval --grid writes
  for cells in (rows, [{**r, "eps2": e} for r in rows for e in (0.25, 0.5, 0.75)] + rows):
    fig = grid.grid_figure(cells, f"chain success, 1000 initial states per shape\n{names}")
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    box = fig.axes[0].title.get_window_extent(canvas.get_renderer())
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width, (box, fig.bbox.width)


@pytest.mark.slow
def test_tsne_of_teacher_and_student(ckpts, student, bank_file, tmp_path, bank_report):
  from apricot.tools import tsne

  out = tmp_path / "t.png"
  assert main(["tsne", "--checkpoint", str(ckpts["A"]), "--out", str(out), "--iterations", "4", "--num-envs", "9",
               "--bank", str(bank_file), "--device", "cpu"]) == 0
  assert out.read_bytes()[:4] == b"\x89PNG"
  z, sid = tsne.collect_latents(load_policy(ckpts["A"]), bank_report.bank, 9, 2, "cpu", 0)
  assert z.shape == (18, 8) and len(np.unique(sid)) == 9
  first = z[:9]
  assert np.abs(first[:, None] - first[None]).max(axis=-1)[~np.eye(9, dtype=bool)].min() > 1e-4  # z reads each h_t
  out_s = tmp_path / "s.png"
  assert main(["tsne", "--checkpoint", str(student), "--out", str(out_s), "--iterations", "3", "--num-envs", "9",
               "--bank", str(bank_file), "--device", "cpu"]) == 0
  assert out_s.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_play_writes_usd_that_follows_the_simulation(ckpts, bank_report, tmp_path):
  from pxr import Usd, UsdGeom

  from apricot.tools import usd as usd_export

  path = tmp_path / "roll.usd"
  bank = bank_report.bank.select(np.arange(3))
  policies = [load_policy(ckpts["A"]), load_policy(ckpts["B"])]
  rec, run = usd_export.play(policies, bank, [0, 2], path, "cpu", 0, steps=24)
  traj = rec.trajectory
  assert traj.shape == (25, 2, 23) and np.allclose(traj[0], bank.qpos[[0, 2]])
  assert np.allclose(traj[-1], run.last_qpos[[0, 2]], atol=1e-6)  # the recorder agrees with the episode records
  stage = Usd.Stage.Open(str(path))
  info = json.loads(stage.GetRootLayer().customLayerData["apricot"])
  assert stage.GetEndTimeCode() == 24 and stage.GetTimeCodesPerSecond() == pytest.approx(20.0)
  _, _, oq = ev.model_info()
  moved = 0.0
  for k, w in enumerate([0, 2]):
    prims = info["worlds"][str(w)]
    shape = next(s for s in ALL_SHAPES if s.name == prims["shape"])
    assert shape == ALL_SHAPES[bank.shape_id[w]]
    obj, root = stage.GetPrimAtPath(prims["object"]), stage.GetPrimAtPath(prims["root"])
    mesh = UsdGeom.Mesh(obj.GetChildren()[0])
    local = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    for t in (0, 6, 13, 24):
      m = np.array(UsdGeom.Xformable(obj).ComputeLocalToWorldTransform(t)) @ np.linalg.inv(
        np.array(UsdGeom.Xformable(root).ComputeLocalToWorldTransform(t)))
      world = np.c_[local, np.ones(len(local))] @ m
      pos, quat = traj[t, k, oq:oq + 3], traj[t, k, oq + 3:oq + 7]
      rot = np.zeros(9)
      mujoco.mju_quat2Mat(rot, quat / np.linalg.norm(quat))
      body = (world[:, :3] - pos) @ rot.reshape(3, 3)  # mesh points in the simulated object frame
      assert np.allclose(body.max(axis=0), shape.half_extents, atol=1e-3), (w, t)
      assert np.allclose(body.min(axis=0), -np.array(shape.half_extents), atol=1e-3), (w, t)
    moved = max(moved, np.abs(traj[:, k, oq:oq + 7] - traj[0, k, oq:oq + 7]).max())
  assert moved > 1e-4  # the samples tested are not all one pose


@pytest.mark.slow
def test_cli_play_runs(ckpts, bank_file, tmp_path, capsys):
  path = tmp_path / "p.usda"
  assert main(["play", "--chain", _chain(ckpts, "AB"), "--usd", str(path), "--worlds", "1", "--num-envs", "2",
               "--steps", "5", "--bank", str(bank_file), "--device", "cpu"]) == 0
  assert "wrote" in capsys.readouterr().out
  from pxr import Usd

  assert Usd.Stage.Open(str(path)).GetEndTimeCode() == 5


# -- bad input -------------------------------------------------------------------------------

BAD = [
  (["eval", "--chain", "{A},{C}"], "chain order: primitive_c (C.pt) starts from primitive_b's final states"),
  (["eval", "--chain", "{B},{A}"], "primitive_b starts from primitive_a's final states"),
  (["eval", "--chain", "{A},{tmp}/missing.pt"], "checkpoint not found"),
  (["eval", "--checkpoint", "{A}", "--shapes", "blobs"], "unknown shape set 'blobs'"),
  (["eval", "--checkpoint", "{A}", "--json", "{tmp}/nowhere/r.json"], "output folder does not exist"),
  (["eval", "--checkpoint", "{A}", "--chain", "{A}"], "give either --chain"),
  (["eval", "--chain", "{A},{B}", "--metric", "primitive"], "judged by the chain metric"),
  (["eval", "--grid", "--checkpoint", "{A}", "--csv", "{tmp}/g.csv"], "--grid needs --csv FILE and --png FILE"),
  (["eval", "--grid", "--checkpoint", "{A}", "--csv", "{tmp}/g.csv", "--png", "{tmp}/nowhere/g.png"],
   "output folder does not exist"),
  (["eval", "--checkpoint", "{A}", "--num-envs", "0"], "positive integer"),
  (["compare", "--method", "{A}"], "--method expects NAME=CKPT[,CKPT...]"),
  (["compare", "--method", "x={A}", "--method", "x={B}"], "--method name 'x' is given twice"),
  (["compare", "--method", "x={A},{C}"], "chain order: primitive_c (C.pt) starts from primitive_b's final states"),
  (["compare", "--method", "x={A}", "--shapes", "round"], "unknown shape set 'round'"),
  (["compare", "--method", "x={A}", "--csv", "{tmp}/nowhere/t.csv"], "output folder does not exist"),
  (["compare", "--method", "x={tmp}/missing.pt"], "missing.pt"),
  (["tsne", "--checkpoint", "{B}", "--out", "{tmp}/t.png"], "primitive_b starts from primitive_a's final states"),
  (["tsne", "--checkpoint", "{A}", "--out", "{tmp}/nowhere/t.png"], "output folder does not exist"),
  (["play", "--checkpoint", "{A}", "--usd", "{tmp}/r.mp4"], "--usd must end in .usd, .usda, .usdc"),
  (["play", "--checkpoint", "{A}", "--usd", "{tmp}/r.usd", "--worlds", "0,4", "--num-envs", "3"],
   "needs at least 5 worlds"),
  (["play", "--checkpoint", "{A}", "--usd", "{tmp}/r.usd", "--worlds", "a,b"], "comma-separated world indices"),
]


@pytest.mark.slow
@pytest.mark.parametrize("args, message", BAD, ids=[f"{a[0]}-{i}" for i, (a, _) in enumerate(BAD)])
def test_bad_input_is_one_line_and_exit_2(args, message, ckpts, tmp_path, capsys):
  before = set(tmp_path.iterdir())
  args = [a.format(A=ckpts["A"], B=ckpts["B"], C=ckpts["C"], tmp=tmp_path) for a in args]
  assert main([*args, "--device", "cpu"]) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], lines
  assert set(tmp_path.iterdir()) == before  # nothing written, not even a temp file


@pytest.mark.slow
def test_bad_input_from_a_real_process(ckpts, tmp_path):
  out = tmp_path / "r.json"
  proc = subprocess.run([sys.executable, "-m", "apricot.cli", "eval", "--chain", f"{ckpts['A']},{ckpts['D']}",
                         "--device", "cpu", "--json", str(out)], capture_output=True, text=True, timeout=300)
  assert proc.returncode == 2 and not out.exists()
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and "primitive_d (D.pt) starts from primitive_c's final states" in lines[0], proc.stderr


def test_half_turn_checks_name_the_parts_a_world_fails(held):
  """Each part of the test fails on its own: a world short of the turn fails yaw only, a tilted one
  tilt only, a moved one shift only, one whose ring finger let go grasp only; success is all four."""
  q0, tips0 = held
  q1, tips1 = _after_turn(q0, tips0, 180)
  q_short, tips_short = _after_turn(q0, tips0, 160)
  p0 = np.array([0.01, 0.02, -0.03])
  rows = {"none": (q1, tips1, (1, 1, 1, 1), p0), "yaw": (q_short, tips_short, (1, 1, 1, 1), p0),
          "tilt": (ht.quat_mul(_about_x(20), q1), tips1, (1, 1, 1, 1), p0),
          "shift": (q1, tips1, (1, 1, 1, 1), p0 + np.array([0.0, 0.0, 0.025])),
          "grasp": (q1, tips1, (1, 1, 1, 0), p0)}
  n = len(rows)
  args = (np.repeat(q0[None], n, 0), np.stack([r[0] for r in rows.values()]), np.stack([r[1] for r in rows.values()]),
          np.array([r[2] for r in rows.values()], bool), ht.HalfTurnConfig(), np.repeat(p0[None], n, 0),
          np.stack([r[3] for r in rows.values()]))
  checks, err = ht.half_turn_checks(*args)
  assert set(checks) == set(ht.HALF_TURN_CHECKS)
  for i, failing in enumerate(rows):
    failed = {c for c in ht.HALF_TURN_CHECKS if not checks[c][i]}
    assert failed == ({failing} if failing != "none" else set()), (failing, failed)
  ok, err2 = ht.half_turn_success(*args)
  assert ok.tolist() == [True, False, False, False, False] and np.allclose(err, err2)
  assert math.degrees(err[1]) == pytest.approx(20.0, abs=1e-6)
