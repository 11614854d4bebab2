"""Draw the U-shape's multi-fold contacts (docs/img/contacts_u_shape.png).

    .venv/bin/python scripts/plot_contacts_u_shape.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from graspkit.contacts import generate_contacts
from graspkit.mesh import load_mesh

OUT = Path(__file__).resolve().parents[1] / "docs" / "img" / "contacts_u_shape.png"


def main() -> int:
    mesh = load_mesh("u_shape")
    pairs = generate_contacts(mesh, 0.015)
    # the rays along x in the middle plane y = 0
    along_x = np.abs(pairs.points[:, 1, 0] - pairs.points[:, 0, 0]) > 1e-9
    mid = along_x & (np.abs(pairs.points[:, 0, 1]) < 1e-9)
    sel = pairs.subset(mid)
    lo, hi = mesh.bounds
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [1, 1.25]})
    # outline of the U in the x-z plane
    x0, x1, x2, x3 = -0.045, -0.025, 0.015, 0.045
    outline = np.array([[x0, 0], [x3, 0], [x3, 0.08], [x2, 0.08], [x2, 0.02], [x1, 0.02],
                        [x1, 0.08], [x0, 0.08], [x0, 0]])
    for a in (ax, bx):
        a.fill(outline[:, 0] * 1e3, outline[:, 1] * 1e3, color="0.88", ec="0.3", lw=1.2)
        a.set_aspect("equal")
        a.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    zs = np.unique(np.round(sel.points[:, 0, 2], 9))
    for z in zs:
        ax.annotate("", xy=(lo[0] * 1e3 + 100, z * 1e3), xytext=(lo[0] * 1e3 - 15, z * 1e3),
                    arrowprops={"arrowstyle": "->", "color": "tab:blue", "lw": 0.8})
    first = sel.folds[:, 0] == sel.folds[:, 1]
    ax.plot(sel.points[first, 0, 0] * 1e3, sel.points[first, 0, 2] * 1e3, ">", color="tab:green",
            ms=7, label="entry")
    ax.plot(sel.points[first, 1, 0] * 1e3, sel.points[first, 1, 2] * 1e3, "<", color="tab:red",
            ms=7, label="exit")
    ax.set_title(f"rays along x in the plane y = 0 (grid {pairs.resolution * 1e3:.0f} mm)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=8)
    ax.set_xlim(-65, 60)
    # one ray through both prongs: its three pairs (Eq. 4 with n = 2)
    z = zs[np.argmin(np.abs(zs - 0.05))]
    one = sel.subset(np.isclose(sel.points[:, 0, 2], z))
    colours = {(0, 0): "tab:green", (1, 1): "tab:orange", (0, 1): "tab:purple"}
    for k, m in sorted(map(tuple, one.folds), key=lambda f: (f[1] - f[0], f[0])):
        j = int(np.flatnonzero((one.folds[:, 0] == k) & (one.folds[:, 1] == m))[0])
        p = one.points[j] * 1e3
        y = 92.0 if (k, m) == (0, 1) else p[0, 2] + 6
        bx.plot(p[:, 0], [p[0, 2]] * 2, "o", color=colours[(k, m)], ms=6)
        bx.annotate("", xy=(p[1, 0], y), xytext=(p[0, 0], y),
                    arrowprops={"arrowstyle": "|-|", "color": colours[(k, m)], "lw": 1.6})
        bx.text(p[:, 0].mean(), y + 1.5, f"entry {k}, exit {m}: {one.width[j] * 1e3:.0f} mm",
                ha="center", va="bottom", fontsize=8, color=colours[(k, m)])
    bx.axhline(z * 1e3, color="tab:blue", lw=0.8, ls="--")
    bx.set_ylim(-5, 112)
    bx.set_xlim(-60, 60)
    bx.set_title("one ray through both prongs: 4 hits, 2 folds, 3 pairs")
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
