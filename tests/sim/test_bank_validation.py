"""Bank contents are validated before any world starts from them: dtypes, ranks, sizes, finite
and physically sane values, the training shapes. Random damage to a real bank is either
harmless or one BankError; training from a damaged bank is one line and exit 2."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from apricot.cli import main
from apricot.errors import ApricotError
from apricot.sim.bank import BankError, load_bank, scene_model, validate_bank
from apricot.sim.shapes import shape_ids

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
GRID_ONLY = np.setdiff1d(shape_ids("grid"), shape_ids("train"))
"""The grid's held-out shapes (the grid shares some with the training set)."""
FIELDS = ("qpos", "qvel", "ctrl", "shape_id", "friction", "contacts", "start_side", "stage")


def _raw(bank) -> dict:
  return {k: np.array(getattr(bank, k)) for k in FIELDS}


def _write(path, arrays: dict) -> None:
  np.savez(path, format=np.array("apricot-bank"), version=np.array(2), source=np.array("sim"), **arrays)


def test_a_generated_bank_passes(bank_report):
  validate_bank(bank_report.bank, scene_model(), "train")


DAMAGE = st.sampled_from(["nan", "inf", "huge", "float_ids", "bool_ids", "rank0", "rank3", "grid_ids", "quat",
                          "far_object", "joint", "ctrl", "speed", "friction", "contacts", "object_dtype", "rows"])


@FUZZ
@given(damage=DAMAGE, field=st.sampled_from(FIELDS), row=st.integers(0, 10 ** 6), col=st.integers(0, 10 ** 6),
       scale=st.floats(1e3, 1e30))
def test_random_damage_is_one_bank_error(tmp_path, bank_report, damage, field, row, col, scale):
  arrays = _raw(bank_report.bank)
  n = len(arrays["qpos"])
  if damage in ("nan", "inf", "huge") and arrays[field].dtype.kind != "f":
    field = ("qpos", "qvel", "ctrl", "friction", "start_side")[col % 5]
  r, a = row % n, arrays[field]
  if damage in ("nan", "inf", "huge"):
    a.reshape(n, -1)[r, col % a.reshape(n, -1).shape[1]] = {"nan": np.nan, "inf": np.inf, "huge": scale}[damage]
  elif damage == "float_ids":
    arrays["shape_id"] = arrays["shape_id"].astype(np.float32) + 0.5
  elif damage == "bool_ids":
    arrays["shape_id"] = arrays["shape_id"] > 3
  elif damage == "rank0":
    arrays[field] = np.array(1.0)
  elif damage == "rank3":
    arrays[field] = a.reshape(n, 1, -1)
  elif damage == "grid_ids":
    arrays["shape_id"][r] = GRID_ONLY[col % len(GRID_ONLY)]
  elif damage == "quat":
    arrays["qpos"][r, 19:23] *= 1.5
  elif damage == "far_object":
    arrays["qpos"][r, 16 + col % 3] += 0.5
  elif damage == "joint":
    arrays["qpos"][r, col % 16] = 3.0
  elif damage == "ctrl":
    arrays["ctrl"][r, col % 13] = -4.0
  elif damage == "speed":
    arrays["qvel"][r, col % 22] = scale
  elif damage == "friction":
    arrays["friction"][r] = -scale
  elif damage == "contacts":
    arrays["contacts"][r, col % 12] = 7
  elif damage == "object_dtype":
    arrays[field] = a.astype(np.complex64)
  elif damage == "rows":
    arrays[field] = a[: n - 1]
  path = tmp_path / "damaged.npz"
  _write(path, arrays)
  before = path.read_bytes()
  with pytest.raises(BankError) as info:
    validate_bank(load_bank(path), scene_model(), "train", where=str(path))
  assert "\n" not in str(info.value)
  assert path.read_bytes() == before


@pytest.mark.parametrize("damage, message", [
  (lambda a: a["qpos"].__setitem__((0, 3), np.nan), "non-finite"),
  (lambda a: a["qvel"].__setitem__((1, 0), 1e30), "speeds above 200"),
  (lambda a: a.__setitem__("shape_id", a["shape_id"].astype(np.float64)), "shape_id is a 1-D float64 array"),
  (lambda a: a.__setitem__("shape_id", a["shape_id"] > 0), "shape_id is a 1-D bool array"),
  (lambda a: a.__setitem__("qpos", a["qpos"][:, :, None]), "qpos is a 3-D"),
  (lambda a: a["shape_id"].__setitem__(0, GRID_ONLY[0]), "outside the train set"),
  (lambda a: a["qpos"].__setitem__((0, slice(19, 23)), 2.0), "not a unit quaternion"),
  (lambda a: a["qpos"].__setitem__((0, 18), 1.0), "more than 10 cm from the hand"),
  (lambda a: a["qpos"].__setitem__((2, 1), -2.0), "joint FFJ3 outside its range"),
])
def test_a_damaged_bank_stops_training_in_one_line(tmp_path, capsys, bank_report, damage, message):
  arrays = _raw(bank_report.bank)
  damage(arrays)
  path = tmp_path / "bad.npz"
  _write(path, arrays)
  capsys.readouterr()
  assert main(["train", "--task", "primitive_a", "--device", "cpu", "--num-envs", "4", "--bank", str(path),
               "--log-dir", str(tmp_path / "run")]) == 2
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], lines
  assert not (tmp_path / "run").exists()


def test_crossing_starts_and_chained_states_stay_within_the_loose_checks(bank_report):
  """Start sides and stages of crossing starts, an object moved and turned by a primitive."""
  bank = bank_report.bank
  n = len(bank)
  qpos = np.array(bank.qpos)
  qpos[:, 16:19] += 0.03  # moved 3-5 cm by a primitive
  yaw = np.pi / 4
  qpos[:, 19:23] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
  moved = dataclasses.replace(bank, qpos=qpos, stage=np.full(n, 2, np.int8),
                              start_side=np.tile(np.float32([0, 0, 0, 1]), (n, 1)))
  validate_bank(moved, scene_model(), "train")
  with pytest.raises(ApricotError, match="grid set"):
    validate_bank(bank, scene_model(), "grid")
