"""Constant-velocity extended Kalman filter on the relative pose camera → object (paper §3).

State: position ``p`` [m] and orientation ``R`` of ``T_camera_object``, linear velocity ``v``
[m/s] and angular velocity ``ω`` [rad/s], all in the camera frame. The orientation lives on SO(3)
and its error is a left rotation vector, ``R_true = exp(δθ) R``, so the covariance is 12×12 over
``[δp, δθ, δv, δω]``. The model is "simple kinematic" as in the paper: white-noise accelerations
drive the velocities. A measurement is a full pose (from the ICP); a chi-square gate rejects
measurements that disagree with the prediction too much (a wrong ICP basin).

The filter is functional: :func:`ekf_predict` and :func:`ekf_update` take an :class:`EkfState`
and return a new one; the caller (the tracker) owns the loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspkit.errors import ConfigError
from graspkit.transforms import axis_angle_to_matrix, log_so3, make_transform
from graspkit.typed import FloatArray, Transform


@dataclass(frozen=True, kw_only=True)
class EkfConfig:
    """Noise settings of the pose EKF.

    Attributes:
        acceleration_noise: spectral density of the white linear acceleration [m/s²/√Hz].
        angular_acceleration_noise: same for the angular acceleration [rad/s²/√Hz].
        position_noise: measurement std of the ICP position [m].
        rotation_noise: measurement std of the ICP orientation [rad].
        initial_velocity_std: prior std of the linear velocity at initialisation [m/s].
        initial_angular_velocity_std: same for the angular velocity [rad/s].
        gate: chi-square threshold (6 DoF) of the innovation; ``None`` accepts every measurement.
    """

    acceleration_noise: float = 1.0
    angular_acceleration_noise: float = 1.0
    position_noise: float = 0.002
    rotation_noise: float = 0.02
    initial_velocity_std: float = 0.3
    initial_angular_velocity_std: float = 1.0
    gate: float | None = 50.0

    def __post_init__(self) -> None:
        for name in ("acceleration_noise", "angular_acceleration_noise", "position_noise", "rotation_noise",
                     "initial_velocity_std", "initial_angular_velocity_std"):  # fmt: skip
            if getattr(self, name) <= 0:
                raise ConfigError(f"ekf.{name}", f"must be > 0, got {getattr(self, name)}")
        if self.gate is not None and self.gate <= 0:
            raise ConfigError("ekf.gate", f"must be > 0 or None, got {self.gate}")

    def measurement_covariance(self) -> FloatArray:
        """(6, 6) covariance of a pose measurement ``[δp, δθ]``."""
        return np.diag([self.position_noise**2] * 3 + [self.rotation_noise**2] * 3)


@dataclass(frozen=True, kw_only=True)
class EkfState:
    """Filter state at time ``stamp`` [s].

    Attributes:
        T_camera_object: (4, 4) pose estimate.
        velocity: (6,) ``[v, ω]`` in the camera frame [m/s, rad/s].
        covariance: (12, 12) covariance of ``[δp, δθ, δv, δω]``.
        stamp: time of the estimate [s].
    """

    T_camera_object: Transform
    velocity: FloatArray
    covariance: FloatArray
    stamp: float

    def __post_init__(self) -> None:
        for name, shape in (("T_camera_object", (4, 4)), ("velocity", (6,)), ("covariance", (12, 12))):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != shape:
                raise ConfigError(f"ekf_state.{name}", f"expected shape {shape}, got {a.shape}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def pose_covariance(self) -> FloatArray:
        """(6, 6) covariance of ``[δp, δθ]``."""
        return self.covariance[:6, :6]


def ekf_init(T_camera_object: Transform, stamp: float, config: EkfConfig) -> EkfState:
    """A state at a measured pose, at rest, with the measurement's covariance and a wide velocity prior."""
    P = np.zeros((12, 12))
    P[:6, :6] = config.measurement_covariance()
    P[6:9, 6:9] = np.eye(3) * config.initial_velocity_std**2
    P[9:, 9:] = np.eye(3) * config.initial_angular_velocity_std**2
    return EkfState(T_camera_object=T_camera_object, velocity=np.zeros(6), covariance=P, stamp=stamp)


def ekf_predict(state: EkfState, stamp: float, config: EkfConfig) -> EkfState:
    """Propagate the state to ``stamp`` with constant velocities (``stamp`` must not go back)."""
    dt = float(stamp) - state.stamp
    if dt < 0:
        raise ConfigError("ekf.stamp", f"time went back from {state.stamp} to {stamp}")
    v, w = state.velocity[:3], state.velocity[3:]
    angle = float(np.linalg.norm(w)) * dt
    Rw = axis_angle_to_matrix(w / np.linalg.norm(w), angle) if angle > 1e-12 else np.eye(3)
    T = state.T_camera_object
    T_new = make_transform(Rw @ T[:3, :3], T[:3, 3] + v * dt)
    F = np.eye(12)
    F[:3, 6:9] = np.eye(3) * dt
    F[3:6, 3:6] = Rw  # exp(ω dt) exp(δθ) R = exp(Rw δθ) exp(ω dt) R
    F[3:6, 9:] = np.eye(3) * dt
    P = F @ state.covariance @ F.T + _process_noise(dt, config)
    return EkfState(T_camera_object=T_new, velocity=state.velocity, covariance=P, stamp=float(stamp))


def innovation(state: EkfState, T_measured: Transform) -> FloatArray:
    """Measurement minus prediction ``[p_m − p, log(R_m Rᵀ)]`` (6,)."""
    T = state.T_camera_object
    Tm = np.asarray(T_measured, dtype=float)
    return np.concatenate([Tm[:3, 3] - T[:3, 3], log_so3(Tm[:3, :3] @ T[:3, :3].T)])


def ekf_update(
    state: EkfState, T_measured: Transform, config: EkfConfig, measurement_covariance: FloatArray | None = None
) -> tuple[EkfState, bool, float]:
    """Fuse a pose measurement.

    Returns:
        the new state (unchanged when gated out), whether the measurement was accepted, and its
        squared Mahalanobis distance.
    """
    Rn = config.measurement_covariance() if measurement_covariance is None else np.asarray(measurement_covariance)
    y = innovation(state, T_measured)
    P = state.covariance
    S = P[:6, :6] + Rn
    S_inv = np.linalg.inv(S)
    d2 = float(y @ S_inv @ y)
    if config.gate is not None and d2 > config.gate:
        return state, False, d2
    K = P[:, :6] @ S_inv  # H = [I6 0]
    dx = K @ y
    T = state.T_camera_object
    angle = float(np.linalg.norm(dx[3:6]))
    dR = axis_angle_to_matrix(dx[3:6] / angle, angle) if angle > 1e-12 else np.eye(3)
    T_new = make_transform(dR @ T[:3, :3], T[:3, 3] + dx[:3])
    IKH = np.eye(12)
    IKH[:, :6] -= K
    P_new = IKH @ P @ IKH.T + K @ Rn @ K.T  # Joseph form: stays symmetric positive definite
    new = EkfState(T_camera_object=T_new, velocity=state.velocity + dx[6:], covariance=P_new, stamp=state.stamp)
    return new, True, d2


def _process_noise(dt: float, config: EkfConfig) -> FloatArray:
    """Discrete white-noise-acceleration covariance for each of the two (pose, velocity) blocks."""
    Q = np.zeros((12, 12))
    for pos, vel, q in ((0, 6, config.acceleration_noise**2), (3, 9, config.angular_acceleration_noise**2)):
        eye = np.eye(3)
        Q[pos : pos + 3, pos : pos + 3] = eye * q * dt**3 / 3
        Q[pos : pos + 3, vel : vel + 3] = eye * q * dt**2 / 2
        Q[vel : vel + 3, pos : pos + 3] = eye * q * dt**2 / 2
        Q[vel : vel + 3, vel : vel + 3] = eye * q * dt
    return Q
