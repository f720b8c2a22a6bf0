"""The superquadric object: Barr's inside-outside function, surface sampling for the
collision mesh, and (below) the signed distance used by the reward.

Object frame: x = depth (thin), y = width (long), z = height (up); half-extents a.
    F(x, y, z) = (|x/a1|^(2/e2) + |y/a2|^(2/e2))^(e2/e1) + |z/a3|^(2/e1),  surface F = 1.

Signed distance (Warp funcs sq_signed_distance, sq_signed_distance_grad; launchers over warp
arrays signed_distance_wp, signed_distance_grad_wp; NumPy wrappers signed_distance,
signed_distance_grad). Method: nearest surface point by damped Newton.
  * q = |p|: the shape is symmetric in its three planes, so the nearest point lies in q's
    octant; sd = -|q - s*| inside (ln F(q) < 0), +|q - s*| outside.
  * s* minimises |q - s(t, w)|^2 over Barr's angles in log-tan form, eta = atan(e^t),
    omega = atan(e^w) (sp = softplus):
        ln(s_x/a1) = -e1/2 sp(2t) - e2/2 sp(2w),   ln(s_y/a2) = -e1/2 sp(2t) - e2/2 sp(-2w),
        ln(s_z/a3) = -e1/2 sp(-2t).
    Why this chart: with e = 0.1 the plain angles squeeze a whole face into ~1e-3 rad
    (|cos|^0.1), so Newton in them cannot work on the faces. In (t, w) a face is in log
    coordinates (s_z ~ a3 e^(e1 t)) and an edge is an angle: position and normal change at
    bounded rates everywhere, and everything stays in log space, so exponents of 20 never
    overflow or underflow in float32. The radial estimate |p|(1 - F^(-e1/2)) is exact only
    along the axes and is off by millimetres to centimetres beside flat faces and edges; it
    is not used.
  * Newton step with the exact 2x2 Hessian, its spectrum shifted where it is not positive
    definite (smallest eigenvalue -> |lambda_min|, which keeps the curvature scale that
    Gauss-Newton loses far from the surface), capped to one unit of log-position change
    (trust region: the chart is exponential), then cut by 4 up to three times until
    |q - s| does not grow by more than float32 rounding. Every iterate is on the surface,
    so |q - s| is always an upper bound of the true distance.
  * Starts: q projected onto each of the bounding box's three face planes (clamped to the
    box), the box corner, and the point whose normal is along q (exact for far q). The
    last two matter when e is near 2: vertices sit at parameter infinity, where the
    gradient vanishes, so a start there cannot leave. Outside, the distance has one
    critical point in the octant (projection onto a convex set), so every start converges
    to it; inside, the
    face starts fall into the basins of the faces' local minima (checked against the
    reference over the grid) and the smallest wins. The winner gets _POLISH_ITERS more
    steps: candidates tie within float32 noise of |q - s|, their points need not, and the
    gradient needs the point.
  * Fixed work: (5 x _NEWTON_ITERS + _POLISH_ITERS) steps x at most _BACKTRACKS trial
    points; no loop bound depends on data. Against a float64 reference (dense sampling +
    pattern search, tests/kernels/test_superquadric.py): worst error ~6e-9 m over the shape grid
    (e1 = 0.1) within 3 cm of the surface, i.e. float32 rounding; ~1e-7 relative at 1 m;
    ~2e-5 m for e near 2 (vertices sit at parameter infinity, convergence is linear).
  * The gradient is normalize(±(q - s*) + _GRAD_BLEND n(s*)), n the closed-form normal at
    s*, with the signs of p: (q - s*)/d is exact for any convex shape (sharp ones too) and
    the normal takes over on the surface, where (q - s*)/d is undefined. Unit and finite
    everywhere; at the centre and on the medial axis it belongs to one nearest point.
"""

from __future__ import annotations

import numpy as np
import warp as wp


def _signed_power(c: np.ndarray, e: float) -> np.ndarray:
  return np.sign(c) * np.abs(c) ** e


def surface_points(half_extents, eps1: float, eps2: float, n_eta: int = 12, n_omega: int = 24) -> np.ndarray:
  """Points on the surface from Barr's parametrisation, as (n, 3) float64.

  With small exponents the parametrisation crowds points onto edges and corners, which
  is what a convex hull of a box-like shape needs; the poles are single points.
  """
  a1, a2, a3 = (float(v) for v in half_extents)
  eta = np.linspace(-np.pi / 2, np.pi / 2, n_eta)[1:-1]
  omega = np.linspace(-np.pi, np.pi, n_omega, endpoint=False)
  ce, se = _signed_power(np.cos(eta), eps1), _signed_power(np.sin(eta), eps1)
  co, so = _signed_power(np.cos(omega), eps2), _signed_power(np.sin(omega), eps2)
  x = a1 * np.outer(ce, co)
  y = a2 * np.outer(ce, so)
  z = a3 * np.outer(se, np.ones_like(omega))
  ring = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
  poles = np.array([[0.0, 0.0, a3], [0.0, 0.0, -a3]])
  return np.concatenate([ring, poles])


def inside_outside(points, half_extents, eps1: float, eps2: float) -> np.ndarray:
  """Barr's F for (n, 3) points (float64); < 1 inside, 1 on the surface, > 1 outside."""
  p = np.abs(np.asarray(points, dtype=np.float64)) / np.asarray(half_extents, dtype=np.float64)
  g = p[:, 0] ** (2.0 / eps2) + p[:, 1] ** (2.0 / eps2)
  return g ** (eps2 / eps1) + p[:, 2] ** (2.0 / eps1)


# ----------------------------------------------------------------------------- signed distance
# (method: see the module docstring)

wp.set_module_options({"enable_backward": False})

_NEWTON_ITERS = wp.constant(14)
_POLISH_ITERS = wp.constant(2)
_BACKTRACKS = wp.constant(4)
_LOG_SPAN = wp.constant(40.0)
"""|e t| and |e w| are clamped to this: a coordinate that small (a * e^-40) is the plane."""
_TINY = wp.constant(1.0e-30)
_K_MIN = wp.constant(1.0e-3)
"""Floor of the normal exponent 2 - e in the support start (e = 2, a polyhedron: a vertex)."""
_ULPS = wp.constant(2.4e-7)
"""Two float32 ulps: a trial point is accepted unless |q - s| grows by more than its rounding
noise, _ULPS * (max q + max a), so the last steps still polish the point (the gradient
needs it; the distance does not)."""
_GRAD_BLEND = wp.constant(1.0e-4)
"""[m] The gradient is normalize(sign (q - s) + _GRAD_BLEND n(s)): the normal at the surface."""
_H_FLOOR = wp.constant(1.0e-20)
"""Absolute floor [m^2] added to the Hessian's diagonal, far below its entries."""


@wp.func
def _softplus(x: float) -> float:
  return wp.max(x, 0.0) + wp.log(1.0 + wp.exp(-wp.abs(x)))


@wp.func
def _sigmoid(x: float) -> float:
  if x >= 0.0:
    return 1.0 / (1.0 + wp.exp(-x))
  ex = wp.exp(x)
  return ex / (1.0 + ex)


@wp.func
def _logaddexp(x: float, y: float) -> float:
  return wp.max(x, y) + wp.log(1.0 + wp.exp(-wp.abs(x - y)))


@wp.func
def _sq_log_f(q: wp.vec3, a: wp.vec3, e1: float, e2: float) -> float:
  """ln F(q) by log-sum-exp: < 0 inside, finite for any q (zero coordinates included)."""
  lx = wp.log(wp.max(wp.abs(q[0]) / a[0], _TINY)) * (2.0 / e2)
  ly = wp.log(wp.max(wp.abs(q[1]) / a[1], _TINY)) * (2.0 / e2)
  lz = wp.log(wp.max(wp.abs(q[2]) / a[2], _TINY)) * (2.0 / e1)
  return _logaddexp(_logaddexp(lx, ly) * (e2 / e1), lz)


@wp.func
def _sq_point(t: float, w: float, a: wp.vec3, e1: float, e2: float) -> wp.vec3:
  """Surface point of the positive octant at eta = atan(e^t), omega = atan(e^w)."""
  lxy = -0.5 * e1 * _softplus(2.0 * t)
  return wp.vec3(
    a[0] * wp.exp(lxy - 0.5 * e2 * _softplus(2.0 * w)),
    a[1] * wp.exp(lxy - 0.5 * e2 * _softplus(-2.0 * w)),
    a[2] * wp.exp(-0.5 * e1 * _softplus(-2.0 * t)),
  )


@wp.func
def _sq_normal(t: float, w: float, a: wp.vec3, e1: float, e2: float) -> wp.vec3:
  """Outward unit normal at (t, w): grad F ~ (cos^(2-e1) eta cos^(2-e2) omega / a1, ...),
  built from logs shifted by their maximum so no component overflows."""
  lxy = -0.5 * (2.0 - e1) * _softplus(2.0 * t)
  lx = lxy - 0.5 * (2.0 - e2) * _softplus(2.0 * w) - wp.log(a[0])
  ly = lxy - 0.5 * (2.0 - e2) * _softplus(-2.0 * w) - wp.log(a[1])
  lz = -0.5 * (2.0 - e1) * _softplus(-2.0 * t) - wp.log(a[2])
  m = wp.max(lx, wp.max(ly, lz))
  return wp.normalize(wp.vec3(wp.exp(lx - m), wp.exp(ly - m), wp.exp(lz - m)))


@wp.func
def _sq_params(l: wp.vec3, k1: float, k2: float, e1: float, e2: float) -> wp.vec2:
  """(t, w) from the logs l of a chart's three factors, known up to a common scale, with
  exponents k: k = e for positions (l = ln(s/a)), k = 2 - e for normals (l = ln(n a))."""
  w = wp.clamp((l[1] - l[0]) / k2, -_LOG_SPAN / e2, _LOG_SPAN / e2)
  lr = 0.5 * k2 * _logaddexp(l[0] * (2.0 / k2), l[1] * (2.0 / k2))
  t = wp.clamp((l[2] - lr) / k1, -_LOG_SPAN / e1, _LOG_SPAN / e1)
  return wp.vec2(t, w)


@wp.func
def _sq_radial_start(c: wp.vec3, a: wp.vec3, e1: float, e2: float) -> wp.vec2:
  """(t, w) of the surface point radially below c >= 0 (F is homogeneous)."""
  l = wp.vec3(
    wp.log(wp.max(c[0] / a[0], _TINY)), wp.log(wp.max(c[1] / a[1], _TINY)), wp.log(wp.max(c[2] / a[2], _TINY))
  )
  return _sq_params(l, e1, e2, e1, e2)


@wp.func
def _sq_support_start(q: wp.vec3, a: wp.vec3, e1: float, e2: float) -> wp.vec2:
  """(t, w) of the surface point whose normal is along q: the nearest point in the limit
  of far q; for e near 2 (k -> 0) it is a vertex, as it should be."""
  l = wp.vec3(
    wp.log(wp.max(q[0] * a[0], _TINY)), wp.log(wp.max(q[1] * a[1], _TINY)), wp.log(wp.max(q[2] * a[2], _TINY))
  )
  return _sq_params(l, wp.max(2.0 - e1, _K_MIN), wp.max(2.0 - e2, _K_MIN), e1, e2)


@wp.func
def _sq_newton(q: wp.vec3, a: wp.vec3, e1: float, e2: float, tw: wp.vec2, iters: int) -> wp.vec2:
  """(t, w) of a local nearest surface point to q (octant): damped Newton from tw."""
  t_max = _LOG_SPAN / e1
  w_max = _LOG_SPAN / e2
  t = tw[0]
  w = tw[1]
  noise = _ULPS * (wp.max(q) + wp.max(a))
  s = _sq_point(t, w, a, e1, e2)
  r = q - s
  f = wp.dot(r, r)
  for _it in range(iters):
    sa = _sigmoid(2.0 * t)
    sb = _sigmoid(-2.0 * t)
    sc = _sigmoid(2.0 * w)
    sd = _sigmoid(-2.0 * w)
    # d ln(s)/dt, d ln(s)/dw; the second derivatives are -2 e1 sa sb (all three) and
    # -2 e2 sc sd (x, y only).
    dt = wp.vec3(-e1 * sa, -e1 * sa, e1 * sb)
    dw = wp.vec3(-e2 * sc, e2 * sd, 0.0)
    jt = wp.cw_mul(s, dt)
    jw = wp.cw_mul(s, dw)
    gt = -wp.dot(r, jt)
    gw = -wp.dot(r, jw)
    m = wp.cw_mul(s, s - r)
    rs = wp.cw_mul(r, s)
    htt = wp.dot(m, wp.cw_mul(dt, dt)) + 2.0 * e1 * sa * sb * (rs[0] + rs[1] + rs[2])
    hww = wp.dot(m, wp.cw_mul(dw, dw)) + 2.0 * e2 * sc * sd * (rs[0] + rs[1])
    htw = wp.dot(m, wp.cw_mul(dt, dw))
    # Not convex everywhere (far points, or a log-coordinate far from its target): shift
    # the spectrum so the smallest eigenvalue becomes |lambda_min|, keeping the curvature
    # scale that plain Gauss-Newton (J^T J) loses far from the surface.
    mid = 0.5 * (htt + hww)
    rad = wp.sqrt(0.25 * (htt - hww) * (htt - hww) + htw * htw)
    mu = wp.max(0.0, -2.0 * (mid - rad)) + 1.0e-6 * wp.abs(mid + rad) + _H_FLOOR
    htt = htt + mu
    hww = hww + mu
    tr = htt + hww
    htt = htt / tr
    hww = hww / tr
    htw = htw / tr
    det = htt * hww - htw * htw
    st = -(hww * gt - htw * gw) / (det * tr)
    sw = -(htt * gw - htw * gt) / (det * tr)
    size = e1 * wp.abs(st) + e2 * wp.abs(sw)
    if size > 1.0:
      st = st / size
      sw = sw / size
    for _k in range(_BACKTRACKS):
      tc = wp.clamp(t + st, -t_max, t_max)
      wc = wp.clamp(w + sw, -w_max, w_max)
      s_c = _sq_point(tc, wc, a, e1, e2)
      r_c = q - s_c
      f_c = wp.dot(r_c, r_c)
      if f_c <= f + noise * (2.0 * wp.sqrt(f) + noise):
        t = tc
        w = wc
        s = s_c
        r = r_c
        f = f_c
        break
      st = 0.25 * st
      sw = 0.25 * sw
  return wp.vec2(t, w)


@wp.func
def _sq_nearest(q: wp.vec3, a: wp.vec3, e1: float, e2: float) -> wp.vec2:
  """(t, w) of the nearest surface point to q >= 0: the best of five starts, then polished
  (candidates tie within float32 noise of |q - s|^2, their points need not)."""
  best = _sq_newton(q, a, e1, e2, _sq_support_start(q, a, e1, e2), _NEWTON_ITERS)
  r = q - _sq_point(best[0], best[1], a, e1, e2)
  best_f = wp.dot(r, r)
  c = wp.vec3(wp.min(q[0], a[0]), wp.min(q[1], a[1]), wp.min(q[2], a[2]))
  for i in range(4):
    ci = a  # i = 3: the box corner
    if i < 3:
      ci = c
      ci[i] = a[i]  # q projected onto the box face plane i
    tw = _sq_newton(q, a, e1, e2, _sq_radial_start(ci, a, e1, e2), _NEWTON_ITERS)
    r = q - _sq_point(tw[0], tw[1], a, e1, e2)
    f = wp.dot(r, r)
    if f < best_f:
      best_f = f
      best = tw
  return _sq_newton(q, a, e1, e2, best, _POLISH_ITERS)


@wp.func
def sq_signed_distance(p: wp.vec3, a: wp.vec3, e1: float, e2: float) -> float:
  """Euclidean signed distance from p (object frame) to the superquadric (a, e1, e2):
  negative inside, zero on the surface (method: module docstring)."""
  q = wp.vec3(wp.abs(p[0]), wp.abs(p[1]), wp.abs(p[2]))
  tw = _sq_nearest(q, a, e1, e2)
  d = wp.length(q - _sq_point(tw[0], tw[1], a, e1, e2))
  if _sq_log_f(q, a, e1, e2) < 0.0:
    d = -d
  return d


@wp.func
def sq_signed_distance_grad(p: wp.vec3, a: wp.vec3, e1: float, e2: float) -> wp.vec3:
  """Gradient of sq_signed_distance: the outward unit direction at the nearest point."""
  q = wp.vec3(wp.abs(p[0]), wp.abs(p[1]), wp.abs(p[2]))
  tw = _sq_nearest(q, a, e1, e2)
  s = _sq_point(tw[0], tw[1], a, e1, e2)
  v = q - s
  if _sq_log_f(q, a, e1, e2) < 0.0:
    v = -v
  # (q - s)/d is exact for any convex shape, sharp ones included; on the surface it is
  # undefined and the normal at s takes over smoothly within _GRAD_BLEND of it.
  n = _sq_normal(tw[0], tw[1], a, e1, e2)
  g = v + _GRAD_BLEND * n
  len_g = wp.length(g)
  if len_g > 0.0:
    n = g / len_g
  return wp.vec3(
    wp.where(p[0] < 0.0, -n[0], n[0]),
    wp.where(p[1] < 0.0, -n[1], n[1]),
    wp.where(p[2] < 0.0, -n[2], n[2]),
  )


@wp.kernel
def _signed_distance(
  # Model:
  a: wp.vec3,
  e1: float,
  e2: float,
  # Data in:
  points: wp.array(dtype=wp.vec3),
  # Out:
  out: wp.array(dtype=float),
):
  tid = wp.tid()
  out[tid] = sq_signed_distance(points[tid], a, e1, e2)


def signed_distance_wp(
  *,
  # Model:
  a: wp.vec3,
  e1: float,
  e2: float,
  # Data in:
  points: wp.array,
  # Out:
  out: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Signed distances of object-frame points to one superquadric, on warp arrays (no copies,
  capturable); signed_distance is the checked NumPy front end. One thread per point."""
  wp.launch(_signed_distance, dim=points.shape[0], inputs=[a, e1, e2, points], outputs=[out], device=device)


@wp.kernel
def _signed_distance_grad(
  # Model:
  a: wp.vec3,
  e1: float,
  e2: float,
  # Data in:
  points: wp.array(dtype=wp.vec3),
  # Out:
  out: wp.array(dtype=wp.vec3),
):
  tid = wp.tid()
  out[tid] = sq_signed_distance_grad(points[tid], a, e1, e2)


def signed_distance_grad_wp(
  *,
  # Model:
  a: wp.vec3,
  e1: float,
  e2: float,
  # Data in:
  points: wp.array,
  # Out:
  out: wp.array,
  # Device (None: the current one):
  device: wp.DeviceLike = None,
):
  """Gradients of the signed distance (outward unit normals at the nearest points) on warp
  arrays (no copies, capturable); signed_distance_grad is the checked NumPy front end. One
  thread per point."""
  wp.launch(_signed_distance_grad, dim=points.shape[0], inputs=[a, e1, e2, points], outputs=[out], device=device)


def _checked_inputs(points, half_extents, eps1, eps2) -> tuple[np.ndarray, np.ndarray, float, float]:
  """Validated float32 copies; ValueError naming the offending argument otherwise."""
  try:
    pts = np.asarray(points, dtype=np.float64)
  except (TypeError, ValueError) as err:
    raise ValueError(f"points must be an (N, 3) array of numbers: {err}") from None
  if pts.ndim == 1 and pts.size == 0:
    pts = pts.reshape(0, 3)
  if pts.ndim != 2 or pts.shape[1] != 3:
    raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
  with np.errstate(over="ignore"):
    pts32 = pts.astype(np.float32)
  if not np.all(np.isfinite(pts32)):
    bad = int(np.flatnonzero(~np.all(np.isfinite(pts32), axis=1))[0])
    raise ValueError(f"points must be finite (float32), got {pts[bad].tolist()} at row {bad}")
  try:
    a = np.asarray(half_extents, dtype=np.float64)
  except (TypeError, ValueError) as err:
    raise ValueError(f"half_extents must be 3 positive numbers: {err}") from None
  if a.shape != (3,):
    raise ValueError(f"half_extents must be 3 values, got shape {a.shape}")
  if not (np.all(np.isfinite(a)) and np.all(a > 0.0)):
    raise ValueError(f"half_extents must be finite and positive, got {a.tolist()}")
  eps = []
  for name, value in (("eps1", eps1), ("eps2", eps2)):
    try:
      if np.ndim(value) != 0 or isinstance(value, (str, bytes)):
        raise TypeError
      v = float(value)
    except (TypeError, ValueError):
      raise ValueError(f"{name} must be a number in (0, 2], got {value!r}") from None
    if not (0.0 < v <= 2.0):  # also rejects nan
      raise ValueError(f"{name} must be in (0, 2], got {value!r}")
    eps.append(v)
  return pts32, a.astype(np.float32), eps[0], eps[1]


def _evaluate(launcher, dtype, points, half_extents, eps1, eps2, device) -> np.ndarray:
  pts, a, e1, e2 = _checked_inputs(points, half_extents, eps1, eps2)
  n = pts.shape[0]
  if n == 0:
    return np.zeros((0,) if dtype is float else (0, 3), dtype=np.float32)
  with wp.ScopedDevice(device):
    p_wp = wp.array(pts, dtype=wp.vec3)
    out = wp.empty(n, dtype=dtype)
    launcher(a=wp.vec3(*a), e1=e1, e2=e2, points=p_wp, out=out)
    return out.numpy()


def signed_distance(points, half_extents, eps1, eps2, device="cpu") -> np.ndarray:
  """(N,) float32 signed distances of object-frame points (N, 3), negative inside,
  computed by signed_distance_wp on `device`."""
  return _evaluate(signed_distance_wp, float, points, half_extents, eps1, eps2, device)


def signed_distance_grad(points, half_extents, eps1, eps2, device="cpu") -> np.ndarray:
  """(N, 3) float32 gradients (outward unit normals at the nearest points) of the signed
  distance, computed by signed_distance_grad_wp on `device`."""
  return _evaluate(signed_distance_grad_wp, wp.vec3, points, half_extents, eps1, eps2, device)
