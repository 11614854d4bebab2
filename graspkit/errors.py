"""Exceptions raised by graspkit.

Every error graspkit raises derives from :class:`GraspkitError`. Subclasses carry their evidence as
attributes (the file, the field, the valid alternatives) so callers can react without parsing the
message, and the message names what was expected.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


class GraspkitError(Exception):
    """Base class of all graspkit errors."""


# --- inputs: files, models, names ----------------------------------------------------------------


class AssetNotFound(GraspkitError, FileNotFoundError):
    """A bundled asset (robot, object, database) or a file path does not exist."""

    def __init__(self, name: str, kind: str, available: Iterable[str] = ()) -> None:
        self.name = name
        self.kind = kind
        self.available = sorted(available)
        hint = f"; available {kind}s: {', '.join(self.available)}" if self.available else ""
        super().__init__(f"no {kind} named {name!r} (and no such file){hint}")


class UrdfError(GraspkitError):
    """A URDF file is missing, malformed, or cannot be turned into a model."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class MeshError(GraspkitError):
    """A mesh file is missing or its geometry is unusable (no faces, NaN, not watertight, ...)."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class MeshNotFound(MeshError, FileNotFoundError):
    """A mesh file referenced by a URDF or given by the user does not exist."""


class UnknownNameError(GraspkitError, KeyError):
    """A name (arm, joint, frame, preset, metric, ...) is not one of the valid ones."""

    def __init__(self, kind: str, name: str, valid: Iterable[str]) -> None:
        self.kind = kind
        self.name = name
        self.valid = list(valid)
        super().__init__(f"unknown {kind} {name!r}; valid {kind}s: {', '.join(map(str, self.valid))}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class FrameNotFound(UnknownNameError):
    """A frame name is not in the model; the message lists the frames that are."""

    def __init__(self, name: str, valid: Iterable[str]) -> None:
        super().__init__("frame", name, valid)


class JointNotFound(UnknownNameError):
    """A joint name is not in the model; the message lists the joints that are."""

    def __init__(self, name: str, valid: Iterable[str]) -> None:
        super().__init__("joint", name, valid)


class ArmNotFound(UnknownNameError):
    """An arm name is not one of the robot's arms."""

    def __init__(self, name: str, valid: Iterable[str]) -> None:
        super().__init__("arm", name, valid)


class ConfigError(GraspkitError, ValueError):
    """A setting or an input array has the wrong value, shape or unit."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


# --- grasp database -------------------------------------------------------------------------------


class DatabaseError(GraspkitError):
    """A grasp database file cannot be read or does not belong to the given mesh."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class BadMagic(DatabaseError):
    """The file does not start with the graspkit database magic string."""


class TruncatedDatabase(DatabaseError):
    """The file is shorter than its header says."""


class ChecksumMismatch(DatabaseError):
    """A section's checksum disagrees with its content."""


class UnsupportedVersion(DatabaseError):
    """The file was written by a newer, unknown format version."""


class MeshMismatch(DatabaseError):
    """The database was built for a mesh with another sha256."""


class CorruptDatabase(DatabaseError):
    """The file's structure is inconsistent (bad metadata, section table, dtype)."""


# --- solving ---------------------------------------------------------------------------------------


class SolverError(GraspkitError):
    """A numerical solver (QP, ICP, hull) failed in a way the caller must know about."""


class CollisionModelError(GraspkitError):
    """Collision geometry is missing or cannot be built."""


class MissionError(GraspkitError):
    """A state machine received a signal it cannot handle in its current state."""


class InvalidSignal(MissionError):
    """A strict state machine received a signal its table has no transition for in this state."""

    def __init__(self, machine: str, state: str, signal: str, valid: Iterable[str]) -> None:
        self.machine = machine
        self.state = state
        self.signal = signal
        self.valid = sorted(valid)
        hint = ", ".join(self.valid) if self.valid else "none"
        super().__init__(
            f"{machine} machine in state {state!r} cannot take signal {signal!r}; valid signals: {hint}"
        )


class MeshScaleError(MeshError):
    """A mesh's size suggests the wrong unit (millimetres read as metres); names the scale to use."""

    def __init__(self, path: str | Path, extent: float, suggested_scale: float, reason: str) -> None:
        self.extent = extent
        self.suggested_scale = suggested_scale
        super().__init__(path, reason)


# --- visualisation ----------------------------------------------------------------------------------


class BrowserError(GraspkitError):
    """A headless browser is missing or failed to render a page."""


class BrowserNotFound(BrowserError):
    """No Chromium executable was found; the message names the ones tried and how to install one."""

    def __init__(self, tried: Iterable[str]) -> None:
        self.tried = list(tried)
        super().__init__(
            f"no headless Chromium found (tried {', '.join(self.tried)}); install one with "
            "'apt-get install -y chromium' or set GRASPKIT_CHROMIUM to its path"
        )
