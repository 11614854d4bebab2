"""Replay a recorded simulation (``graspkit simulate --record out.npz``) as a meshcat animation.

The record file of :func:`graspkit.simulator.save_record` concatenates the per-tick traces of its
episodes (``episode`` gives each tick's episode): ``time``, ``q``, ``T_world_body``,
``T_world_object``, the pose estimate ``T_body_object_estimate`` (NaN before the first one), the
servo ``phase``, and the events ``event_t``, ``event_episode``, ``event_reason`` plus the
``robot`` and ``object`` names. :func:`load_recording` reads one episode of it.

The animation moves ``/meshcat/robot`` (``T_world_body``), every robot geometry (forward
kinematics at ``q``) and ``/meshcat/object`` (which carries the contacts and grasps drawn on it),
and optionally a translucent copy of the object at the estimated pose (``/meshcat/estimate``). It
plays in the page, static HTML included, with meshcat's animation controls.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from graspkit.errors import ConfigError
from graspkit.typed import FloatArray, Transform
from graspkit.viz.scene import Scene

if TYPE_CHECKING:
    from graspkit.mesh import ObjectMesh

#: Per-tick keys a record file must hold (``time`` may also be spelt ``times``).
RECORD_KEYS = ("time", "q", "T_world_body", "T_world_object")
ESTIMATE_RGB = (0.95, 0.75, 0.10)


@dataclass(frozen=True, kw_only=True)
class SimRecording:
    """One recorded simulation episode.

    Attributes:
        times: (T,) tick times [s], increasing.
        q: (T, nq) robot configurations.
        T_world_body: (T, 4, 4) UAV body poses.
        T_world_object: (T, 4, 4) true object poses.
        T_body_object_estimate: (T, 4, 4) estimated object poses in the body frame, NaN where
            none had arrived yet; ``None`` when not recorded.
        phases: the servo phase of each tick (``()`` when not recorded).
        event_times: (E,) times of events [s]. event_names: the E event names (reasons).
        robot_name, object_name: what was simulated (``""`` when unknown).
        episode: the episode's index in its file.
        path: the file it was read from.
    """

    times: FloatArray
    q: FloatArray
    T_world_body: Transform
    T_world_object: Transform
    T_body_object_estimate: Transform | None = None
    phases: tuple[str, ...] = ()
    event_times: FloatArray = field(default_factory=lambda: np.zeros(0))
    event_names: tuple[str, ...] = ()
    robot_name: str = ""
    object_name: str = ""
    episode: int = 0
    path: Path | None = None

    def __post_init__(self) -> None:
        names = ["times", "q", "T_world_body", "T_world_object", "event_times"]
        if self.T_body_object_estimate is not None:
            names.append("T_body_object_estimate")
        for name in names:  # own read-only copies
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        n = len(self.times)
        checks = {"q": (self.q, (n, -1)), "T_world_body": (self.T_world_body, (n, 4, 4)),
                  "T_world_object": (self.T_world_object, (n, 4, 4))}
        if self.T_body_object_estimate is not None:
            checks["T_body_object_estimate"] = (self.T_body_object_estimate, (n, 4, 4))
        for name, (a, shape) in checks.items():
            if a.ndim != len(shape) or any(s not in (-1, d) for s, d in zip(shape, a.shape)):
                raise ConfigError(name, f"expected shape {shape} for {n} ticks, got {a.shape}")
            if name != "T_body_object_estimate" and not np.all(np.isfinite(a)):
                raise ConfigError(name, "holds NaN or infinite values")
        if n < 1 or np.any(np.diff(self.times) <= 0):
            raise ConfigError("times", "expected at least one tick with strictly increasing times")
        if self.phases and len(self.phases) != n:
            raise ConfigError("phases", f"expected {n} phases, got {len(self.phases)}")
        if len(self.event_times) != len(self.event_names):
            raise ConfigError("events", f"{len(self.event_times)} times for {len(self.event_names)} names")
        object.__setattr__(self, "phases", tuple(map(str, self.phases)))
        object.__setattr__(self, "event_names", tuple(map(str, self.event_names)))

    @property
    def duration(self) -> float:
        """Time from the first to the last tick [s]."""
        return float(self.times[-1] - self.times[0])


def load_recording(path: str | Path, episode: int = 0) -> SimRecording:
    """Read one episode of a ``--record`` file.

    Args:
        path: the ``.npz`` file.
        episode: which episode (its index in the file's ``episode`` column).

    Raises:
        ConfigError: the file is missing or unreadable, lacks a key (names the keys it holds),
            or has no such episode (names the ones it has).
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ConfigError(str(path), f"cannot read the recording: {exc}") from None
    with data:
        files = set(data.files)
        time_key = "time" if "time" in files else "times"
        missing = [k for k in RECORD_KEYS if (time_key if k == "time" else k) not in files]
        if missing:
            raise ConfigError(str(path), f"missing keys {missing}; the file holds {sorted(files)}")
        ticks = _episode_mask(data, episode, str(path))
        estimate = data["T_body_object_estimate"][ticks] if "T_body_object_estimate" in files else None
        phases = tuple(map(str, data["phase"][ticks])) if "phase" in files else ()
        event_times, event_names = _events(data, episode)
        return SimRecording(
            times=data[time_key][ticks], q=data["q"][ticks], T_world_body=data["T_world_body"][ticks],
            T_world_object=data["T_world_object"][ticks], T_body_object_estimate=estimate, phases=phases,
            event_times=event_times, event_names=event_names,
            robot_name=str(data["robot"]) if "robot" in files else "",
            object_name=str(data["object"]) if "object" in files else "",
            episode=episode, path=path,
        )  # fmt: skip


def recording_from_trace(trace: dict[str, Any], *, robot_name: str = "", object_name: str = "",
                         episode: int = 0) -> SimRecording:
    """A recording from the in-memory trace of one simulated episode (``EpisodeResult.trace`` of
    :func:`graspkit.simulator.run_episode` with ``SimConfig(record=True)``), without a file."""
    missing = [k for k in RECORD_KEYS if k not in trace]
    if missing:
        raise ConfigError("trace", f"missing keys {missing}; the trace holds {sorted(trace)}")
    events = trace.get("events", ())
    return SimRecording(
        times=trace["time"], q=trace["q"], T_world_body=trace["T_world_body"],
        T_world_object=trace["T_world_object"], T_body_object_estimate=trace.get("T_body_object_estimate"),
        phases=tuple(map(str, trace.get("phase", ()))),
        event_times=np.array([float(e.t) for e in events]), event_names=tuple(str(e.reason) for e in events),
        robot_name=robot_name, object_name=object_name, episode=episode,
    )  # fmt: skip


def _episode_mask(data: Any, episode: int, where: str) -> Any:
    if "episode" not in data.files:
        if episode != 0:
            raise ConfigError("episode", f"{where} holds a single episode (0), asked for {episode}")
        return slice(None)
    column = np.asarray(data["episode"])
    mask = column == episode
    if not mask.any():
        raise ConfigError("episode", f"{where} has episodes {sorted(set(column.tolist()))}, not {episode}")
    return mask


def _events(data: Any, episode: int) -> tuple[FloatArray, tuple[str, ...]]:
    files = data.files
    if "event_t" in files:  # graspkit.simulator.save_record
        t = np.asarray(data["event_t"], dtype=float)
        keep = np.asarray(data["event_episode"]) == episode if "event_episode" in files else np.ones(len(t), bool)
        names = data["event_reason"] if "event_reason" in files else np.full(len(t), "event")
        return t[keep], tuple(map(str, np.asarray(names)[keep]))
    if "event_times" in files and "event_names" in files:
        return np.array(data["event_times"], dtype=float), tuple(map(str, data["event_names"]))
    return np.zeros(0), ()


def animate(scene: Scene, recording: SimRecording, *, robot: str = "robot", fps: int = 30,
            estimate_mesh: ObjectMesh | None = None, play: bool = True, repetitions: int = 1) -> int:
    """Add the recording to ``scene`` as a meshcat animation.

    The robot ``robot`` must already be drawn (:meth:`Scene.add_robot`) and its model must match
    the recording's ``q``. Ticks are resampled to ``fps`` keyframes (the latest tick at or before
    each frame time).

    Args:
        estimate_mesh: also animate a translucent copy of this mesh at the estimated object pose
            (``/meshcat/estimate``; it sits on the true pose until the first estimate arrives).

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
    n_frames = int(np.floor(recording.duration * fps + 1e-9)) + 1
    frame_times = t0 + np.arange(n_frames) / fps
    ticks = np.clip(np.searchsorted(recording.times, frame_times + 1e-9, side="right") - 1, 0, None)
    estimates = None
    if estimate_mesh is not None and recording.T_body_object_estimate is not None:
        estimates = _estimated_world_poses(recording)
        scene.add_mesh("estimate/mesh", estimate_mesh, color=ESTIMATE_RGB, opacity=0.35)
    anim = Animation(default_framerate=fps)
    for frame, k in enumerate(ticks):
        with anim.at_frame(scene.vis, frame) as f:
            f[robot].set_transform(recording.T_world_body[k])
            for path, T in scene.robot_geometry_transforms(recording.q[k], name=robot).items():
                f[f"{robot}/{path}"].set_transform(T)
            f["object"].set_transform(recording.T_world_object[k])
            if estimates is not None:
                f["estimate"].set_transform(estimates[k])
    # the still scene shows the first tick until the animation starts
    scene.set_robot(recording.q[0], recording.T_world_body[0], name=robot)
    scene.set_object_pose(recording.T_world_object[0])
    if estimates is not None:
        scene.vis["estimate"].set_transform(estimates[0])
    scene.vis.set_animation(anim, play=play, repetitions=repetitions)
    return n_frames


def _estimated_world_poses(recording: SimRecording) -> Transform:
    """``T_world_body @ estimate`` per tick; before the first estimate, the true pose."""
    est = np.asarray(recording.T_body_object_estimate)
    valid = np.all(np.isfinite(est.reshape(len(est), -1)), axis=1)
    # forward fill: each tick shows the latest estimate that had arrived
    last = np.maximum.accumulate(np.where(valid, np.arange(len(est)), -1))
    world = np.array(recording.T_world_object)
    has = last >= 0
    world[has] = recording.T_world_body[has] @ est[last[has]]
    return world


__all__ = ["RECORD_KEYS", "SimRecording", "animate", "load_recording", "recording_from_trace"]
