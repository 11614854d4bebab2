"""The simulator's world models: UAV hover motion, object motion, pose estimates, arm lag.

Pure numpy and seeded: every random quantity comes from ``np.random.default_rng(seed)`` drawn
once, so a model evaluated at the same times gives the same numbers (determinism is what lets a
50-episode benchmark be repeated). Motions are functions of time, vectorised over ``t``: a scalar
time gives one ``(4, 4)`` transform, times ``(n,)`` give ``(n, 4, 4)``.

Paper §6.2: the simulated experiments perturb the UAV with hover oscillation and move the object
(the crawler along a pipe); estimates of the object pose arrive late, noisy and sometimes not at
all; the arms follow their commanded joints with a lag and the gripper takes time to close.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from graspkit.errors import ConfigError
from graspkit.transforms import axis_angle_to_matrix, invert, make_transform, rpy_to_matrix
from graspkit.typed import BoolArray, FloatArray, IntArray, Transform


def _vec3(name: str, value: ArrayLike, *, nonneg: bool = False) -> FloatArray:
    """A read-only (3,) float array from a scalar (broadcast) or 3 numbers."""
    v = (
        np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
        if np.ndim(value) == 0
        else np.array(value, dtype=float)
    )
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ConfigError(name, f"expected a number or 3 finite numbers, got {value!r}")
    if nonneg and np.any(v < 0):
        raise ConfigError(name, f"must be >= 0, got {value!r}")
    v.flags.writeable = False
    return v


def _transform(name: str, value: ArrayLike) -> Transform:
    T = np.array(value, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ConfigError(name, f"expected a 4×4 homogeneous transform, got shape {T.shape}")
    if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
        raise ConfigError(name, "rotation part is not orthonormal")
    T.flags.writeable = False
    return T


def _nonneg(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value >= 0):
        raise ConfigError(name, f"must be a finite number >= 0, got {value}")
    return value


def _times(t: ArrayLike) -> FloatArray:
    ts = np.asarray(t, dtype=float)
    if ts.ndim > 1 or not np.all(np.isfinite(ts)):
        raise ConfigError(
            "t", f"expected a finite time or a (n,) array of times, got shape {ts.shape}"
        )
    return ts


def exp_so3(rotvec: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (axis × angle [rad])."""
    v = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(v, axis=-1)
    safe = np.where(angle > 0, angle, 1.0)[..., None]
    axis = np.where(angle[..., None] > 0, v / safe, np.array([0.0, 0.0, 1.0]))
    return axis_angle_to_matrix(axis, angle)


def _identity() -> Transform:
    return np.eye(4)


# --- motions --------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class UavMotion:
    """Body pose of a hovering UAV: drift plus a sinusoidal oscillation with random phases.

    ``p(t) = p_hover + drift_velocity·t + amplitude ⊙ sin(2π f t + φ_xyz)`` (world frame) and
    ``R(t) = R_hover · Rpy(attitude_amplitude ⊙ sin(2π f t + φ_rpy))``. The six phases φ are drawn
    uniformly in [0, 2π) from ``np.random.default_rng(seed)``.

    Attributes:
        T_world_hover: nominal hover pose (4, 4).
        amplitude: position oscillation per world axis [m] (a number applies to x, y and z).
        frequency: oscillation frequency [Hz].
        attitude_amplitude: roll, pitch, yaw oscillation [rad].
        drift_velocity: constant world drift (3,) [m/s].
        seed: seed of the phases.
    """

    T_world_hover: Transform = field(default_factory=_identity)
    amplitude: ArrayLike = 0.02
    frequency: float = 1.0
    attitude_amplitude: ArrayLike = 0.01
    drift_velocity: ArrayLike = (0.0, 0.0, 0.0)
    seed: int = 0
    phases: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_world_hover", _transform("T_world_hover", self.T_world_hover))
        object.__setattr__(self, "amplitude", _vec3("amplitude", self.amplitude, nonneg=True))
        object.__setattr__(
            self,
            "attitude_amplitude",
            _vec3("attitude_amplitude", self.attitude_amplitude, nonneg=True),
        )
        object.__setattr__(self, "drift_velocity", _vec3("drift_velocity", self.drift_velocity))
        object.__setattr__(self, "frequency", _nonneg("frequency", self.frequency))
        phases = np.random.default_rng(self.seed).uniform(0.0, 2.0 * np.pi, 6)
        phases.flags.writeable = False
        object.__setattr__(self, "phases", phases)

    @classmethod
    def from_rng(cls, rng: np.random.Generator, **kwargs: object) -> UavMotion:
        """A motion whose phase seed is drawn from ``rng`` (one episode of a seeded batch)."""
        return cls(seed=int(rng.integers(2**62)), **kwargs)  # type: ignore[arg-type]

    def _angles(self, ts: FloatArray) -> FloatArray:
        return 2.0 * np.pi * self.frequency * ts[..., None] + self.phases

    def T_world_body(self, t: ArrayLike) -> Transform:
        """Body pose at ``t`` [s]: ``(4, 4)`` for a scalar, ``(n, 4, 4)`` for ``(n,)`` times."""
        ts = _times(t)
        ang = self._angles(ts)
        offset = np.asarray(self.drift_velocity) * ts[..., None] + np.asarray(
            self.amplitude
        ) * np.sin(ang[..., :3])
        rpy = np.asarray(self.attitude_amplitude) * np.sin(ang[..., 3:])
        R = self.T_world_hover[:3, :3] @ rpy_to_matrix(rpy)
        return make_transform(R, self.T_world_hover[:3, 3] + offset)

    def linear_velocity(self, t: ArrayLike) -> FloatArray:
        """World velocity of the body origin at ``t`` [m/s]: ``(3,)`` or ``(n, 3)``."""
        ts = _times(t)
        omega = 2.0 * np.pi * self.frequency
        return np.asarray(self.drift_velocity) + np.asarray(self.amplitude) * omega * np.cos(
            self._angles(ts)[..., :3]
        )


@dataclass(frozen=True, kw_only=True, eq=False)
class ObjectMotion:
    """Object pose: static, or translating at ``speed`` along ``direction`` (e.g. a pipe axis).

    ``p(t) = p_start + speed·t·direction`` and ``R(t) = Exp(rotation_rate·t·rotation_axis) · R_start``:
    an optional slow rotation about a world axis through the object's origin.

    Attributes:
        T_world_start: pose at t = 0 (4, 4).
        direction: travel direction (3,), normalised here.
        speed: travel speed [m/s] (0 = static).
        rotation_axis: world axis (3,) of the optional rotation, normalised here.
        rotation_rate: rotation speed [rad/s].
    """

    T_world_start: Transform = field(default_factory=_identity)
    direction: ArrayLike = (1.0, 0.0, 0.0)
    speed: float = 0.0
    rotation_axis: ArrayLike = (0.0, 0.0, 1.0)
    rotation_rate: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_world_start", _transform("T_world_start", self.T_world_start))
        for name in ("direction", "rotation_axis"):
            v = _vec3(name, getattr(self, name)).copy()
            norm = np.linalg.norm(v)
            if norm < 1e-12:
                raise ConfigError(name, "must be a non-zero vector")
            v /= norm
            v.flags.writeable = False
            object.__setattr__(self, name, v)
        for name in ("speed", "rotation_rate"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise ConfigError(name, f"must be finite, got {value}")
            object.__setattr__(self, name, value)

    @classmethod
    def static(cls, T_world_object: ArrayLike) -> ObjectMotion:
        """An object that stays at ``T_world_object``."""
        return cls(T_world_start=np.asarray(T_world_object, dtype=float))

    def T_world_object(self, t: ArrayLike) -> Transform:
        """Object pose at ``t`` [s]: ``(4, 4)`` for a scalar, ``(n, 4, 4)`` for ``(n,)`` times."""
        ts = _times(t)
        R = (
            exp_so3(np.asarray(self.rotation_axis) * (self.rotation_rate * ts)[..., None])
            @ self.T_world_start[:3, :3]
        )
        p = self.T_world_start[:3, 3] + np.asarray(self.direction) * (self.speed * ts)[..., None]
        return make_transform(R, p)

    @property
    def velocity(self) -> FloatArray:
        """Constant world velocity of the object origin (3,) [m/s]."""
        return np.asarray(self.direction) * self.speed


def relative_pose(uav: UavMotion, obj: ObjectMotion, t: ArrayLike) -> Transform:
    """True ``T_body_object`` at ``t`` [s]: ``(4, 4)`` or ``(n, 4, 4)``."""
    return invert(uav.T_world_body(t)) @ obj.T_world_object(t)


# --- estimates ------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class PoseNoise:
    """Gaussian noise on a pose estimate.

    Position: each component gets ``N(0, position_std²)`` [m]. Rotation: ``R ← Exp(δ) · R`` with
    each component of the rotation vector ``δ`` drawn from ``N(0, rotation_std²)`` [rad], expressed
    in the frame the pose is given in (the body frame for ``T_body_object``).
    """

    position_std: float = 0.005
    rotation_std: float = 0.0

    def __post_init__(self) -> None:
        _nonneg("position_std", self.position_std)
        _nonneg("rotation_std", self.rotation_std)

    def apply(self, T: ArrayLike, rng: np.random.Generator) -> Transform:
        """Noisy copies of poses ``(..., 4, 4)``; draws position then rotation noise from ``rng``."""
        T = np.asarray(T, dtype=float)
        batch = T.shape[:-2]
        dp = rng.normal(0.0, 1.0, (*batch, 3)) * self.position_std
        dr = rng.normal(0.0, 1.0, (*batch, 3)) * self.rotation_std
        return make_transform(exp_so3(dr) @ T[..., :3, :3], T[..., :3, 3] + dp)


@dataclass(frozen=True, kw_only=True, eq=False)
class EstimateTrace:
    """Estimates of one episode, structure of arrays over the camera frames.

    Attributes:
        capture_times: (n,) time [s] each frame was taken, increasing.
        arrival_times: (n,) time [s] its estimate reaches the servo (capture + latency).
        received: (n,) whether the frame gave an estimate (False = drop-out).
        T_body_object: (n, 4, 4) noisy estimates (dropped frames too, for inspection).
        T_true: (n, 4, 4) true relative poses at capture time.
    """

    capture_times: FloatArray
    arrival_times: FloatArray
    received: BoolArray
    T_body_object: Transform
    T_true: Transform
    _got: IntArray = field(init=False, repr=False)
    _got_arrivals: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("capture_times", "arrival_times", "received", "T_body_object", "T_true"):
            a = np.array(getattr(self, name))
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        # received frames and their arrivals, cached: latest() runs every loop tick
        got = np.flatnonzero(self.received).astype(np.int64)
        object.__setattr__(self, "_got", got)
        object.__setattr__(self, "_got_arrivals", self.arrival_times[got])

    def __len__(self) -> int:
        return len(self.capture_times)

    def latest(self, t: ArrayLike) -> IntArray:
        """Index of the newest received estimate that has arrived by ``t`` [s], −1 if none yet.

        Vectorised: a scalar ``t`` gives a 0-d array, ``(m,)`` times give ``(m,)`` indices.
        """
        ts = _times(t)
        got = self._got
        # constant latency keeps arrivals in capture order, so a sorted search finds the newest
        k = np.searchsorted(self._got_arrivals, ts, side="right") - 1
        if not got.size:
            return np.full(np.shape(ts), -1, dtype=np.int64)
        return np.where(k >= 0, got[np.maximum(k, 0)], -1).astype(np.int64)

    def arrived_between(self, t0: float, t1: float) -> IntArray:
        """Indices of the received estimates arriving in ``(t0, t1]`` [s] (one loop tick)."""
        hit = self.received & (self.arrival_times > t0) & (self.arrival_times <= t1)
        return np.flatnonzero(hit).astype(np.int64)

    def age(self, t: ArrayLike) -> FloatArray:
        """Age [s] at ``t`` of the newest available estimate (since its capture), inf if none."""
        ts = _times(t)
        i = self.latest(ts)
        return np.where(i >= 0, ts - self.capture_times[np.maximum(i, 0)], np.inf)


@dataclass(frozen=True, kw_only=True)
class EstimateStream:
    """Camera-rate estimates of ``T_body_object``: noisy, late and with drop-outs, seeded.

    Frames are captured at ``start + k / rate``; each frame's estimate arrives ``latency`` later.
    A frame is lost with long-run probability ``dropout``: independently per frame when
    ``dropout_burst`` is None, else in bursts of mean length ``dropout_burst`` frames (a two-state
    Markov chain, the way occlusions lose several consecutive frames). Frames captured inside a
    ``blackouts`` window ``(t0, t1)`` [s] are always lost (scripted tests of the watchdog).

    Attributes:
        noise: noise added to every estimate.
        rate: camera frame rate [Hz].
        latency: delay [s] from capture to arrival (constant).
        dropout: long-run fraction of lost frames, in [0, 1).
        dropout_burst: mean burst length [frames], >= dropout / (1 − dropout); None = independent.
        blackouts: windows of capture time [s] with no estimate.
        start: capture time of the first frame [s].
        seed: seed of noise and drop-outs.
    """

    noise: PoseNoise = field(default_factory=PoseNoise)
    rate: float = 30.0
    latency: float = 0.03
    dropout: float = 0.0
    dropout_burst: float | None = None
    blackouts: tuple[tuple[float, float], ...] = ()
    start: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise ConfigError("rate", f"must be > 0 Hz, got {self.rate}")
        _nonneg("latency", self.latency)
        if not (0.0 <= self.dropout < 1.0):
            raise ConfigError("dropout", f"must be in [0, 1), got {self.dropout}")
        if self.dropout_burst is not None:
            low = max(1.0, self.dropout / (1.0 - self.dropout))
            if not (np.isfinite(self.dropout_burst) and self.dropout_burst >= low):
                raise ConfigError(
                    "dropout_burst",
                    f"must be >= {low:.3g} frames for dropout {self.dropout}, got {self.dropout_burst}",
                )
        for w in self.blackouts:
            if len(w) != 2 or not w[0] <= w[1]:
                raise ConfigError(
                    "blackouts", f"expected (t0, t1) windows with t0 <= t1, got {w!r}"
                )

    def _lost(self, n: int, rng: np.random.Generator) -> BoolArray:
        """Drop-out mask of ``n`` frames (alternating geometric runs, or independent draws)."""
        p = self.dropout
        if p == 0.0 or n == 0:
            return np.zeros(n, dtype=bool)
        if self.dropout_burst is None:
            return rng.random(n) < p
        L = self.dropout_burst
        # run lengths of the two-state chain: bad runs mean L, good runs mean L (1 − p) / p, so
        # the lost fraction is p; n runs of each always cover n frames (every run is >= 1 frame)
        bad = rng.geometric(1.0 / L, n)
        good = rng.geometric(min(1.0, p / (L * (1.0 - p))), n)
        first_bad = rng.random() < p
        runs = np.stack([bad, good] if first_bad else [good, bad], axis=1).ravel()
        values = np.tile([first_bad, not first_bad], n)
        return np.repeat(values, runs)[:n]

    def generate(self, truth: Callable[[FloatArray], Transform], duration: float) -> EstimateTrace:
        """Estimates of the frames captured in ``[start, start + duration]``.

        Args:
            truth: true ``T_body_object`` at capture times ``(n,)`` → ``(n, 4, 4)``, e.g.
                ``lambda t: relative_pose(uav, obj, t)``.
            duration: length of the episode [s].
        """
        duration = _nonneg("duration", duration)
        rng = np.random.default_rng(self.seed)
        n = int(np.floor(duration * self.rate + 1e-9)) + 1
        capture = self.start + np.arange(n) / self.rate
        T_true = np.asarray(truth(capture), dtype=float)
        if T_true.shape != (n, 4, 4):
            raise ConfigError(
                "truth", f"expected ({n}, 4, 4) poses for {n} frames, got {T_true.shape}"
            )
        noisy = self.noise.apply(T_true, rng)
        lost = self._lost(n, rng)
        for t0, t1 in self.blackouts:
            lost |= (capture >= t0) & (capture <= t1)
        return EstimateTrace(
            capture_times=capture,
            arrival_times=capture + self.latency,
            received=~lost,
            T_body_object=noisy,
            T_true=T_true,
        )


# --- arms -----------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ArmLag:
    """Actual joints follow commanded joints with a first-order lag; the gripper takes time to close.

    Joints: ``τ q̇ = q_cmd − q``, integrated exactly for a command held over the step, so
    ``q(t) = q_cmd + (q0 − q_cmd) e^{−t/τ}`` whatever the step sizes (τ = 0: no lag).
    Gripper: its closure ``c`` (0 open, 1 closed) moves at a constant rate, taking
    ``closing_time`` to close fully and ``opening_time`` to open.

    Attributes:
        time_constant: τ [s] of the joint lag.
        closing_time: open → closed [s].
        opening_time: closed → open [s]; None = ``closing_time``.
    """

    time_constant: float = 0.05
    closing_time: float = 0.3
    opening_time: float | None = None

    def __post_init__(self) -> None:
        _nonneg("time_constant", self.time_constant)
        _nonneg("closing_time", self.closing_time)
        if self.opening_time is not None:
            _nonneg("opening_time", self.opening_time)

    def step(self, q: ArrayLike, q_cmd: ArrayLike, dt: float) -> FloatArray:
        """Joints after ``dt`` [s] of following ``q_cmd`` from ``q`` (any matching shapes) [rad]."""
        dt = _nonneg("dt", dt)
        q = np.asarray(q, dtype=float)
        q_cmd = np.asarray(q_cmd, dtype=float)
        if self.time_constant == 0.0:
            return np.broadcast_to(q_cmd, np.broadcast_shapes(q.shape, q_cmd.shape)).copy()
        return q_cmd + (q - q_cmd) * np.exp(-dt / self.time_constant)

    def step_response(self, t: ArrayLike) -> FloatArray:
        """Fraction of a joint step covered after ``t`` [s]: ``1 − e^{−t/τ}``."""
        t = np.asarray(t, dtype=float)
        if self.time_constant == 0.0:
            return np.where(t >= 0, 1.0, 0.0)
        return 1.0 - np.exp(-np.maximum(t, 0.0) / self.time_constant)

    def gripper_step(self, closure: ArrayLike, close: ArrayLike, dt: float) -> FloatArray:
        """Gripper closure after ``dt`` [s]; ``close`` True moves toward 1 (closed), False toward 0."""
        dt = _nonneg("dt", dt)
        c = np.asarray(closure, dtype=float)
        want = np.asarray(close, dtype=bool)
        t_open = self.closing_time if self.opening_time is None else self.opening_time
        up = np.inf if self.closing_time == 0 else dt / self.closing_time
        down = np.inf if t_open == 0 else dt / t_open
        c = np.clip(np.where(want, c + up, c - down), 0.0, 1.0)
        # snap rounding residue (30 × 0.01/0.3 = 0.99999…) so "fully closed" is exactly 1
        return np.where(c > 1.0 - 1e-9, 1.0, np.where(c < 1e-9, 0.0, c))
