"""The object shapes: superquadrics of docs/design.md §4, grouped into named shape sets."""

from __future__ import annotations

import dataclasses

import numpy as np

from apricot.errors import ApricotError

NEAR_ZERO_EPS = 0.1
"""The paper's "ε ≃ 0": the exponent used for box-like profiles."""

WIDTH = 0.11
HEIGHT = 0.10


@dataclasses.dataclass(frozen=True)
class Shape:
  depth: float
  eps2: float
  eps1: float = NEAR_ZERO_EPS
  width: float = WIDTH
  height: float = HEIGHT

  @property
  def half_extents(self) -> tuple[float, float, float]:
    return (self.depth / 2, self.width / 2, self.height / 2)

  @property
  def name(self) -> str:
    return f"d{self.depth * 1000:.1f}_e{self.eps2:g}"

  @property
  def params(self) -> np.ndarray:
    """(a1, a2, a3, eps1, eps2): the superquadric parameters of the privileged observation."""
    return np.array([*self.half_extents, self.eps1, self.eps2], dtype=np.float32)


def _grid(depths, eps2s) -> tuple[Shape, ...]:
  return tuple(Shape(depth=d, eps2=e) for d in depths for e in eps2s)


SHAPE_SETS: dict[str, tuple[Shape, ...]] = {
  "train": _grid((0.02, 0.0275, 0.035), (NEAR_ZERO_EPS, 0.5, 1.0)),
  "grid": _grid((0.020, 0.023, 0.026, 0.029, 0.032, 0.035), (NEAR_ZERO_EPS, 0.25, 0.5, 0.75, 1.0)),
}

ALL_SHAPES: tuple[Shape, ...] = tuple(dict.fromkeys(s for shapes in SHAPE_SETS.values() for s in shapes))
"""Every shape compiled into the model, training shapes first; a shape id indexes this."""


def shape_ids(set_name: str) -> np.ndarray:
  """Indices into ALL_SHAPES of a named shape set."""
  if set_name not in SHAPE_SETS:
    raise ApricotError(f"unknown shape set {set_name!r}; valid: {', '.join(SHAPE_SETS)}")
  return np.array([ALL_SHAPES.index(s) for s in SHAPE_SETS[set_name]], dtype=np.int32)


def shape_params(ids) -> np.ndarray:
  """(n, 5) superquadric parameters for shape ids."""
  ids = np.asarray(ids)
  bad = ids[(ids < 0) | (ids >= len(ALL_SHAPES))]
  if bad.size:
    raise ApricotError(f"unknown shape id {int(bad[0])}; valid ids are 0..{len(ALL_SHAPES) - 1}")
  table = np.stack([s.params for s in ALL_SHAPES])
  return table[ids]
