"""The start-state curriculum: what it harvests, how it weights starts, that the env draws from
it in the shares asked for (inside the captured step), and that a resumed run keeps it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from apricot.env.config import EnvConfig
from apricot.env.vec_env import ApricotEnv
from apricot.errors import ApricotError
from apricot.rl.curriculum import FAR_SIDE, OVER_TOP, Curriculum, CurriculumConfig, start_weight
from apricot.sim.worlds import SimConfig

R = 3  # primitive_a's crossing finger


def fake_env(n: int = 8, capacity: int = 16):
  """The attributes a Curriculum reads, as plain tensors: world w is set up per test."""
  set_calls = []
  env = SimpleNamespace(
    num_envs=n, device=torch.device("cpu"), archive_capacity=capacity, own_bank_size=10, step_hooks=[],
    cfg=SimpleNamespace(crossing_finger=R),
    sim=SimpleNamespace(mjm=SimpleNamespace(nq=5, nv=4, nu=3), world_shapes=np.arange(n) % 3,
                        qpos=torch.arange(n * 5, dtype=torch.float32).reshape(n, 5), qvel=torch.ones(n, 4),
                        ctrl=torch.full((n, 3), 2.0), contacts=torch.zeros(n, 12, dtype=torch.int32)),
    dones=torch.zeros(n, dtype=torch.int32), terminated=torch.zeros(n, dtype=torch.int32),
    touch=torch.ones(n, 4, dtype=torch.int32), side=torch.full((n, 4), -1.0).index_fill_(1, torch.tensor([R]), 1.0),
    start_side=-torch.ones(n, 4),  # the crossing finger R past the mid-plane, the others on their start sides
    stage=torch.zeros(n, dtype=torch.int32), order_ok=torch.ones(n, dtype=torch.int32),
    dz=torch.linspace(0.001, 0.008, n).unsqueeze(1).repeat(1, 4),
    episode_stats=SimpleNamespace(row_episodes=torch.zeros(10 + capacity), row_successes=torch.zeros(10 + capacity)),
    set_archive=lambda *args, share: set_calls.append((args, share)))
  return env, set_calls


def test_harvest_keeps_only_held_crossing_states_of_the_right_stage_and_side():
  env, calls = fake_env(10)
  cur = Curriculum(env, CurriculumConfig(capacity=16, refresh_every=1, harvest_probability=1.0, own_share=0.4,
                                         intake=1.0))
  assert env.step_hooks == [cur.harvest]
  env.stage[:] = torch.tensor([1, 1, 2, 2, 2, 2, 0, 2, 2, 2], dtype=torch.int32)
  env.side[9, 0] = 1.0  # the thumb walked around the object's end to the far side: a dead end
  env.order_ok[8] = 0  # down the far side past a neighbour (out of clockwise order): a dead end
  env.side[1, R] = -1.0  # world 1: over the top, but still on its start side (not past the mid-plane)
  env.dones[3] = 1  # ended this step: its state is already the next episode's start
  env.terminated[4] = 1
  env.touch[5, 0] = 0  # the thumb let go: the object is not held
  env.side[7, R] = -1.0  # down the "far side" on its own start side cannot be stage 2, but stage says 2: kept
  cur.harvest(env)
  figures = cur.after_iteration()
  a = cur.archive
  assert sorted(zip(a["qpos"][:, 0].tolist(), a["kind"].tolist())) == [(0.0, OVER_TOP), (10.0, FAR_SIDE),
                                                                        (35.0, FAR_SIDE)]
  assert a["shape_id"].tolist() == [0, 2, 1]  # the worlds' own shapes (world w has shape w % 3)
  assert torch.equal(a["start_side"], -torch.ones(3, 4))
  assert figures["Curriculum/archive_size"] == 3 and figures["Curriculum/harvested"] == 3
  (qpos, _, _, _, shape_id, start_side, stage, weight), share = calls[-1]
  assert share == pytest.approx(0.6) and sorted(stage.tolist()) == [1, 2, 2]  # stage = the highest reached
  assert torch.allclose(cur.weights(), torch.full((3,), 0.25))  # untried starts
  assert torch.allclose(weight, torch.ones(3))  # each alone in its shape: it takes all of the shape's draws
  cur.after_iteration()  # nothing new harvested: the slots were emptied
  assert len(cur.archive["qpos"]) == 3


def test_weights_follow_the_recorded_outcomes():
  assert float(start_weight(torch.tensor(0.0), torch.tensor(0.0), 0.02)) == pytest.approx(0.25)
  half, rare, never, always = (float(start_weight(torch.tensor(s), torch.tensor(8.0), 0.02)) for s in (4.0, 1.0, 0.0, 8.0))
  assert half > rare > never and never == pytest.approx(always) and never >= 0.02
  env, calls = fake_env()
  cur = Curriculum(env, CurriculumConfig(capacity=16, refresh_every=1, harvest_probability=1.0, memory=8.0,
                                         intake=1.0))
  env.stage[:3] = torch.tensor([2, 2, 2], dtype=torch.int32)
  cur.harvest(env)
  cur.after_iteration()
  assert len(cur.archive["qpos"]) == 3
  stats = env.episode_stats
  stats.row_episodes[10:13] = torch.tensor([4.0, 20.0, 0.0])  # archive rows follow the 10 bank rows
  stats.row_successes[10:13] = torch.tensor([2.0, 0.0, 0.0])
  cur.after_iteration()
  a = cur.archive
  assert a["episodes"].tolist() == pytest.approx([4.0, 8.0, 0.0])  # 20 episodes fade to the memory of 8
  assert a["successes"].tolist() == pytest.approx([2.0, 0.0, 0.0])
  w = cur.weights()
  assert float(w[0]) == pytest.approx(float(w[2]), abs=1e-6) and w[2] > w[1]  # half succeeded ~ untried > never
  assert float(stats.row_episodes.sum()) == 0.0  # the counts were consumed


def test_a_full_archive_keeps_the_most_learnable_starts():
  env, _ = fake_env(n=8, capacity=4)
  cur = Curriculum(env, CurriculumConfig(capacity=4, refresh_every=1, harvest_probability=1.0, intake=1.0,
                                         far_side_share=1.0))
  env.stage[:4] = 2
  cur.harvest(env)
  cur.after_iteration()
  env.episode_stats.row_episodes[10:14] = 8.0
  env.episode_stats.row_successes[10:14] = torch.tensor([4.0, 0.0, 8.0, 3.0])
  env.stage[:] = 0
  env.stage[4:6] = 2
  cur.harvest(env)
  cur.after_iteration()
  kept = sorted(cur.archive["qpos"][:, 0].tolist())
  assert kept == [0.0, 15.0, 20.0, 25.0]  # the 4/8 and 3/8 starts and the two untried ones


def test_the_kinds_keep_their_shares_of_the_capacity_and_the_draws():
  """A policy lying over the top harvests that kind in every world: it neither evicts the few
  far-side states nor takes their share of the draws, and each refresh takes in at most
  `intake` of a kind's capacity."""
  env, calls = fake_env(n=8, capacity=16)
  cfg = CurriculumConfig(capacity=16, refresh_every=1, harvest_probability=1.0, far_side_share=0.25, intake=0.5)
  assert (cfg.kind_capacity(OVER_TOP), cfg.kind_capacity(FAR_SIDE)) == (12, 4)
  cur = Curriculum(env, cfg)
  env.stage[:] = 2
  env.stage[[0, 3]] = 1  # worlds 0 and 3 (shapes 0 and 0) over the top, the rest down the far side
  cur.harvest(env)
  cur.after_iteration()
  a = cur.archive
  assert int((a["kind"] == FAR_SIDE).sum()) == 2  # 6 harvested, intake 0.5 of 4
  assert int((a["kind"] == OVER_TOP).sum()) == 2
  far_rows = set(a["qpos"][a["kind"] == FAR_SIDE, 0].tolist())
  env.stage[:] = 1  # now every world lies over the top
  for _ in range(5):
    cur.harvest(env)
    cur.after_iteration()
  a = cur.archive
  assert int((a["kind"] == OVER_TOP).sum()) == 12  # filled, 6 at most per refresh
  assert set(a["qpos"][a["kind"] == FAR_SIDE, 0].tolist()) == far_rows  # the far side kept
  weight, checked = calls[-1][0][-1], 0
  for shape in range(3):  # every shape has over-top states now; those with far-side ones give them 1/4
    mine = a["shape_id"] == shape
    far = mine & (a["kind"] == FAR_SIDE)
    assert bool((mine & (a["kind"] == OVER_TOP)).any())
    if far.any():
      assert float(weight[far].sum() / weight[mine].sum()) == pytest.approx(0.25)
      checked += 1
  assert checked >= 1


def test_seeds_stay_for_the_run_with_their_share_of_the_draws():
  """Tried and failed, the posed seeds weigh less than any untried harvest; a kind filled with
  harvest every refresh still keeps them, and down the far side they keep `seed_share` of the
  draws (over the top they are drawn with the harvest by weight)."""
  env, calls = fake_env(n=8, capacity=16)
  cfg = CurriculumConfig(capacity=16, refresh_every=1, harvest_probability=1.0, far_side_share=0.25, intake=1.0,
                         seed_share=0.4)
  cur = Curriculum(env, cfg)
  n = 3
  bank = SimpleNamespace(qpos=np.full((n, 5), -1.0, np.float32), qvel=np.ones((n, 4), np.float32),
                         ctrl=np.zeros((n, 3), np.float32), contacts=np.ones((n, 12), np.int8),
                         start_side=-np.ones((n, 4), np.float32), shape_id=np.zeros(n, np.int64),
                         stage=np.array([2, 2, 1], np.int8))
  assert cur.seed(bank) == 3
  assert cur.figures()["Curriculum/seeds"] == 3
  env.episode_stats.row_episodes[10:13] = 8.0  # tried 8 times each, never succeeded
  env.stage[:] = 2  # every world down the far side, every refresh
  for _ in range(4):
    env.sim.qpos += 100.0  # fresh states
    cur.harvest(env)
    cur.after_iteration()
  a = cur.archive
  far = a["kind"] == FAR_SIDE
  assert int(far.sum()) == cfg.kind_capacity(FAR_SIDE) == 4
  assert int((far & a["posed"]).sum()) == 2 and bool((a["qpos"][a["posed"], 0] == -1.0).all())
  assert float(cur.weights()[a["posed"] & far].max()) < 0.25  # outweighed by the untried harvest, yet kept
  weight = calls[-1][0][-1]
  shape0 = (a["shape_id"] == 0) & far
  assert float(weight[shape0 & a["posed"]].sum() / weight[shape0].sum()) == pytest.approx(0.4)
  assert bool((a["shape_id"][far & ~a["posed"]] == 0).any())  # the harvest's part of shape 0 is there
  env.stage[:] = 1  # now every world lies over the top
  env.episode_stats.row_episodes[:] = 0.0
  cur.harvest(env)
  cur.after_iteration()
  a, weight = cur.archive, calls[-1][0][-1]
  over = (a["shape_id"] == 0) & (a["kind"] == OVER_TOP)
  seed = over & a["posed"]
  assert int(seed.sum()) == 1 and int(over.sum()) > 1
  assert torch.allclose(weight[over] / weight[over].sum(), cur.weights()[over] / cur.weights()[over].sum())


def test_the_far_sides_intake_takes_the_deepest_states():
  """A policy rounding the far rim harvests shallow far-side states by the thousand; beyond the
  intake the deepest join, and the depth goes with the state."""
  env, _ = fake_env(n=8, capacity=16)
  cur = Curriculum(env, CurriculumConfig(capacity=16, refresh_every=1, harvest_probability=1.0, far_side_share=0.25,
                                         intake=0.5))
  env.stage[:] = 2
  env.dz[:, R] = torch.tensor([0.004, 0.001, 0.009, 0.0005, 0.002, 0.007, 0.003, 0.0001])
  env.dz[:, 0] = 1.0  # another finger's depth is not the crossing finger's
  cur.harvest(env)
  cur.after_iteration()
  a = cur.archive
  assert sorted(a["qpos"][:, 0].tolist()) == [10.0, 25.0]  # worlds 2 and 5: 9 and 7 mm deep
  assert sorted(a["depth"].tolist()) == pytest.approx([0.007, 0.009])
  assert cur.figures()["Curriculum/far_side_depth_mm"] == pytest.approx(8.0)


def test_bad_settings_are_one_error():
  for bad in (dict(own_share=0.0), dict(own_share=1.5), dict(capacity=0), dict(far_side_share=-0.1),
              dict(far_side_share=1.2), dict(intake=0.0), dict(intake=2.0), dict(seed_share=-0.5),
              dict(seed_share=1.5)):
    with pytest.raises(ApricotError):
      CurriculumConfig(**bad)
  env, _ = fake_env(capacity=2)
  with pytest.raises(ApricotError, match="reserves 2 archive rows"):
    Curriculum(env, CurriculumConfig(capacity=16))


def test_state_round_trips():
  env, calls = fake_env()
  cur = Curriculum(env, CurriculumConfig(capacity=16, refresh_every=1, harvest_probability=1.0, intake=1.0))
  env.stage[:5] = 2
  cur.harvest(env)
  cur.after_iteration()
  state = cur.state_dict()
  env2, calls2 = fake_env()
  again = Curriculum(env2, CurriculumConfig(capacity=16, refresh_every=1))
  again.load_state_dict(state)
  for k, v in cur.archive.items():
    assert torch.equal(again.archive[k], v), k
  assert len(calls2) == 1 and again.iterations == cur.iterations
  with pytest.raises(ApricotError, match="malformed"):
    again.load_state_dict({"archive": {"qpos": torch.zeros(2, 5)}})
  older = {**state, "archive": {k: v for k, v in state["archive"].items() if k not in ("depth", "posed")}}
  again.load_state_dict(older)  # stored before depths and seed marks were kept: no seeds, depths unknown
  assert len(again.archive["qpos"]) == len(cur.archive["qpos"]) and not bool(again.archive["posed"].any())
  assert bool(again.archive["depth"].isnan().all())


def test_the_env_draws_archived_starts_in_the_share_and_weights_asked_for(bank_report):
  """Episodes of one step, so every world restarts every step: after the graph was captured, an
  archive of two states per world shape (weights 3 : 1) with share 0.6 is drawn from in 60 %
  of the restarts, 3 : 1 within each shape, and restarts carry the archived stage."""
  bank = bank_report.bank
  env = ApricotEnv(EnvConfig(sim=SimConfig(num_envs=8, device="cpu", seed=4), episode_length=1), bank,
                   archive_capacity=32)
  zeros = torch.zeros(8, env.num_actions)
  env.step(zeros)  # the step is captured here, before the archive exists
  rows = [int(np.flatnonzero(bank.shape_id == s)[0]) for s in np.unique(env.sim.world_shapes)]
  pick = np.repeat(rows, 2)
  t = lambda a, dtype=torch.float32: torch.as_tensor(np.asarray(a), dtype=dtype)  # noqa: E731
  weight = torch.tensor([3.0, 1.0] * len(rows))
  stage = torch.tensor([2, 1] * len(rows), dtype=torch.int32)
  env.set_archive(t(bank.qpos[pick]), t(bank.qvel[pick]), t(bank.ctrl[pick]), t(bank.contacts[pick], torch.int32),
                  t(bank.shape_id[pick], torch.int64), -torch.ones(len(pick), 4), stage, weight, share=0.6)
  starts = []
  for _ in range(80):
    env.step(zeros)
    starts.append(env.start_row.clone())
  starts = torch.stack(starts).to(torch.int64) - env.own_bank_size
  archived = starts >= 0
  assert abs(float(archived.float().mean()) - 0.6) < 0.08
  first = (starts[archived] % 2 == 0).float().mean()  # even archive rows carry weight 3 in their shape's pair
  assert abs(float(first) - 0.75) < 0.08
  env.step(zeros)
  from_archive = env.start_row.to(torch.int64) >= env.own_bank_size
  assert bool(from_archive.any())
  want = stage[(env.start_row.to(torch.int64) - env.own_bank_size)[from_archive]]
  # a fresh world from the archive carries the state's stage into its first step
  assert torch.equal(env.start_stage[from_archive], want)
  with pytest.raises(ApricotError, match="do not fit"):
    env.set_archive(*(torch.zeros(33, 1) for _ in range(7)), torch.ones(33), share=0.5)


@pytest.mark.slow
def test_checkpoints_carry_the_curriculum_and_a_resume_restores_it(bank_file, tmp_path, capsys):
  from apricot.rl.checkpoint import load_checkpoint, save_checkpoint
  from apricot.rl.run import RunConfig
  from apricot.rl.train import train

  base = dict(task="primitive_a", num_envs=8, device="cpu", bank=str(bank_file), overrides=("num_steps_per_env=8",))
  first = train(RunConfig(**base, max_iterations=2, log_dir=str(tmp_path / "a")), log=lambda s: None)
  ckpt = load_checkpoint(first)
  state = ckpt["curriculum"]
  assert state["iterations"] == 2 and state["config"]["own_share"] == 0.5
  train(RunConfig(**base, max_iterations=3, log_dir=str(tmp_path / "b"), resume=str(first)), log=lambda s: None)
  assert "curriculum: resumed with" in capsys.readouterr().out
  assert load_checkpoint(tmp_path / "b" / "model_final.pt")["curriculum"]["iterations"] == 3
  del ckpt["curriculum"]
  save_checkpoint(tmp_path / "old.pt", ckpt)
  train(RunConfig(**base, max_iterations=3, log_dir=str(tmp_path / "c"), resume=str(tmp_path / "old.pt")),
        log=lambda s: None)
  assert "no curriculum state; starting a fresh archive" in capsys.readouterr().out
  off = train(RunConfig(**base, max_iterations=1, log_dir=str(tmp_path / "d"), curriculum=False), log=lambda s: None)
  assert "curriculum" not in load_checkpoint(off)


def test_a_banks_crossing_starts_seed_the_archive():
  env, calls = fake_env(capacity=16)
  cur = Curriculum(env, CurriculumConfig(capacity=16, refresh_every=1))
  n = 6
  bank = SimpleNamespace(qpos=np.arange(n * 5, dtype=np.float32).reshape(n, 5), qvel=np.ones((n, 4), np.float32),
                         ctrl=np.zeros((n, 3), np.float32), contacts=np.ones((n, 12), np.int8),
                         start_side=np.ones((n, 4), np.float32), shape_id=np.arange(n) % 3,
                         stage=np.array([0, 1, 2, 0, 2, 0], np.int8))
  assert cur.seed(bank) == 3
  a = cur.archive
  assert a["qpos"][:, 0].tolist() == [5.0, 10.0, 20.0] and a["kind"].tolist() == [OVER_TOP, FAR_SIDE, FAR_SIDE]
  assert a["shape_id"].tolist() == [1, 2, 1] and float(a["episodes"].sum()) == 0.0
  (_, _, _, _, _, _, stage, weight), share = calls[-1]
  assert stage.tolist() == [1, 2, 2] and share == pytest.approx(0.5)


@pytest.mark.slow
def test_training_with_crossing_starts_in_the_bank_seeds_the_archive(bank_report, tmp_path):
  """Crossing starts of a training bank go to the archive; the task's own bank keeps the grasps."""
  import dataclasses as dc

  from apricot.rl.checkpoint import load_checkpoint
  from apricot.rl.run import RunConfig
  from apricot.rl.train import train
  from apricot.sim.bank import save_bank

  b = bank_report.bank
  stage = np.zeros(len(b), np.int8)
  stage[:3] = 2
  side = np.where(stage[:, None] > 0, -1.0, 0.0).repeat(4, axis=1).astype(np.float32)
  save_bank(tmp_path / "bank.npz", dc.replace(b, stage=stage, start_side=side))
  said = []
  out = train(RunConfig(task="primitive_a", num_envs=8, device="cpu", bank=str(tmp_path / "bank.npz"), max_iterations=1,
                        log_dir=str(tmp_path / "run"), overrides=("num_steps_per_env=8",)), log=said.append)
  assert any("3 crossing starts seed the archive" in s for s in said), said
  assert len(load_checkpoint(out)["curriculum"]["archive"]["qpos"]) >= 3


@pytest.mark.slow
def test_a_plain_bank_is_posed_into_seeds_unless_told_not_to(bank_report, tmp_path):
  """With a bank of grasps only, train asks pose_crossings for crossing_seeds of its states and seeds
  the archive with what it returns; 0 seeds, a posing that finds nothing, or a resumed archive ask
  for none (or start empty) and say so."""
  import dataclasses as dc

  from apricot.errors import ApricotError
  from apricot.rl.checkpoint import load_checkpoint
  from apricot.rl.run import RunConfig
  from apricot.rl.train import train
  from apricot.sim.bank import save_bank

  b = bank_report.bank
  save_bank(tmp_path / "bank.npz", b)
  asked = []

  def pose(bank, count):
    asked.append((len(bank), count))
    rows = np.arange(min(count, 4))
    side = -np.sign(bank.start_side[rows]).astype(np.float32)
    return dc.replace(bank.select(rows), stage=np.array([1, 2, 2, 1][:len(rows)], np.int8), start_side=side)

  base = dict(task="primitive_a", num_envs=8, device="cpu", bank=str(tmp_path / "bank.npz"), max_iterations=1,
              overrides=("num_steps_per_env=8",))
  said = []
  out = train(RunConfig(**base, log_dir=str(tmp_path / "a"), crossing_seeds=3), log=said.append, pose_crossings=pose)
  assert asked == [(len(b), 3)], asked
  assert any("posed 1 over the top and 2 down the far side" in s for s in said), said
  assert any("3 crossing starts seed the archive" in s for s in said), said
  assert len(load_checkpoint(out)["curriculum"]["archive"]["qpos"]) >= 3
  train(RunConfig(**base, log_dir=str(tmp_path / "b"), crossing_seeds=0), log=said.append, pose_crossings=pose)
  train(RunConfig(**base, log_dir=str(tmp_path / "c"), curriculum=False), log=said.append, pose_crossings=pose)
  train(RunConfig(**{**base, "max_iterations": 2}, log_dir=str(tmp_path / "d"), resume=str(out)), log=said.append,
        pose_crossings=pose)
  assert len(asked) == 1, asked

  def nothing(bank, count):
    raise ApricotError("no collision-free crossing pose in the chosen states")

  said.clear()
  train(RunConfig(**base, log_dir=str(tmp_path / "e")), log=said.append, pose_crossings=nothing)
  assert any("no collision-free crossing pose" in s and "archive starts empty" in s for s in said), said
