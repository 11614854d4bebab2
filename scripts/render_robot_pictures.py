"""Render the bundled aerial dual-arm models at ``home`` (matplotlib, no display needed).

Writes ``docs/img/aerial_dual_arm_home.png`` (both variants, perspective and side views) from the
visual meshes posed by yourdfpy's forward kinematics. Run from the repository root::

    .venv/bin/python scripts/render_robot_pictures.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import yourdfpy
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from graspkit.robot import load_robot

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "img" / "aerial_dual_arm_home.png"


def main() -> None:
    fig = plt.figure(figsize=(12, 8))
    for row, name in enumerate(("aerial_dual_arm_4dof", "aerial_dual_arm_6dof")):
        robot = load_robot(name)
        urdf = yourdfpy.URDF.load(str(robot.urdf_path))
        urdf.update_cfg({j: robot.home[robot.model.joints[robot.joint_id(j)].idx_q] for j in urdf.actuated_joint_names})
        mesh = urdf.scene.to_geometry()
        for col, (elev, azim, title) in enumerate([(18, -60, "perspective"), (0, -90, "side (x forward)")]):
            ax = fig.add_subplot(2, 2, 2 * row + col + 1, projection="3d")
            ax.add_collection3d(Poly3DCollection(mesh.vertices[mesh.faces], facecolors=(0.7, 0.72, 0.78, 1.0),
                                                 edgecolors=(0.2, 0.2, 0.2, 0.08), linewidths=0.1, shade=True))
            ax.set_xlim(-0.5, 0.5)
            ax.set_ylim(-0.5, 0.5)
            ax.set_zlim(-0.6, 0.2)
            ax.set_box_aspect((1, 1, 0.8))
            ax.view_init(elev, azim)
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_zlabel("z [m]")
            ax.set_title(f"{name} at home, {title}")
    fig.tight_layout()
    fig.savefig(OUT, dpi=90)
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
