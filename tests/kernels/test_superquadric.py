"""The superquadric signed distance (Warp, float32) against an independent NumPy float64
reference.

The reference shares nothing with the kernel's method (damped Newton in Barr's angles):
it samples the surface through the radial projection of the bounding box's six faces,
s = a u / F(a u)^(e1/2) with F = inside_outside, a chart that covers faces and rounded
edges at comparable density (Barr's angles put nearly all samples on the edges when
e = 0.1). The 4 best local minima of the sampled distance, and p's own coordinates in
each chart, start a shrinking 7x7 pattern search in their chart; the best result is the
distance, the sign comes from inside_outside.

Random inputs are fresh every run: the seed is drawn per run (override with
APRICOT_TEST_SEED) and printed in every assertion message.
"""

from __future__ import annotations

import itertools
import os
import zlib

import numpy as np
import pytest
import warp as wp

from apricot.kernels.superquadric import (
  inside_outside,
  signed_distance,
  signed_distance_grad,
  sq_signed_distance,
  sq_signed_distance_grad,
  surface_points,
)

SEED = int(os.environ.get("APRICOT_TEST_SEED") or np.random.SeedSequence().entropy % (2**31))

E1 = 0.1
EPS2_GRID = (0.1, 0.25, 0.5, 0.75, 1.0)
DEPTHS = (0.020, 0.023, 0.026, 0.029, 0.032, 0.035)
GRID = [((d / 2, 0.055, 0.05), E1, e2) for d in DEPTHS for e2 in EPS2_GRID]
GRID_IDS = [f"d{d * 1000:.0f}-e2_{e2:g}" for d in DEPTHS for e2 in EPS2_GRID]
OFF_GRID = [((0.015, 0.055, 0.05), e1, e2)
            for e1, e2 in ((0.5, 0.3), (1.0, 1.0), (1.0, 2.0), (2.0, 0.1), (2.0, 2.0), (0.05, 1.5))]
OFF_GRID_IDS = [f"e1_{e1:g}-e2_{e2:g}" for _, e1, e2 in OFF_GRID]

TOL = 1e-3
"""The requirement: within 1 mm of the true distance up to 3 cm from the surface."""
TIGHT = 2e-5
"""Regression bound on the grid: ~4000x the float32-level error measured there (~5e-9 m)."""
TIGHT_OFF_GRID = 1e-4
"""Regression bound off the grid: e near 2 puts vertices at parameter infinity (~2e-5 m)."""


def _msg(*extra) -> str:
  return " ".join([f"[seed={SEED}; rerun with APRICOT_TEST_SEED={SEED}]", *map(str, extra)])


def _rng(name: str) -> np.random.Generator:
  return np.random.default_rng([SEED, zlib.crc32(name.encode())])


# ----------------------------------------------------------------------------- reference

# chart f = 0..5: the box face u[axis] = sign (axis f % 3, sign + for f < 3) with (v, w)
# along the two other axes; any real (v, w) is a valid surface point (the whole half).
_CHART = np.zeros((6, 3, 3))
for _f in range(6):
  _ax = _f % 3
  _CHART[_f, 0, _ax] = 1.0 if _f < 3 else -1.0
  _CHART[_f, 1, (_ax + 1) % 3] = 1.0
  _CHART[_f, 2, (_ax + 2) % 3] = 1.0


def _chart_points(face, v, w, a, e1, e2) -> np.ndarray:
  """Surface points radially above the box-face points of charts `face` at (v, w)."""
  t = _CHART[face]
  x = (t[..., 0, :] + v[..., None] * t[..., 1, :] + w[..., None] * t[..., 2, :]) * a
  f = inside_outside(x.reshape(-1, 3), a, e1, e2).reshape(x.shape[:-1])
  return x * (f ** (-0.5 * e1))[..., None]


def reference_distance(points, half_extents, e1, e2, n=41, k_minima=4, m=7, levels=40) -> np.ndarray:
  """True signed distance, float64: dense chart sampling, then a pattern search from the
  k_minima best local minima of the samples and from p's coordinates in each chart."""
  p = np.asarray(points, np.float64).reshape(-1, 3)
  a = np.asarray(half_extents, np.float64)
  npt = len(p)
  g = np.linspace(-1.0, 1.0, n)
  gv, gw = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
  faces = np.repeat(np.arange(6), n * n)
  sv, sw = np.tile(gv, 6), np.tile(gw, 6)
  samples = _chart_points(faces, sv, sw, a, e1, e2)
  d2 = (p * p).sum(1)[:, None] + (samples * samples).sum(1)[None] - 2.0 * p @ samples.T
  d2 = d2.reshape(npt, 6, n, n)
  padded = np.pad(d2, ((0, 0), (0, 0), (1, 1), (1, 1)), constant_values=np.inf)
  is_min = np.ones(d2.shape, bool)
  for di, dj in itertools.product((-1, 0, 1), repeat=2):
    if di or dj:
      is_min &= d2 <= padded[:, :, 1 + di:1 + di + n, 1 + dj:1 + dj + n]
  cand = np.where(is_min, d2, np.inf).reshape(npt, -1)
  pick = np.argpartition(cand, k_minima - 1, axis=1)[:, :k_minima]
  # more starts: p's own coordinates in each chart, the foot on a flat face (a foot within
  # a few samples of an edge can share the edge's discrete basin)
  pf = np.broadcast_to(np.arange(6), (npt, 6))
  pv = (p[:, None, :] * _CHART[None, :, 1, :]).sum(-1) / (a * _CHART[:, 1, :]).sum(-1)
  pw = (p[:, None, :] * _CHART[None, :, 2, :]).sum(-1) / (a * _CHART[:, 2, :]).sum(-1)
  ps = _chart_points(pf, pv, pw, a, e1, e2)
  face = np.concatenate([faces[pick], pf], 1)
  cv = np.concatenate([sv[pick], pv], 1)
  cw = np.concatenate([sw[pick], pw], 1)
  cd2 = np.concatenate([np.take_along_axis(cand, pick, 1), ((ps - p[:, None, :]) ** 2).sum(-1)], 1)
  cd = np.sqrt(np.maximum(cd2, 0.0))  # the expanded d2 above can round below 0
  # refine only starts that can still win: a sample is within ~2 spacings of the minimum
  # of its basin (the radial chart stretches lengths by less than 2)
  live = cd <= cd.min(1, keepdims=True) + 4.0 * (g[1] - g[0]) * a.max()
  rows_p, cols = np.nonzero(live)
  face, cv, cw = face[rows_p, cols], cv[rows_p, cols], cw[rows_p, cols]
  pp = p[rows_p]
  h = np.full(len(pp), 2.0 * (g[1] - g[0]))
  off = np.linspace(-1.0, 1.0, m)
  ov, ow = (x.ravel() for x in np.meshgrid(off, off, indexing="ij"))
  rows = np.arange(len(pp))
  best = np.full(len(pp), np.inf)
  for _ in range(levels):
    vv = cv[:, None] + h[:, None] * ov[None]
    ww = cw[:, None] + h[:, None] * ow[None]
    s = _chart_points(face[:, None], vv, ww, a, e1, e2)
    dd = ((pp[:, None, :] - s) ** 2).sum(-1)
    k = dd.argmin(1)
    cv, cw, best = vv[rows, k], ww[rows, k], dd[rows, k]
    on_rim = (k // m == 0) | (k // m == m - 1) | (k % m == 0) | (k % m == m - 1)
    h = np.where(on_rim, h, 0.5 * h)  # keep the window while the minimum moves
  dist2 = np.full(npt, np.inf)
  np.minimum.at(dist2, rows_p, best)
  dist = np.sqrt(dist2)
  assert np.all(np.isfinite(dist)), "reference failed"
  return np.where(inside_outside(p, a, e1, e2) < 1.0, -dist, dist)


def _f32(p) -> np.ndarray:
  """The points as the kernel sees them (float32), back in float64 for the reference."""
  return np.asarray(p, np.float32).astype(np.float64)


def _radial_surface(u, a, e1, e2) -> np.ndarray:
  """The surface points on the rays from the centre through u (F is homogeneous)."""
  return u * (inside_outside(u, a, e1, e2) ** (-0.5 * e1))[:, None]


def _near_surface_points(rng, a, e1, e2) -> np.ndarray:
  """Uniform in the box grown by 3 cm, inside points at random depths, and clouds around
  the faces, edges and corners of the bounding box."""
  a = np.asarray(a)
  box = rng.uniform(-1.0, 1.0, (150, 3)) * (a + 0.03)
  inner = _radial_surface(rng.uniform(-1.0, 1.0, (40, 3)) * a, a, e1, e2) * rng.uniform(0.0, 1.0, (40, 1))
  anchor = rng.choice([-1.0, -0.9, 0.0, 0.9, 1.0], (110, 3)) * a
  cloud = anchor + rng.normal(scale=0.006, size=anchor.shape)
  return _f32(np.concatenate([box, inner, cloud]))


# ----------------------------------------------------------------------------- tests


def test_reference_sanity():
  """The reference (and the kernel) where the distance is known in closed form: a sphere
  (e1 = e2 = 1, equal axes), and a box-like shape's axes and face centres."""
  rng = _rng("sanity")
  p = _f32(rng.uniform(-0.06, 0.06, (300, 3)))
  exact = np.linalg.norm(p, axis=1) - 0.03
  np.testing.assert_allclose(reference_distance(p, (0.03,) * 3, 1.0, 1.0), exact, atol=1e-12, err_msg=_msg())
  np.testing.assert_allclose(signed_distance(p, (0.03,) * 3, 1.0, 1.0), exact, atol=1e-7, err_msg=_msg())
  a = (0.01, 0.055, 0.05)
  p = np.array([[0.03, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.07, 0.0], [0.0, 0.0, -0.06], [0.004, 0.0, 0.0]])
  want = np.array([0.02, -0.01, 0.015, 0.01, -0.006])
  np.testing.assert_allclose(reference_distance(p, a, 0.1, 0.1), want, atol=1e-12)
  np.testing.assert_allclose(signed_distance(p, a, 0.1, 0.1), want, atol=1e-7)


@pytest.mark.parametrize("shape", GRID + OFF_GRID, ids=GRID_IDS + OFF_GRID_IDS)
def test_accuracy_within_3cm(shape):
  a, e1, e2 = shape
  p = _near_surface_points(_rng(f"acc{a}{e1}{e2}"), a, e1, e2)
  ref = reference_distance(p, a, e1, e2)
  keep = np.abs(ref) <= 0.03
  p, ref = p[keep], ref[keep]
  assert len(p) > 100 and np.sum(ref < 0) > 20, _msg("too few sample points", len(p), np.sum(ref < 0))
  d = signed_distance(p, a, e1, e2)
  assert d.shape == (len(p),) and np.all(np.isfinite(d)), _msg("non-finite distances")
  err = np.abs(d - ref)
  i = int(err.argmax())
  where = (f"shape a={a} e1={e1} e2={e2}: worst |err| {err[i]:.3g} m at p={p[i].tolist()} "
           f"(ref {ref[i]:.9f}, got {d[i]:.9f})")
  print(where)
  assert err[i] < TOL, _msg(where)
  assert err[i] < (TIGHT if shape in GRID else TIGHT_OFF_GRID), _msg("regression:", where)
  clear = np.abs(ref) > 1e-6
  bad = np.flatnonzero(clear & (np.sign(d) != np.sign(ref)))
  assert bad.size == 0, _msg("wrong sign at", p[bad[:5]].tolist(), ref[bad[:5]], d[bad[:5]])


@pytest.mark.parametrize("shape", GRID + OFF_GRID[:3], ids=GRID_IDS + OFF_GRID_IDS[:3])
def test_points_on_surface(shape):
  a, e1, e2 = shape
  rng = _rng(f"surf{a}{e1}{e2}")
  eta = rng.uniform(-np.pi / 2, np.pi / 2, 300)
  omega = rng.uniform(-np.pi, np.pi, 300)

  def spow(c, e):
    return np.sign(c) * np.abs(c) ** e

  barr = np.stack([a[0] * spow(np.cos(eta), e1) * spow(np.cos(omega), e2),
                   a[1] * spow(np.cos(eta), e1) * spow(np.sin(omega), e2),
                   a[2] * spow(np.sin(eta), e1)], axis=1)
  p = np.concatenate([barr, surface_points(a, e1, e2, 16, 32)])
  d = signed_distance(p, a, e1, e2)
  i = int(np.abs(d).argmax())
  assert np.abs(d[i]) < 1e-4, _msg(f"surface point {p[i].tolist()} got {d[i]}")
  g = signed_distance_grad(p, a, e1, e2)
  assert np.all(np.abs(np.linalg.norm(g, axis=1) - 1.0) < 1e-5), _msg("gradient not unit on the surface")


@pytest.mark.parametrize("shape", GRID, ids=GRID_IDS)
def test_inside_is_negative(shape):
  """Uniform inside points, and points just under the surface (F down to ~0.998)."""
  a, e1, e2 = shape
  rng = _rng(f"in{a}{e1}{e2}")
  p = _f32(rng.uniform(-1.0, 1.0, (3000, 3)) * np.asarray(a))
  p = p[inside_outside(p, a, e1, e2) < 0.99]
  shallow = _radial_surface(rng.uniform(-1.0, 1.0, (1000, 3)), a, e1, e2)
  shallow = _f32(shallow * (1.0 - 10.0 ** rng.uniform(-4.0, -2.0, (1000, 1))))
  p = np.concatenate([p, shallow[inside_outside(shallow, a, e1, e2) < 0.998]])
  assert len(p) > 2000, _msg(len(p))
  d = signed_distance(p, a, e1, e2)
  bad = np.flatnonzero(~(d < 0.0))
  assert bad.size == 0, _msg("inside points with d >= 0:", p[bad[:5]].tolist(), d[bad[:5]])


def test_centre_edges_corners_box_like():
  """e1 = e2 = 0.1: the centre, face centres, box edges and corners, and the rounded
  edges and corners of the surface itself (radially projected), slightly in and out."""
  for depth in DEPTHS:
    a = np.array([depth / 2, 0.055, 0.05])
    e = 0.1
    box = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=3))) * a
    rim = _radial_surface(box[np.any(box != 0, axis=1)], a, e, e)  # on the surface
    p = _f32(np.concatenate([box, rim, 0.98 * rim, 1.02 * rim, 1.3 * box]))
    ref = reference_distance(p, a, e, e)
    d = signed_distance(p, a, e, e)
    g = signed_distance_grad(p, a, e, e)
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(g)), _msg(f"non-finite at depth {depth}")
    assert np.all(np.abs(np.linalg.norm(g, axis=1) - 1.0) < 1e-5), _msg("gradient not unit")
    err = np.abs(d - ref)
    i = int(err.argmax())
    assert err[i] < TIGHT, _msg(f"depth {depth}: |err| {err[i]:.3g} at {p[i].tolist()} ref {ref[i]} got {d[i]}")
    # the centre: nearest point is the centre of the thin face, straight along x
    assert abs(d[13] + a[0]) < 1e-6, _msg(f"centre distance {d[13]} != {-a[0]}")
    np.testing.assert_allclose(np.abs(g[13]), [1.0, 0.0, 0.0], atol=1e-6, err_msg=_msg("centre gradient"))


@pytest.mark.parametrize("radius", [1.0, 10.0])
def test_far_points(radius):
  rng = _rng(f"far{radius}")
  worst = 0.0
  for a, e1, e2 in GRID[::4] + OFF_GRID:
    u = rng.normal(size=(40, 3))
    p = _f32(radius * u / np.linalg.norm(u, axis=1, keepdims=True))
    ref = reference_distance(p, a, e1, e2)
    d = signed_distance(p, a, e1, e2)
    rel = np.abs(d / ref - 1.0)
    i = int(rel.argmax())
    worst = max(worst, rel[i])
    assert rel[i] < 1e-3, _msg(f"a={a} e=({e1}, {e2}) p={p[i].tolist()} ref {ref[i]} got {d[i]}")
    assert np.all(np.isfinite(signed_distance_grad(p, a, e1, e2))), _msg("far gradient not finite")
  print(f"far points at {radius} m: worst relative error {worst:.3g}")


@pytest.mark.parametrize("k", [0, 2, 4, 25, 29, 31], ids=lambda k: (GRID_IDS + OFF_GRID_IDS)[k])
def test_gradient_matches_finite_differences(k):
  """Outside (the distance to a convex body is C1 there, edges included) and inside just
  under the middle of a face (away from the medial axis)."""
  a, e1, e2 = (GRID + OFF_GRID)[k]
  a = np.asarray(a)
  rng = _rng(f"grad{a}{e1}{e2}")
  u = rng.normal(size=(150, 3))
  out = _f32(u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0.5, 1.0, (150, 1)) * (a + 0.03) * 1.6)
  ref_out = reference_distance(out, a, e1, e2)
  out = out[(ref_out > 1e-3) & (ref_out < 0.03)][:30]
  # x and top faces; the y ends only where they are flat (box-like cross-sections)
  axis = rng.choice([0, 1, 2] if e2 <= 0.25 else [0, 2], 12)
  inside = rng.uniform(-0.3, 0.3, (12, 3)) * a
  inside[np.arange(12), axis] = np.sign(rng.uniform(-1, 1, 12)) * (a[axis] - rng.uniform(0.001, 0.003, 12))
  p = _f32(np.concatenate([out, inside]))
  assert len(out) >= 20, _msg(len(out))

  g = signed_distance_grad(p, a, e1, e2).astype(np.float64)
  assert np.all(np.abs(np.linalg.norm(g, axis=1) - 1.0) < 1e-5), _msg("gradient not unit")
  h = 1e-5
  steps = np.concatenate([np.eye(3), -np.eye(3)]) * h
  ref = reference_distance((p[:, None, :] + steps[None]).reshape(-1, 3), a, e1, e2).reshape(len(p), 6)
  fd = (ref[:, :3] - ref[:, 3:]) / (2 * h)
  err = np.linalg.norm(g - fd, axis=1)
  i = int(err.argmax())
  assert err[i] < 1e-3, _msg(f"p={p[i].tolist()} grad {g[i]} finite-difference {fd[i]}")
  # the kernel's own distance agrees with its gradient too (float32: larger step)
  hk = 5e-5
  dk = signed_distance((p[:, None, :] + np.concatenate([np.eye(3), -np.eye(3)])[None] * hk).reshape(-1, 3), a, e1, e2)
  dk = dk.reshape(len(p), 6).astype(np.float64)
  fdk = (dk[:, :3] - dk[:, 3:]) / (2 * hk)
  errk = np.linalg.norm(g - fdk, axis=1)
  j = int(errk.argmax())
  assert errk[j] < 1e-3, _msg(f"p={p[j].tolist()} grad {g[j]} kernel finite-difference {fdk[j]}")


@wp.kernel
def _user_kernel(points: wp.array(dtype=wp.vec3), params: wp.array(dtype=wp.vec4), d: wp.array(dtype=float),
                 g: wp.array(dtype=wp.vec3)):
  """How another kernel uses the functions: per-thread shape parameters."""
  i = wp.tid()
  s = params[i]
  a = wp.vec3(s[0], s[1], s[2])
  d[i] = sq_signed_distance(points[i], a, 0.1, s[3])
  g[i] = sq_signed_distance_grad(points[i], a, 0.1, s[3])


def test_funcs_in_another_kernel():
  rng = _rng("user")
  shapes = [GRID[j] for j in rng.integers(0, len(GRID), 64)]
  p = _f32(rng.uniform(-0.06, 0.06, (64, 3)))
  params = np.array([[*a, e2] for a, _, e2 in shapes], np.float32)
  d = wp.zeros(64, dtype=float, device="cpu")
  g = wp.zeros(64, dtype=wp.vec3, device="cpu")
  inputs = [wp.array(p, dtype=wp.vec3, device="cpu"), wp.array(params, dtype=wp.vec4, device="cpu")]
  wp.launch(_user_kernel, dim=64, inputs=inputs, outputs=[d, g], device="cpu")
  want_d = np.array([signed_distance(p[i:i + 1], a, e1, e2)[0] for i, (a, e1, e2) in enumerate(shapes)])
  want_g = np.concatenate([signed_distance_grad(p[i:i + 1], a, e1, e2) for i, (a, e1, e2) in enumerate(shapes)])
  np.testing.assert_allclose(d.numpy(), want_d, atol=1e-7, err_msg=_msg())
  np.testing.assert_allclose(g.numpy(), want_g, atol=1e-6, err_msg=_msg())


def test_empty_input():
  for pts in (np.zeros((0, 3)), []):
    d = signed_distance(pts, (0.01, 0.055, 0.05), 0.1, 0.5)
    g = signed_distance_grad(pts, (0.01, 0.055, 0.05), 0.1, 0.5)
    assert d.shape == (0,) and g.shape == (0, 3)


def test_output_shapes_and_eps_bounds_accepted():
  p = np.array([[0.02, 0.0, 0.0], [0.0, 0.0, 0.0]])
  for e1, e2 in ((2.0, 2.0), (1e-3, 1e-3), (2.0, 0.1)):
    d = signed_distance(p, (0.01, 0.055, 0.05), e1, e2)
    g = signed_distance_grad(p, (0.01, 0.055, 0.05), e1, e2)
    assert d.shape == (2,) and g.shape == (2, 3) and np.all(np.isfinite(d)) and np.all(np.isfinite(g))
    assert d[0] > 0 > d[1]


GOOD = dict(points=np.zeros((2, 3)), half_extents=(0.01, 0.055, 0.05), eps1=0.1, eps2=0.5)
BAD = [
  ("points", np.zeros(3), r"points must have shape \(N, 3\)"),
  ("points", np.zeros((4, 2)), r"points must have shape \(N, 3\)"),
  ("points", np.zeros((4, 3, 1)), r"points must have shape \(N, 3\)"),
  ("points", np.array([[0.0, np.nan, 0.0]]), "points must be finite"),
  ("points", np.array([[0.0, 0.0, np.inf]]), "points must be finite"),
  ("points", np.array([[1e39, 0.0, 0.0]]), "points must be finite"),
  ("points", [["a", "b", "c"]], "points must be"),
  ("half_extents", (0.01, 0.055), "half_extents must be 3 values"),
  ("half_extents", (0.01, 0.055, 0.05, 0.1), "half_extents must be 3 values"),
  ("half_extents", np.ones((1, 3)), "half_extents must be 3 values"),
  ("half_extents", (0.01, 0.0, 0.05), "half_extents must be finite and positive"),
  ("half_extents", (0.01, -0.055, 0.05), "half_extents must be finite and positive"),
  ("half_extents", (0.01, np.nan, 0.05), "half_extents must be finite and positive"),
  ("half_extents", (0.01, np.inf, 0.05), "half_extents must be finite and positive"),
  ("eps1", 0.0, r"eps1 must be in \(0, 2\], got 0"),
  ("eps1", -0.1, r"eps1 must be in \(0, 2\]"),
  ("eps1", 2.5, r"eps1 must be in \(0, 2\]"),
  ("eps1", np.nan, r"eps1 must be in \(0, 2\]"),
  ("eps1", np.inf, r"eps1 must be in \(0, 2\]"),
  ("eps1", "x", "eps1 must be a number"),
  ("eps2", 0, r"eps2 must be in \(0, 2\], got 0"),
  ("eps2", 2.0001, r"eps2 must be in \(0, 2\]"),
  ("eps2", [0.1, 0.2], "eps2 must be a number"),
  ("eps2", None, "eps2 must be a number"),
  ("eps2", "0.5", "eps2 must be a number"),
]


@pytest.mark.parametrize("fn", [signed_distance, signed_distance_grad], ids=["distance", "grad"])
@pytest.mark.parametrize("name,value,match", BAD, ids=[f"{n}-{i}" for i, (n, _, _) in enumerate(BAD)])
def test_bad_inputs(fn, name, value, match):
  args = dict(GOOD, **{name: value})
  with pytest.raises(ValueError, match=match):
    fn(args["points"], args["half_extents"], args["eps1"], args["eps2"], device="cpu")
