"""Grasp database speed: save/load of a 1,000,000-candidate file, and precompute throughput.

Usage: ``python benchmarks/bench_database.py [--candidates 1000000] [--skip-precompute]``

The machine is shared and noisy, so every figure is printed next to a reference measured in the
same run: saving is compared with writing the same bytes with ``np.tofile`` + fsync (the disk's
floor), loading with reading them back with ``np.fromfile`` (a copy; the database maps instead).
Targets (issue 5): load <= 50 ms memory-mapped, save <= 300 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from graspkit.assets import list_objects
from graspkit.database import GraspDatabase
from graspkit.database import format as fmt
from graspkit.transforms import make_transform


def synthetic(n_candidates: int, n_roll: int = 8, seed: int = 0) -> GraspDatabase:
    """A database of the given size with well-formed (not physical) contents."""
    rng = np.random.default_rng(seed)
    n_pairs = max(1, n_candidates // n_roll)
    n = n_candidates
    columns = {
        "mesh/vertices": rng.normal(size=(3000, 3)),
        "mesh/faces": rng.integers(0, 3000, (6000, 3)),
        "pairs/points": rng.normal(size=(n_pairs, 2, 3)),
        "pairs/normals": rng.normal(size=(n_pairs, 2, 3)),
        "pairs/width": rng.random(n_pairs),
        "pairs/ray_index": np.arange(n_pairs),
        "pairs/folds": np.zeros((n_pairs, 2), dtype=np.int64),
        "candidates/T_object_tcp": make_transform(np.broadcast_to(np.eye(3), (n, 3, 3)), rng.normal(size=(n, 3))),
        "candidates/width": rng.random(n),
        "candidates/pair_index": np.repeat(np.arange(n_pairs), n_roll)[:n],
        "candidates/roll": rng.random(n),
        "candidates/points": rng.normal(size=(n, 2, 3)),
        "candidates/normals": rng.normal(size=(n, 2, 3)),
        "quality/force_closure": rng.random(n) < 0.7,
        "quality/ferrari_canny": rng.random(n),
        "quality/volume": rng.random(n),
        "quality/task": rng.random(n),
    }
    fc = int(columns["quality/force_closure"].sum())
    meta = {"mesh_sha256": "0" * 64, "mesh_name": "synthetic",
            "counts": {"pairs": n_pairs, "candidates": n, "force_closure": fc}}  # fmt: skip
    return GraspDatabase(meta, columns)


def _median(f, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_save_load(n: int, folder: Path, repeat: int = 5) -> dict[str, float]:
    db = synthetic(n)
    path = folder / "bench.gkdb"
    raw = folder / "raw.bin"
    blob = np.frombuffer(db.to_bytes(), np.uint8)
    db.save(path)  # warm the page cache and the allocator once

    def raw_write() -> None:
        with open(raw, "wb") as f:
            blob.tofile(f)
            f.flush()
            os.fsync(f.fileno())

    raw_write()
    out = {
        "candidates": n,
        "file_mb": path.stat().st_size / 1e6,
        "save_s": _median(lambda: db.save(path), repeat),
        "raw_write_fsync_s": _median(raw_write, repeat),
        "load_s": _median(lambda: GraspDatabase.load(path), repeat),
        "load_no_verify_s": _median(lambda: GraspDatabase.load(path, verify=False), repeat),
        "raw_read_copy_s": _median(lambda: np.fromfile(raw, np.uint8), repeat),
        "checksum_s": _median(lambda: fmt.checksum(blob), repeat),
    }

    def first_use() -> None:
        loaded = GraspDatabase.load(path)
        loaded.candidates, loaded.quality, loaded.pairs  # noqa: B018 (builds the objects)

    out["load_and_objects_s"] = _median(first_use, repeat)
    loaded = GraspDatabase.load(path)
    T = make_transform(np.eye(3), [0.1, 0.2, 0.3])
    out["top_100_s"] = _median(lambda: loaded.top(100), repeat)
    out["transformed_s"] = _median(lambda: loaded.transformed(T), 3)
    return out


def bench_precompute(folder: Path, jobs: int, resolution: float) -> dict[str, float]:
    """One ``graspkit precompute`` process over every bundled object (wall time includes the
    interpreter start, imports and, per worker, the first quality call)."""
    objects = list_objects()
    cmd = [sys.executable, "-m", "graspkit", "precompute", *objects, "--out", str(folder / f"j{jobs}"),
           "--jobs", str(jobs), "--resolution", str(resolution), "--json"]  # fmt: skip
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if proc.returncode not in (0, 1):  # 1 = some object failed, still counted below
        raise RuntimeError(f"precompute exited {proc.returncode}: {proc.stderr[-2000:]}")
    summary = json.loads(proc.stdout)
    done = len(objects) - summary["failed"]
    work = sum(r["seconds"] or 0.0 for r in summary["objects"])
    return {"objects": len(objects), "wall_s": wall, "objects_per_min": 60 * done / wall,
            "work_s": work, "failed": summary["failed"]}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", type=int, default=1_000_000)
    parser.add_argument("--skip-precompute", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as tmp:  # the disk under test, not a tmpfs
        folder = Path(tmp)
        r = bench_save_load(args.candidates, folder)
        print(f"database of {r['candidates']:,} candidates, {r['file_mb']:.1f} MB (median of 5)")
        print(f"  save (atomic, fsync)     {1e3 * r['save_s']:8.1f} ms   target <= 300 ms   "
              f"{r['save_s'] / r['raw_write_fsync_s']:.2f}x np.tofile+fsync ({1e3 * r['raw_write_fsync_s']:.1f} ms)")  # fmt: skip
        print(f"  load (mmap, verified)    {1e3 * r['load_s']:8.1f} ms   target <=  50 ms   "
              f"{r['load_s'] / r['raw_read_copy_s']:.2f}x np.fromfile ({1e3 * r['raw_read_copy_s']:.1f} ms)")  # fmt: skip
        print(f"  load without checksums   {1e3 * r['load_no_verify_s']:8.2f} ms")
        print(f"  XXH3-64 of the file      {1e3 * r['checksum_s']:8.1f} ms")
        print(f"  load + pairs/candidates/quality objects {1e3 * r['load_and_objects_s']:.1f} ms")
        print(f"  top(100)                 {1e3 * r['top_100_s']:8.1f} ms")
        print(f"  transformed(T)           {1e3 * r['transformed_s']:8.1f} ms")
        if not args.skip_precompute:
            bench_precompute(folder, 1, 0.015)  # warm-up: numba's on-disk JIT cache, imports
            for resolution in (0.015, 0.005):
                runs = {jobs: bench_precompute(folder, jobs, resolution) for jobs in (1, 2)}
                for jobs, p in runs.items():
                    print(f"precompute {p['objects']} bundled objects at {1e3 * resolution:.0f} mm, --jobs {jobs}: "
                          f"{p['wall_s']:.2f} s wall, {p['objects_per_min']:.1f} objects/min, "
                          f"{p['work_s']:.2f} s of per-object work (failed {p['failed']})")  # fmt: skip
                ratio = runs[2]["objects_per_min"] / runs[1]["objects_per_min"]
                print(f"  --jobs 2 / --jobs 1 throughput at {1e3 * resolution:.0f} mm: {ratio:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
