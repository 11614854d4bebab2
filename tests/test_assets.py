"""Asset lint: every URDF and mesh in the repository loads, and every asset folder is documented.

Menagerie-style layout: each robot folder under ``urdf/``, the robot mesh folder and each object
folder under ``meshes/objects/`` carry a README.md, a LICENSE and a CHANGELOG.md. The robot URDFs are
parsed by two independent libraries (pinocchio, yourdfpy) with their meshes.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import trimesh
import yourdfpy

ROOT = Path(__file__).resolve().parent.parent
URDFS = sorted((ROOT / "urdf").rglob("*.urdf"))
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb")
MESHES = sorted(p for p in (ROOT / "meshes").rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
ROBOT_DIRS = sorted({p.parent for p in URDFS} | {p for p in (ROOT / "meshes" / "robots").iterdir() if p.is_dir()})
OBJECT_DIRS = sorted(p for p in (ROOT / "meshes" / "objects").iterdir() if p.is_dir()) \
    if (ROOT / "meshes" / "objects").is_dir() else []
DOC_FILES = ("README.md", "LICENSE", "CHANGELOG.md")


def rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


def test_the_repository_bundles_both_aerial_robots() -> None:
    names = {p.stem for p in URDFS}
    assert {"aerial_dual_arm_4dof", "aerial_dual_arm_6dof"} <= names


@pytest.mark.parametrize("folder", ROBOT_DIRS + OBJECT_DIRS, ids=rel)
def test_every_asset_folder_has_readme_license_and_changelog(folder: Path) -> None:
    missing = [f for f in DOC_FILES if not (folder / f).is_file() or not (folder / f).read_text().strip()]
    assert not missing, f"{rel(folder)} lacks {missing}"


@pytest.mark.parametrize("urdf", URDFS, ids=rel)
def test_every_mesh_a_urdf_names_exists_beside_it(urdf: Path) -> None:
    files = [el.get("filename", "") for el in ET.parse(urdf).iter("mesh")]
    missing = [f for f in files if not (urdf.parent / f).is_file()]
    assert not missing
    assert not any(f.startswith(("/", "file://")) for f in files), "mesh paths must be relative"


@pytest.mark.parametrize("urdf", URDFS, ids=rel)
def test_every_urdf_loads_in_pinocchio_with_its_geometry(urdf: Path) -> None:
    model = pin.buildModelFromUrdf(str(urdf))
    dirs = [str(urdf.parent)]
    collision = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.COLLISION, package_dirs=dirs)
    visual = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.VISUAL, package_dirs=dirs)
    n_collision = sum(1 for _ in ET.parse(urdf).iter("collision"))
    n_visual = sum(1 for _ in ET.parse(urdf).iter("visual"))
    assert collision.ngeoms == n_collision
    assert visual.ngeoms == n_visual
    assert model.nq > 0


@pytest.mark.parametrize("urdf", URDFS, ids=rel)
def test_every_urdf_loads_in_yourdfpy_with_its_meshes(urdf: Path) -> None:
    robot = yourdfpy.URDF.load(str(urdf), build_collision_scene_graph=True, load_collision_meshes=True)
    assert robot.validate()
    pin_model = pin.buildModelFromUrdf(str(urdf))
    assert len(robot.actuated_joint_names) == pin_model.njoints - 1
    assert robot.scene is not None and len(robot.scene.geometry) > 0


#: URDFs that carry an ``.arms.json`` sidecar (a plain serial chain may go without one)
WITH_SIDECAR = [u for u in URDFS if u.with_name(u.stem + ".arms.json").is_file()]


@pytest.mark.parametrize("urdf", WITH_SIDECAR, ids=rel)
def test_every_arms_sidecar_names_joints_and_frames_of_its_urdf(urdf: Path) -> None:
    sidecar = urdf.with_name(urdf.stem + ".arms.json")
    data = json.loads(sidecar.read_text())
    tree = ET.parse(urdf)
    joints = {j.get("name"): j.get("type") for j in tree.iter("joint")}
    links = {link.get("name") for link in tree.iter("link")}
    assert data["robot"] == urdf.stem
    for arm in data["arms"]:
        assert all(joints[j] == "revolute" for j in arm["joints"])
        assert all(joints[j] == "prismatic" for j in arm["finger_joints"])
        assert {arm["tcp_frame"], arm["base_frame"]} <= links
        assert np.isclose(np.linalg.norm(arm["approach_axis"]), 1.0)
        assert np.isclose(np.dot(arm["approach_axis"], arm["closing_axis"]), 0.0)
    assert set(data["home"]) <= set(joints)
    assert set(data["safe_volume_links"]) <= links and data["camera_frame"] in links


@pytest.mark.parametrize("path", MESHES, ids=rel)
def test_every_mesh_loads_in_trimesh_with_finite_faces(path: Path) -> None:
    mesh = trimesh.load_mesh(path, force="mesh")
    assert len(mesh.faces) > 0
    assert np.isfinite(mesh.vertices).all()


def _must_be_watertight(path: Path) -> bool:
    # robot meshes all are; an object's main mesh must be (ray-fold counting needs a closed surface)
    if "robots" in path.parts:
        return True
    return path.parent.parent.name == "objects" and path.stem == path.parent.name


@pytest.mark.parametrize("path", [p for p in MESHES if _must_be_watertight(p)], ids=rel)
def test_robot_meshes_and_object_main_meshes_are_watertight(path: Path) -> None:
    mesh = trimesh.load_mesh(path, force="mesh")
    assert mesh.is_watertight
    assert mesh.volume > 0


@pytest.mark.parametrize("path", sorted((ROOT / "meshes" / "robots").rglob("collision/*.stl")), ids=rel)
def test_robot_collision_pieces_are_convex(path: Path) -> None:
    assert trimesh.load_mesh(path).is_convex


def test_collision_pieces_cover_their_visual_mesh() -> None:
    """Every visual vertex lies inside (or on) the union of its link's CoACD pieces."""
    base = ROOT / "meshes" / "robots" / "aerial_dual_arm"
    for visual in sorted((base / "visual").glob("*.stl")):
        vertices = trimesh.load_mesh(visual).vertices
        pieces = [trimesh.load_mesh(p) for p in sorted((base / "collision").glob(f"{visual.stem}_*.stl"))]
        assert pieces, visual.name
        # signed distance > 0 inside; take the best piece per vertex
        depth = np.max([trimesh.proximity.signed_distance(p, vertices) for p in pieces], axis=0)
        assert depth.min() > -5e-3, f"{visual.name}: a vertex lies {-depth.min():.4f} m outside its pieces"


def _generator():  # the committed build script, imported from its path
    import importlib.util

    spec = importlib.util.spec_from_file_location("build_robot_models", ROOT / "scripts" / "build_robot_models.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _assetcheck():
    import importlib.util

    spec = importlib.util.spec_from_file_location("_assetcheck", ROOT / "scripts" / "_assetcheck.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_robot_files_equal_the_generator_output() -> None:
    """URDFs, sidecars and visual meshes are what the script writes (no hand edits), compared by
    shape and by URDF values within tolerances: a newer manifold3d triangulates the unions
    differently, which moves the printed inertias in their last digits and nothing else."""
    assert _generator().check() == []


def test_the_generator_check_flags_a_changed_link_dimension(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gen = _generator()
    params = json.loads(gen.PARAMS.read_text())
    params["airframe"]["payload_box"]["size"][2] += 1e-3  # a 1 mm taller payload box on the body
    changed = tmp_path / "aerial_dual_arm.json"
    changed.write_text(json.dumps(params))
    monkeypatch.setattr(gen, "PARAMS", changed)
    stale = gen.check()
    assert "meshes/robots/aerial_dual_arm/visual/body.stl" in stale
    assert "collision pieces of body (CoACD input changed)" in stale
    assert "urdf/aerial_dual_arm_4dof/aerial_dual_arm_4dof.urdf" in stale  # its inertia moved
    assert not any("arm4_link" in s for s in stale)


def test_shape_comparison_ignores_the_triangulation_and_sees_a_micrometre() -> None:
    check = _assetcheck()
    box = trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    finer = box.subdivide().subdivide()  # the same solid, 16x the triangles
    assert len(finer.faces) == 16 * len(box.faces)
    assert check.shape_differences(box, finer) == []
    assert check.summaries_agree(check.shape_summary(box), check.shape_summary(finer))
    bumped = finer.copy()
    bumped.vertices[np.argmax(bumped.vertices[:, 2] + 0.1 * bumped.vertices[:, 0])] += [0, 0, 3e-6]
    assert any("Hausdorff" in d or "bounds" in d for d in check.shape_differences(box, bumped))
    moved = box.copy()
    moved.apply_translation([2e-6, 0, 0])
    assert not check.summaries_agree(check.shape_summary(box), check.shape_summary(moved))


def test_urdf_comparison_takes_float_noise_and_flags_a_nanometre_origin() -> None:
    check = _assetcheck()
    urdf = (ROOT / "urdf" / "aerial_dual_arm_4dof" / "aerial_dual_arm_4dof.urdf").read_text()
    assert check.urdf_differences(urdf, urdf) == []
    # the body's ixy as another manifold3d release gives it: 4e-10 against ixx = 0.14 kg m²
    noisy = re.sub(r'ixy="[^"]+"', 'ixy="4.1e-10"', urdf, count=1)
    assert noisy != urdf and check.urdf_differences(urdf, noisy) == []
    wrong = re.sub(r'ixx="[^"]+"', 'ixx="0.1448"', urdf, count=1)  # 1e-5 off: a real change
    assert check.urdf_differences(urdf, wrong)
    root = ET.fromstring(urdf)
    joint = next(j for j in root.iter("joint") if j.get("name") == "left_joint_2")
    xyz = joint.find("origin").get("xyz")
    shifted_xyz = " ".join(f"{float(v) + 2e-9:.15g}" for v in xyz.split())
    shifted = urdf.replace(f'<joint name="left_joint_2" type="revolute">\n    <origin xyz="{xyz}"',
                           f'<joint name="left_joint_2" type="revolute">\n    <origin xyz="{shifted_xyz}"')
    assert shifted != urdf
    diffs = check.urdf_differences(urdf, shifted)
    assert len(diffs) == 1 and "left_joint_2" in diffs[0] and "xyz" in diffs[0]
    renamed = urdf.replace('name="left_tcp"', 'name="left_tool"')
    assert check.urdf_differences(urdf, renamed)


def test_the_generator_check_flags_a_changed_parameter(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gen = _generator()
    params = json.loads(gen.PARAMS.read_text())
    params["camera"]["pitch_down_deg"] += 10.0
    changed = tmp_path / "aerial_dual_arm.json"
    changed.write_text(json.dumps(params))
    monkeypatch.setattr(gen, "PARAMS", changed)
    stale = gen.check()
    assert "urdf/aerial_dual_arm_4dof/aerial_dual_arm_4dof.urdf" in stale
    assert "urdf/aerial_dual_arm_6dof/aerial_dual_arm_6dof.urdf" in stale
    assert not any(s.endswith(".stl") for s in stale)  # the camera's pitch moves no mesh
