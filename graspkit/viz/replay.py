"""Replay a recorded simulation (``graspkit simulate --record out.npz``) as a meshcat animation.

The recording holds, per tick, the time, the robot configuration, the UAV pose and the object
pose. The animation moves ``/meshcat/robot`` (``T_world_body``), every robot geometry (from
forward kinematics at ``q``) and ``/meshcat/object`` (which carries the contacts and grasps
drawn on it). It plays in the page, static HTML included, with meshcat's animation controls.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from graspkit.errors import ConfigError
from graspkit.typed import FloatArray, Transform
from graspkit.viz.scene import Scene

#: Keys of the ``.npz`` file (``events`` optional: time and name of each event).
RECORD_KEYS = ("times", "q", "T_world_body", "T_world_object")


@dataclass(frozen=True, kw_only=True)
class SimRecording:
    """A recorded simulation episode.

    Attributes:
        times: (T,) tick times [s], increasing.
        q: (T, nq) robot configurations.
        T_world_body: (T, 4, 4) UAV body poses.
        T_world_object: (T, 4, 4) object poses.
        event_times: (E,) times of events [s]. event_names: the E event names.
        path: the file it was read from.
    """

    times: FloatArray
    q: FloatArray
    T_world_body: Transform
    T_world_object: Transform
    event_times: FloatArray = field(default_factory=lambda: np.zeros(0))
    event_names: tuple[str, ...] = ()
    path: Path | None = None

    def __post_init__(self) -> None:
        for name in ("times", "q", "T_world_body", "T_world_object", "event_times"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float))
        n = len(self.times)
        checks = {"q": (self.q, (n, -1)), "T_world_body": (self.T_world_body, (n, 4, 4)),
                  "T_world_object": (self.T_world_object, (n, 4, 4))}
        for name, (a, shape) in checks.items():
            if a.ndim != len(shape) or any(s not in (-1, d) for s, d in zip(shape, a.shape)):
                raise ConfigError(name, f"expected shape {shape} for {n} ticks, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ConfigError(name, "holds NaN or infinite values")
        if n < 1 or np.any(np.diff(self.times) <= 0):
            raise ConfigError("times", "expected at least one tick with strictly increasing times")
        if len(self.event_times) != len(self.event_names):
            raise ConfigError("events", f"{len(self.event_times)} times for {len(self.event_names)} names")
        for name in ("times", "q", "T_world_body", "T_world_object", "event_times"):
            a = np.array(getattr(self, name), dtype=float)  # own copy, then read-only
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "event_names", tuple(map(str, self.event_names)))

    @property
    def duration(self) -> float:
        """Time from the first to the last tick [s]."""
        return float(self.times[-1] - self.times[0])


def load_recording(path: str | Path) -> SimRecording:
    """Read a ``--record`` file.

    Events are read from ``event_times`` + ``event_names`` arrays, or from an ``events`` array
    of ``(time, name)`` rows / records with ``time`` and ``name`` fields.

    Raises:
        ConfigError: the file is missing, not an ``.npz`` or lacks a key (names the keys found).
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ConfigError(str(path), f"cannot read the recording: {exc}") from None
    with data:
        missing = [k for k in RECORD_KEYS if k not in data.files]
        if missing:
            raise ConfigError(str(path), f"missing keys {missing}; the file holds {sorted(data.files)}")
        arrays = {k: np.array(data[k], dtype=float) for k in RECORD_KEYS}
        event_times, event_names = _events(data)
    return SimRecording(**arrays, event_times=event_times, event_names=event_names, path=path)


def _events(data: Any) -> tuple[FloatArray, tuple[str, ...]]:
    if "event_times" in data.files and "event_names" in data.files:
        return np.array(data["event_times"], dtype=float), tuple(map(str, data["event_names"]))
    if "events" not in data.files:
        return np.zeros(0), ()
    ev = data["events"]
    if ev.dtype.names and {"time", "name"} <= set(ev.dtype.names):
        return np.array(ev["time"], dtype=float), tuple(map(str, ev["name"]))
    if ev.ndim == 2 and ev.shape[1] >= 2:
        return np.array(ev[:, 0], dtype=float), tuple(map(str, ev[:, 1]))
    return np.zeros(0), ()


def animate(scene: Scene, recording: SimRecording, *, robot: str = "robot", fps: int = 30,
            play: bool = True, repetitions: int = 1) -> int:
    """Add the recording to ``scene`` as a meshcat animation.

    The robot ``robot`` must already be drawn (:meth:`Scene.add_robot`) and its model must match
    the recording's ``q``. Ticks are resampled to ``fps`` keyframes (the nearest earlier tick).

    Returns:
        The number of keyframes.
    """
    from meshcat.animation import Animation

    if fps <= 0:
        raise ConfigError("fps", f"must be positive, got {fps}")
    nq = scene.robot_nq(robot)
    if recording.q.shape[1] != nq:
        raise ConfigError("q", f"recording has {recording.q.shape[1]} joints, robot {robot!r} has {nq}")
    t0 = recording.times[0]
    n_frames = int(np.floor(recording.duration * fps)) + 1
    frame_times = t0 + np.arange(n_frames) / fps
    ticks = np.clip(np.searchsorted(recording.times, frame_times, side="right") - 1, 0, None)
    anim = Animation(default_framerate=fps)
    for frame, k in enumerate(ticks):
        with anim.at_frame(scene.vis, frame) as f:
            f[robot].set_transform(recording.T_world_body[k])
            for path, T in scene.robot_geometry_transforms(recording.q[k], name=robot).items():
                f[f"{robot}/{path}"].set_transform(T)
            f["object"].set_transform(recording.T_world_object[k])
    # the still scene shows the first tick until the animation starts
    scene.set_robot(recording.q[0], recording.T_world_body[0], name=robot)
    scene.set_object_pose(recording.T_world_object[0])
    scene.vis.set_animation(anim, play=play, repetitions=repetitions)
    return n_frames


__all__ = ["RECORD_KEYS", "SimRecording", "animate", "load_recording"]
