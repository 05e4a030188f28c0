"""Motion and sensor models of the MASLAM world: the one place they live.

Used by the testbed (to simulate) and by the filter (to predict), so the two can
never disagree about what "5 % forward noise" means.

Notation (paper sections 3.1, 3.2, errata in shared/notes/paper-notes.md):

- Pose ``(x, y, phi)`` in m, m, rad, in the robot's map frame: world-aligned axes with
  a compass (the paper's assumption), its start pose without one.
- Commands: ``MOVE f`` (drive straight f >= 0 along the heading, never sideways)
  or ``TURN theta`` (turn in place, counter-clockwise positive). Never both.
- Motion noise is proportional to the commanded amount:
  actual distance ``f (1 + e_f)``, ``e_f ~ N(0, s_f^2)``;
  actual turn ``theta (1 + e_t)``, ``e_t ~ N(0, s_t^2)``.
  Linearised at the estimated heading, the pose noise of a move would be rank one
  along the heading, ``Q_move = (s_f f)^2 u u^T`` with ``u = (cos phi, sin phi, 0)``;
  that of a turn is ``Q_turn = diag(0, 0, (s_t theta)^2)`` (exact: a turn is linear).
- The filter predicts a move with its *exact* first two moments for a Gaussian heading
  (:func:`move_moments`), not the linearisation: the linearisation drops the product
  of the distance error and the heading error, so after a large turn it claims a
  zero-variance direction of (lateral position, heading) that the truth leaves. With
  ``Phi = phi + d``, ``d ~ N(0, s^2)`` (the filter's heading variance), a travelled
  distance ``D`` independent of it (mean ``mu``, second moment ``m2``; for a command,
  ``mu = f``, ``m2 = f^2 (1 + s_f^2)``) and ``c = exp(-s^2 / 2)``:

      E[D (cos Phi, sin Phi)]       = mu c (cos phi, sin phi)
      Cov(z, D (cos Phi, sin Phi))  = Cov(z, d) mu c (-sin phi, cos phi)   (Stein's lemma,
                                      any z jointly Gaussian with the heading)
      Cov(D (cos Phi, sin Phi))     = m2 E[w w^T] - mu^2 c^2 w0 w0^T,
          E[cos^2] = (1 + c^4 cos 2phi) / 2, E[sin^2] = (1 - c^4 cos 2phi) / 2,
          E[cos sin] = c^4 sin(2phi) / 2,  w0 = (cos phi, sin phi).

  So the prediction is the usual one with the distance ``g = mu c`` (mean and
  Jacobian) and the noise ``Q = Cov(D w) - s^2 j j^T``, ``j = g (-sin phi, cos phi)``
  (the part of the displacement uncorrelated with the state). For small ``s`` the
  lateral variance is ``(f^2 + (s_f f)^2) s^2``: the linearised ``f^2 s^2`` plus the
  product term ``(s_f f)^2 s^2``. With ``s = 0`` it is exactly ``Q_move``.
- Or at the mode (``move_prediction: mode``, :func:`move_mode_moments`): the mean and
  Jacobian at the distance ``mu`` and the noise's product term only. Without a compass
  the moments' mean, shorter by ``1 - c`` every step than what the robot's own axes
  see, biases the map's shape (the inverse sensor model does not shorten); the mode
  does not.
- Sensor (:class:`SensorNoise`, ``model``): an object at ``p_o`` seen from a robot at
  pose ``(p_r, phi)``, ``d = p_o - p_r`` (frame axes), ``R(phi)`` the rotation by phi:

  - ``dxdy_world`` (the paper's, needs a compass): ``z = d + v``, ``v ~ N(0, sigma^2 I_2)``;
  - ``dxdy_robot``: ``z = R(phi)^T d + v``, ``v ~ N(0, sigma^2 I_2)``, in the robot's axes;
  - ``range_bearing``: ``z = (|d|, atan2(d_y, d_x) - phi) + v``,
    ``v ~ N(0, diag(sigma_range^2, sigma_bearing^2))``, bearing wrapped to (-pi, pi].

  On the wire (``Detection.dx, dy``) a detection is ``z`` itself for the two (dx, dy)
  models, and ``r (cos b, sin b)`` of the noisy ``(r, b)`` for range-bearing: the same
  message, and the robot recovers ``(r, b)`` exactly (:func:`measurement_from_wire`) but
  for a noisy range below 0 (``r`` turns into ``-r`` and ``b + pi``: the same point; with
  ``sigma_range`` well below the closest possible distance, 2 robot radii, never met).
  The filter's side, shared by every model (:func:`predict_measurements`,
  :func:`inverse_measurements`): ``h(pose, p)`` with its Jacobians w.r.t. the pose (2x3)
  and the point (2x2), and the inverse ``p = g(pose, z)`` with its Jacobians w.r.t. the
  pose (2x3) and ``z`` (2x2), vectorised over k detections.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

MOVE = 1
TURN = 2
NONE = 0
COMMAND_NAMES = {MOVE: "move", TURN: "turn", NONE: "none"}
CONTACT_EPSILON = 1e-6  # m, a blocked move stops this far short of contact


def wrap_angle(angle: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.fmod(angle + math.pi, 2.0 * math.pi)
    if wrapped <= 0.0:
        wrapped += 2.0 * math.pi
    return wrapped - math.pi


@dataclass(frozen=True)
class MotionNoise:
    """Fractional motion noise: std of the error as a fraction of the command."""

    forward: float  # s_f, dimensionless
    turn: float  # s_t, dimensionless

    def __post_init__(self):
        if not (self.forward >= 0.0 and self.turn >= 0.0):
            raise ValueError(f"motion noise fractions must be >= 0, got {self}")

    def sample_actual(self, rng: np.random.Generator, kind: int, amount: float) -> float:
        """Actual amount the robot moves or turns for a commanded one (testbed side)."""
        if kind == MOVE:
            return amount * (1.0 + self.forward * rng.standard_normal())
        if kind == TURN:
            return amount * (1.0 + self.turn * rng.standard_normal())
        return 0.0

    def Q_move(self, heading: float, distance: float) -> np.ndarray:
        """3x3 pose noise of a move of ``distance`` at ``heading`` (rank one)."""
        u = np.array([math.cos(heading), math.sin(heading), 0.0])
        return (self.forward * distance) ** 2 * np.outer(u, u)

    def move_distance_moments(self, distance: float) -> tuple[float, float]:
        """Mean and second moment of the distance travelled for a commanded ``distance``:
        ``f`` and ``f^2 (1 + s_f^2)``."""
        f = float(distance)
        return f, f * f * (1.0 + self.forward**2)

    def Q_turn(self, angle: float) -> np.ndarray:
        """3x3 pose noise of a turn by ``angle``."""
        Q = np.zeros((3, 3))
        Q[2, 2] = (self.turn * angle) ** 2
        return Q


def move_pose(pose, distance: float) -> np.ndarray:
    """Nonlinear motion model of a move: (x + f cos phi, y + f sin phi, phi)."""
    x, y, phi = pose
    return np.array([x + distance * math.cos(phi), y + distance * math.sin(phi), phi])


def turn_pose(pose, angle: float) -> np.ndarray:
    """Motion model of a turn: (x, y, wrap(phi + theta))."""
    x, y, phi = pose
    return np.array([x, y, wrap_angle(phi + angle)])


def move_moments(
    heading: float, distance_mean: float, distance_second_moment: float, heading_var: float
) -> tuple[float, np.ndarray]:
    """Exact moments of a move for a Gaussian heading (see the module docstring).

    Returns ``(g, Q)``: the mean displacement is ``g (cos phi, sin phi)``, the pose rows
    of the predicted covariance are ``A(g) P`` with ``A`` = :func:`move_jacobian` at the
    distance ``g``, and the pose block gains the 3x3 ``Q`` (zero heading row/column).
    ``distance_mean``, ``distance_second_moment``: of the travelled distance, m, m^2.
    """
    s2 = max(float(heading_var), 0.0)
    c = math.exp(-0.5 * s2)
    c4 = c**4
    g = float(distance_mean) * c
    cos_p, sin_p = math.cos(heading), math.sin(heading)
    cos2, sin2 = math.cos(2.0 * heading), math.sin(2.0 * heading)
    m2 = float(distance_second_moment)
    mu2c2 = float(distance_mean) ** 2 * c * c
    Q = np.zeros((3, 3))
    Q[0, 0] = m2 * 0.5 * (1.0 + c4 * cos2) - mu2c2 * cos_p * cos_p - s2 * g * g * sin_p * sin_p
    Q[1, 1] = m2 * 0.5 * (1.0 - c4 * cos2) - mu2c2 * sin_p * sin_p - s2 * g * g * cos_p * cos_p
    Q[0, 1] = Q[1, 0] = m2 * 0.5 * c4 * sin2 - mu2c2 * cos_p * sin_p + s2 * g * g * sin_p * cos_p
    return g, Q


MOVE_MOMENTS = "moments"
MOVE_MODE = "mode"
MOVE_PREDICTIONS = (MOVE_MOMENTS, MOVE_MODE)


def move_mode_moments(
    heading: float, distance_mean: float, distance_second_moment: float, heading_var: float
) -> tuple[float, np.ndarray]:
    """A move predicted at the mode (``move_prediction: mode``): the mean is the motion of
    the estimate, ``g = mu`` (not shrunk by ``exp(-s^2 / 2)``), and ``A`` is the usual
    Jacobian at ``mu``; the noise keeps the product of the distance and heading errors.

    With ``D = mu + e`` and ``Phi = phi + d``, to first order in each error but keeping
    their product, ``D w(Phi) = mu w0 + mu d w0' + e w0 + e d w0'`` (``w0' = (-sin phi,
    cos phi)``); the last two terms are uncorrelated with the state (``e`` independent of
    it, ``E[e d z] = 0``), so ``Q = s_D^2 (w0 w0^T + s^2 w0' w0'^T)``, ``s_D^2 = m2 - mu^2``:
    positive semi-definite, and after a large turn the same lateral product term as
    :func:`move_moments`. Why the mode: without a compass the heading's variance grows to
    0.01 rad^2 and more, and the moments' mean shortens every step by ``1 - c`` (0.5 %)
    while a landmark placed from the robot (the inverse sensor model, at the estimate) is
    not shortened, so the map's shape along the path is biased and its NEES grows
    (README "Landmarks without ids", no compass). Returns ``(g, Q)`` as move_moments."""
    s2 = max(float(heading_var), 0.0)
    var_d = max(float(distance_second_moment) - float(distance_mean) ** 2, 0.0)
    w0 = np.array([math.cos(heading), math.sin(heading)])
    w1 = np.array([-w0[1], w0[0]])
    Q = np.zeros((3, 3))
    Q[:2, :2] = var_d * (np.outer(w0, w0) + s2 * np.outer(w1, w1))
    return float(distance_mean), Q


def move_jacobian(heading: float, distance: float) -> np.ndarray:
    """Jacobian of :func:`move_pose` w.r.t. the pose (the paper's A_move)."""
    A = np.eye(3)
    A[0, 2] = -distance * math.sin(heading)
    A[1, 2] = distance * math.cos(heading)
    return A


DXDY_WORLD = "dxdy_world"
DXDY_ROBOT = "dxdy_robot"
RANGE_BEARING = "range_bearing"
SENSOR_MODELS = (DXDY_WORLD, DXDY_ROBOT, RANGE_BEARING)


@dataclass(frozen=True)
class SensorNoise:
    """Range-limited sensor of one of :data:`SENSOR_MODELS` (see the module docstring).

    ``sigma``: m, the std of each (dx, dy) axis, or for ``range_bearing`` the std of the
    range (``sigma_range``); ``sigma_bearing``: rad, ``range_bearing`` only (0 otherwise).
    """

    range: float  # m
    sigma: float  # m, std per axis (dx, dy models) or of the range (range_bearing)
    model: str = DXDY_WORLD
    sigma_bearing: float = 0.0  # rad, range_bearing only

    def __post_init__(self):
        if not (self.range > 0.0 and self.sigma > 0.0):
            raise ValueError(f"sensor range and sigma must be > 0, got {self}")
        if self.model not in SENSOR_MODELS:
            raise ValueError(f"sensor model must be one of {SENSOR_MODELS}, got {self.model!r}")
        if self.model == RANGE_BEARING and not self.sigma_bearing > 0.0:
            raise ValueError(f"range_bearing needs sigma_bearing > 0, got {self}")
        if self.model != RANGE_BEARING and self.sigma_bearing != 0.0:
            raise ValueError(f"sigma_bearing is for range_bearing only, got {self}")

    @property
    def sigma_range(self) -> float:
        return self.sigma

    @property
    def R(self) -> np.ndarray:
        """2x2 measurement covariance: sigma^2 I, or diag(sigma_range^2, sigma_bearing^2)."""
        return measurement_covariance(self.model, self.sigma, self.sigma_bearing)

    def sample(self, rng: np.random.Generator, offset) -> np.ndarray:
        """Noisy ``dxdy_world`` measurement of a true offset (testbed side)."""
        return np.asarray(offset, dtype=float) + self.sigma * rng.standard_normal(2)

    def wire(self, offsets_in_world, heading: float, normals) -> np.ndarray:
        """The testbed's sensor: what a robot heading ``heading`` (world frame) receives
        as (dx, dy) for true offsets ``(k, 2)`` (world axes) with standard normals
        ``(k, 2)`` (one pair per object, range then bearing for ``range_bearing``)."""
        offsets = np.asarray(offsets_in_world, dtype=float)
        if self.model == DXDY_WORLD:
            return offsets + self.sigma * normals
        c, s = math.cos(heading), math.sin(heading)
        local = np.stack(
            [c * offsets[:, 0] + s * offsets[:, 1], -s * offsets[:, 0] + c * offsets[:, 1]], axis=1
        )
        if self.model == DXDY_ROBOT:
            return local + self.sigma * normals
        r = np.hypot(local[:, 0], local[:, 1]) + self.sigma * normals[:, 0]
        b = np.arctan2(local[:, 1], local[:, 0]) + self.sigma_bearing * normals[:, 1]
        return np.stack([r * np.cos(b), r * np.sin(b)], axis=1)


def measurement_covariance(model: str, sigma: float, sigma_bearing: float = 0.0) -> np.ndarray:
    """2x2 R of a sensor model (``sigma``: m per axis, or the range's std)."""
    if model == RANGE_BEARING:
        return np.diag([sigma**2, sigma_bearing**2])
    return sigma**2 * np.eye(2)


def measurement_from_wire(model: str, wire) -> np.ndarray:
    """``z`` (k, 2) in the model's own space from the wire's (dx, dy) (k, 2): the same for
    the (dx, dy) models, ``(hypot, atan2)`` for range-bearing."""
    w = np.asarray(wire, dtype=float).reshape(-1, 2)
    if model != RANGE_BEARING:
        return w
    return np.stack([np.hypot(w[:, 0], w[:, 1]), np.arctan2(w[:, 1], w[:, 0])], axis=1)


def wrap_angles(a) -> np.ndarray:
    """Vectorised :func:`wrap_angle`: to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + math.pi, 2.0 * math.pi)
    w = np.where(w <= 0.0, w + 2.0 * math.pi, w)
    return w - math.pi


def measurement_residual(model: str, z, h) -> np.ndarray:
    """``z - h`` (k, 2), the bearing wrapped for range-bearing."""
    nu = np.asarray(z, dtype=float) - np.asarray(h, dtype=float)
    if model == RANGE_BEARING:
        nu[..., 1] = wrap_angles(nu[..., 1])
    return nu


def predict_measurements(model: str, pose, points):
    """``h(pose, p_i)`` for points (k, 2) in the map frame: returns ``h`` (k, 2),
    ``H_pose`` (k, 2, 3) and ``H_point`` (k, 2, 2), the Jacobians at (pose, p_i)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    k = pts.shape[0]
    d = pts - np.asarray(pose[:2], dtype=float)
    H_pose = np.zeros((k, 2, 3))
    if model == DXDY_WORLD:
        H_pose[:, 0, 0] = H_pose[:, 1, 1] = -1.0
        return d, H_pose, np.broadcast_to(np.eye(2), (k, 2, 2)).copy()
    phi = float(pose[2])
    c, s = math.cos(phi), math.sin(phi)
    if model == DXDY_ROBOT:
        Rt = np.array([[c, s], [-s, c]])  # R(phi)^T
        dRt = np.array([[-s, c], [-c, -s]])  # d R(phi)^T / d phi
        h = d @ Rt.T
        H_pose[:, :, :2] = -Rt
        H_pose[:, :, 2] = d @ dRt.T
        return h, H_pose, np.broadcast_to(Rt, (k, 2, 2)).copy()
    if model != RANGE_BEARING:
        raise ValueError(f"unknown sensor model {model!r}")
    q = d[:, 0] ** 2 + d[:, 1] ** 2
    r = np.sqrt(q)
    h = np.stack([r, wrap_angles(np.arctan2(d[:, 1], d[:, 0]) - phi)], axis=1)
    H_point = np.empty((k, 2, 2))
    H_point[:, 0, 0], H_point[:, 0, 1] = d[:, 0] / r, d[:, 1] / r
    H_point[:, 1, 0], H_point[:, 1, 1] = -d[:, 1] / q, d[:, 0] / q
    H_pose[:, :, :2] = -H_point
    H_pose[:, 1, 2] = -1.0
    return h, H_pose, H_point


def inverse_measurements(model: str, pose, zs):
    """``p_i = g(pose, z_i)`` (k, 2) for measurements (k, 2) in the model's space, with
    ``G_pose`` (k, 2, 3) and ``G_z`` (k, 2, 2), the Jacobians at (pose, z_i)."""
    z = np.asarray(zs, dtype=float).reshape(-1, 2)
    k = z.shape[0]
    xy = np.asarray(pose[:2], dtype=float)
    G_pose = np.zeros((k, 2, 3))
    G_pose[:, 0, 0] = G_pose[:, 1, 1] = 1.0
    if model == DXDY_WORLD:
        return xy + z, G_pose, np.broadcast_to(np.eye(2), (k, 2, 2)).copy()
    phi = float(pose[2])
    if model == DXDY_ROBOT:
        c, s = math.cos(phi), math.sin(phi)
        Rm = np.array([[c, -s], [s, c]])
        dR = np.array([[-s, -c], [c, -s]])
        G_pose[:, :, 2] = z @ dR.T
        return xy + z @ Rm.T, G_pose, np.broadcast_to(Rm, (k, 2, 2)).copy()
    if model != RANGE_BEARING:
        raise ValueError(f"unknown sensor model {model!r}")
    r, a = z[:, 0], phi + z[:, 1]
    ca, sa = np.cos(a), np.sin(a)
    p = xy + np.stack([r * ca, r * sa], axis=1)
    G_pose[:, 0, 2], G_pose[:, 1, 2] = -r * sa, r * ca
    G_z = np.empty((k, 2, 2))
    G_z[:, 0, 0], G_z[:, 0, 1] = ca, -r * sa
    G_z[:, 1, 0], G_z[:, 1, 1] = sa, r * ca
    return p, G_pose, G_z


class Detection(NamedTuple):
    """One sensed object, the fields of ``maslam_msgs_py/msg/Detection``: made by the
    testbed's sensor model, and what the robot's input checks return.

    ``kind``: 0 landmark, 1 robot; ``id``: landmark id (> 0) or the seen robot's id;
    ``unique``: a landmark every robot can recognise; ``dx, dy``: the noisy detection
    on the wire, m: the offset from the robot to the object's point in world axes
    (``dxdy_world``), in the robot's axes (``dxdy_robot``), or ``r (cos b, sin b)`` of the
    noisy range and bearing (``range_bearing``; see the module docstring). Shape (exact):
    circle ``radius > 0``, half extents 0; segment ``radius == 0`` and the segment is
    ``point +- half_extent``; robot: ``radius = robot_radius``.
    """

    kind: int
    id: int
    unique: bool
    dx: float
    dy: float
    radius: float
    half_extent_x: float
    half_extent_y: float
