"""``graspkit score``: force closure, Ferrari–Canny ε, GWS volume and task metric of grasps."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from graspkit.errors import AssetNotFound, ConfigError


def add_parser(subparsers: Any) -> None:
    """Register the ``score`` sub-command."""
    p = subparsers.add_parser(
        "score",
        help="score grasps given as contact points and inward normals",
        description=(
            'CONTACTS.json holds {"points": [[x,y,z],...], "normals": [[...],...], "center": '
            '[x,y,z], "rho": r} with INWARD unit normals, or a list of such grasps. An optional '
            '"mass" [kg] per grasp sets the aerial task set of the task metric (else --mass).'
        ),
    )
    p.add_argument("contacts", metavar="CONTACTS.json", help="grasp file (object or list)")
    p.add_argument("--mu", type=float, default=0.5, help="Coulomb friction (default 0.5)")
    p.add_argument("--edges", type=int, default=8, help="friction-cone edges (default 8)")
    p.add_argument("--soft", type=float, default=0.0, metavar="MU_S",
                   help="soft-finger torsional friction [m] (default 0: hard fingers)")  # fmt: skip
    p.add_argument("--mass", type=float, default=1.0,
                   help="object mass [kg] for the task set when a grasp has none (default 1)")  # fmt: skip
    p.add_argument("--json", action="store_true", help='print {"grasps": [...], "seconds": s}')
    p.set_defaults(func=run)


def _load(path: str) -> list[dict[str, Any]]:
    file = Path(path)
    if not file.is_file():
        raise AssetNotFound(path, "contacts file")
    try:
        data = json.loads(file.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(path, f"not valid JSON: {exc}") from exc
    grasps = data if isinstance(data, list) else [data]
    for i, g in enumerate(grasps):
        if not isinstance(g, dict):
            raise ConfigError(f"{path}[{i}]", "each grasp must be a JSON object")
        missing = [key for key in ("points", "normals", "center", "rho") if key not in g]
        if missing:
            raise ConfigError(f"{path}[{i}]", f"missing keys {missing}")
    return grasps


def run(args: argparse.Namespace) -> int:
    """Score every grasp of the file and print one line (or one JSON object) per grasp."""
    import numpy as np

    from graspkit.quality import QualityConfig, aerial_task_wrenches, evaluate_grasps

    grasps = _load(args.contacts)
    config = QualityConfig(mu=args.mu, edges=args.edges, soft_mu=args.soft)
    arrays = []
    for i, g in enumerate(grasps):
        try:
            pts = np.asarray(g["points"], dtype=float).reshape(-1, 3)
            nrm = np.asarray(g["normals"], dtype=float).reshape(-1, 3)
            ctr = np.asarray(g["center"], dtype=float).reshape(3)
            rho = float(g["rho"])
            mass = float(g.get("mass", args.mass))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{args.contacts}[{i}]", f"bad numbers: {exc}") from exc
        arrays.append((pts, nrm, ctr, rho, mass))
    results: list[dict[str, Any]] = [{} for _ in grasps]
    # compile (or load from numba's cache) outside the timed part: "seconds" is scoring only
    warm = np.array([[[0.05, 0, 0], [-0.05, 0, 0], [0, 0.05, 0], [0, -0.05, 0]]])
    evaluate_grasps(warm, -warm / 0.05, np.zeros(3), 0.05, config, mass=1.0)
    start = time.perf_counter()
    # grasps sharing a contact count and an object are scored in one batch
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, (pts, _, ctr, rho, mass) in enumerate(arrays):
        groups.setdefault((len(pts), *ctr.tolist(), rho, mass), []).append(i)
    for key, idx in groups.items():
        _, cx, cy, cz, rho, mass = key
        center = np.array([cx, cy, cz])
        task = aerial_task_wrenches(mass, center, rho)
        q = evaluate_grasps(
            np.stack([arrays[i][0] for i in idx]),
            np.stack([arrays[i][1] for i in idx]),
            center, rho, config, task=task,
        )  # fmt: skip
        for j, i in enumerate(idx):
            results[i] = {
                "force_closure": bool(q.force_closure[j]),
                "ferrari_canny": float(q.ferrari_canny[j]),
                "volume": float(q.volume[j]),
                "task": float(q.task[j]),
            }
    seconds = time.perf_counter() - start
    if args.json:
        print(json.dumps({"grasps": results, "seconds": seconds}))
        return 0
    print(f"{'grasp':>5}  {'force_closure':>13}  {'ferrari_canny':>13}  {'volume':>11}  {'task':>11}")
    for i, r in enumerate(results):
        print(f"{i:>5}  {r['force_closure']!s:>13}  {r['ferrari_canny']:>13.6g}"
              f"  {r['volume']:>11.4g}  {r['task']:>11.4g}")  # fmt: skip
    print(f"scored {len(results)} grasps in {seconds * 1e3:.2f} ms")
    return 0
