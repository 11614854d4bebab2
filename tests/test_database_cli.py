"""``graspkit precompute``, ``info`` and ``export``: output, exit codes, the pool and a Dask cluster."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspkit.assets import bundled_database
from graspkit.cli import main
from graspkit.database import GraspDatabase

REPO = Path(__file__).resolve().parents[1]
INFO_KEYS = {"format_version", "graspkit_version", "mesh_sha256", "resolution", "n_pairs", "n_candidates",
             "n_force_closure", "best_ferrari_canny"}  # fmt: skip


def test_info_json_has_the_documented_keys_with_the_database_values(capsys: pytest.CaptureFixture) -> None:
    assert main(["info", str(bundled_database("u_shape")), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert INFO_KEYS <= out.keys()
    db = GraspDatabase.load(bundled_database("u_shape"))
    assert out["n_candidates"] == len(db) and out["n_pairs"] == db.n_pairs
    assert out["n_force_closure"] == int(db.force_closure.sum())
    assert out["best_ferrari_canny"] == pytest.approx(float(db.metric("ferrari_canny")[db.force_closure].max()))
    assert out["format_version"] == 1 and out["mesh_sha256"] == db.mesh_sha256
    assert sum(out["histogram"]["counts"]) == out["n_force_closure"]


def test_info_accepts_a_bundled_object_name_and_prints_a_histogram(capsys: pytest.CaptureFixture) -> None:
    assert main(["info", "box", "--bins", "4"]) == 0
    out = capsys.readouterr().out
    assert "candidates" in out and "soft_finger" in out
    assert sum(1 for line in out.splitlines() if line.strip().startswith("[")) == 4


@pytest.mark.parametrize("damage", ["garbage", "truncated", "flipped", "missing"])
def test_info_on_a_bad_file_prints_one_line_on_stderr_and_exits_2(tmp_path: Path, damage: str) -> None:
    path = tmp_path / "bad.gkdb"
    data = bundled_database("box").read_bytes()
    if damage == "garbage":
        path.write_bytes(b"solid box\nfacet normal 0 0 1\n")
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "flipped":
        path.write_bytes(data[:-10] + bytes([data[-10] ^ 1]) + data[-9:])
    proc = subprocess.run([sys.executable, "-m", "graspkit", "info", str(path)], capture_output=True, text=True,
                          cwd=REPO, timeout=120)  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("graspkit info: error: ") and str(path) in lines[0]
    assert proc.stdout == ""


def test_export_npz_holds_every_column_and_the_metadata(tmp_path: Path) -> None:
    out = tmp_path / "box.npz"
    assert main(["export", "box", "--format", "npz", "--out", str(out)]) == 0
    db = GraspDatabase.load(bundled_database("box"))
    with np.load(out) as npz:
        assert json.loads(str(npz["meta"])) == db.meta
        for name, a in db.columns.items():
            assert np.array_equal(npz[name.replace("/", ".")], a)


def test_export_json_is_strict_json_grouped_like_the_sections(tmp_path: Path) -> None:
    out = tmp_path / "box.json"
    assert main(["export", "box", "--format", "json", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    db = GraspDatabase.load(bundled_database("box"))
    assert np.allclose(np.array(data["candidates"]["T_object_tcp"]), db.T_object_tcp)
    assert data["quality"]["force_closure"] == db.force_closure.tolist()
    assert data["meta"]["mesh_sha256"] == db.mesh_sha256


def test_precompute_reports_a_failing_mesh_finishes_the_others_and_exits_1(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    broken = tmp_path / "broken.stl"
    broken.write_text("solid nothing\nendsolid nothing\n")
    code = main(["precompute", "box", str(broken), "cylinder", "--resolution", "0.02", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 1
    assert (tmp_path / "box.gkdb").is_file() and (tmp_path / "cylinder.gkdb").is_file()
    table = captured.out.splitlines()
    assert table[0].split()[:3] == ["object", "pairs", "candidates"]
    assert [line.split()[0] for line in table[1:4]] == ["box", str(broken), "cylinder"]
    assert "FAILED" in table[2] and "2 of 3 objects" in captured.out
    assert f"graspkit precompute: {broken}" in captured.err
    assert GraspDatabase.load(tmp_path / "box.gkdb").meta["resolution"] == 0.02


def test_precompute_json_summary_counts_match_the_files(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["precompute", "u_shape", "--out", str(tmp_path), "--json", "--mu", "0.7", "--n-roll", "4"]) == 0
    summary = json.loads(capsys.readouterr().out)
    (row,) = summary["objects"]
    db = GraspDatabase.load(row["file"])
    assert row["candidates"] == len(db) and row["force_closure"] == int(db.force_closure.sum())
    assert db.meta["mu"] == 0.7 and db.meta["n_roll"] == 4 and summary["failed"] == 0


def test_precompute_with_two_local_jobs_gives_the_same_databases_as_one(tmp_path: Path) -> None:
    one, two = tmp_path / "one", tmp_path / "two"
    args = ["precompute", "box", "u_shape", "--resolution", "0.02"]
    assert main([*args, "--out", str(one)]) == 0
    assert main([*args, "--out", str(two), "--jobs", "2"]) == 0
    for name in ("box", "u_shape"):
        a, b = GraspDatabase.load(one / f"{name}.gkdb"), GraspDatabase.load(two / f"{name}.gkdb")
        assert a.content_hash() == b.content_hash()


@pytest.mark.parametrize("processes", [False, True], ids=["threads", "processes"])
def test_precompute_on_a_dask_local_cluster(tmp_path: Path, capsys: pytest.CaptureFixture, processes: bool) -> None:
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=processes,
                                  dashboard_address=None) as cluster:  # fmt: skip
        code = main(["precompute", "box", "missing_object", "--resolution", "0.02", "--out", str(tmp_path),
                     "--scheduler", cluster.scheduler_address, "--json"])  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert code == 1 and summary["failed"] == 1
    ok = [r for r in summary["objects"] if not r["error"]]
    assert [r["object"] for r in ok] == ["box"]
    reference = GraspDatabase.load(bundled_database("box"))
    assert GraspDatabase.load(ok[0]["file"]).mesh_sha256 == reference.mesh_sha256


def test_precompute_rejects_an_unknown_gripper_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["precompute", "box", "--gripper", "claw", "--out", str(tmp_path)]) == 2
    assert "no gripper named 'claw'" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_precompute_takes_a_gripper_file_and_a_scale(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from graspkit.gripper import load_gripper
    from graspkit.mesh import load_mesh

    spec = dict(load_gripper("parallel").to_dict(), name="wide", max_aperture=0.2, palm_span=0.25)
    (tmp_path / "wide.json").write_text(json.dumps(spec))
    mm = tmp_path / "box_mm.stl"
    mesh = load_mesh("box").trimesh.copy()
    mesh.apply_scale(1000.0)
    mesh.export(mm)
    code = main(["precompute", str(mm), "--scale", "0.001", "--gripper", str(tmp_path / "wide.json"),
                 "--resolution", "0.02", "--out", str(tmp_path), "--json"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    db = GraspDatabase.load(tmp_path / "box_mm.gkdb")
    assert db.meta["gripper"]["name"] == "wide" and db.meta["gripper"]["max_aperture"] == 0.2
    assert db.mesh_sha256 == load_mesh(mm, scale=0.001).sha256
