"""Find the bundled assets (``urdf/``, ``meshes/``, ``grasp_db/``) in any kind of install.

In a source checkout or an editable install the assets sit at the repository top level, beside the
``graspkit`` package; a wheel carries them as ``graspkit/_assets/``. This module is the one place
that knows both layouts.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from graspkit.errors import AssetNotFound

_PACKAGE_DIR = Path(__file__).resolve().parent
_KINDS = ("urdf", "meshes", "grasp_db")
#: Mesh file extensions that ``load_mesh`` accepts, in the order a bundled object is looked up.
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb")


@cache
def asset_root() -> Path:
    """Folder that holds ``urdf/``, ``meshes/`` and ``grasp_db/`` for this install."""
    for candidate in (_PACKAGE_DIR / "_assets", _PACKAGE_DIR.parent):
        if (candidate / "urdf").is_dir() and (candidate / "meshes").is_dir():
            return candidate
    raise AssetNotFound("asset root", "folder", [str(_PACKAGE_DIR / "_assets"), str(_PACKAGE_DIR.parent)])


def asset_dir(kind: str) -> Path:
    """``urdf``, ``meshes`` or ``grasp_db`` folder of this install."""
    if kind not in _KINDS:
        raise AssetNotFound(kind, "asset kind", _KINDS)
    return asset_root() / kind


def list_robots() -> list[str]:
    """Names of the bundled robots (folders of ``urdf/`` holding ``<name>.urdf``)."""
    root = asset_dir("urdf")
    return sorted(p.name for p in root.iterdir() if (p / f"{p.name}.urdf").is_file())


def list_objects() -> list[str]:
    """Short names of the bundled object meshes (``meshes/objects/<name>/<name>.<ext>``)."""
    root = asset_dir("meshes") / "objects"
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if _object_file(p) is not None)


def _object_file(folder: Path) -> Path | None:
    for suffix in MESH_SUFFIXES:
        f = folder / f"{folder.name}{suffix}"
        if f.is_file():
            return f
    return None


def robot_urdf(name_or_path: str | Path) -> Path:
    """URDF path of a bundled robot name, or the given path if it is an existing file."""
    p = Path(name_or_path)
    if p.suffix.lower() in (".urdf", ".xml") or p.is_file():
        if p.is_file():
            return p.resolve()
        raise AssetNotFound(str(name_or_path), "robot", list_robots())
    f = asset_dir("urdf") / str(name_or_path) / f"{name_or_path}.urdf"
    if f.is_file():
        return f
    raise AssetNotFound(str(name_or_path), "robot", list_robots())


def object_mesh(name_or_path: str | Path) -> Path:
    """Mesh path of a bundled object short name (``crawler``), or the given path if it exists."""
    p = Path(name_or_path)
    if p.is_file():
        return p.resolve()
    folder = asset_dir("meshes") / "objects" / str(name_or_path)
    f = _object_file(folder) if folder.is_dir() else None
    if f is not None:
        return f
    raise AssetNotFound(str(name_or_path), "object", list_objects())


def object_dir(name: str) -> Path:
    """Folder of a bundled object (mesh, README, collision decomposition)."""
    return object_mesh(name).parent


def bundled_database(name: str) -> Path:
    """Path of the bundled grasp database of an object short name (may not exist yet)."""
    return asset_dir("grasp_db") / f"{name}.gkdb"
