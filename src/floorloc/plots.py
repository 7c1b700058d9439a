"""Every matplotlib import in floorloc lives here.  The library never imports this module."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from floorloc.plate.model import PlateModel  # noqa: E402


def stress_field_figure(
    model: PlateModel,
    d: np.ndarray,
    load_points: np.ndarray,
    load_forces: np.ndarray,
    readings: np.ndarray,
    path: str | Path,
    footprint: np.ndarray | None = None,
    title: str | None = None,
    resolution: int = 241,
) -> Path:
    """The paper's Fig. 3: bending stress over the plate with its sensors, supports and loads.

    d (n_dofs,) the solved displacements; load_points (P, 2) [m], load_forces (P,) [N];
    readings (S,) [N or Pa]; footprint (n, 2) [m] the robot's wheel polygon, if any.
    Colour is the von Mises stress on the top surface [kPa]; the 99th
    percentile caps the scale, since a point load's stress peak is singular.
    """
    lx, ly = model.mesh.xs[-1], model.mesh.ys[-1]
    gx, gy = np.meshgrid(np.linspace(0, lx, resolution), np.linspace(0, ly, resolution))
    sxx, syy, txy = model.stress_at(d, np.column_stack([gx.ravel(), gy.ravel()])).T
    vm = np.sqrt(sxx**2 - sxx * syy + syy**2 + 3 * txy**2).reshape(gx.shape) / 1e3
    fig, ax = plt.subplots(figsize=(7.2, 6.0))
    mesh = ax.pcolormesh(gx, gy, vm, shading="gouraud", cmap="jet", vmin=0, vmax=np.percentile(vm, 99))
    fig.colorbar(mesh, ax=ax, label="von Mises stress, top surface [kPa]", extend="max")
    w = model.deflection_at(d, np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    ax.contour(gx, gy, w * 1e6, levels=8, colors="white", linewidths=0.5, alpha=0.6)

    for s, (node, sensor) in enumerate(zip(model.sensor_nodes, model.cfg.sensors)):
        x, y = model.mesh.node_position(node)
        marker = "^" if sensor.kind == "load_cell" else "D"
        ax.plot(x, y, marker, ms=10, mfc="white", mec="black", zorder=5)
        ax.annotate(
            f"{sensor.id}\n{readings[s]:.3g} {sensor.unit}", (x, y), xytext=(7, 7), textcoords="offset points",
            fontsize=8, color="black", bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.75), zorder=6,
        )
    for node in model.support_nodes:
        x, y = model.mesh.node_position(node)
        ax.plot(x, y, "s", ms=8, mfc="black", mec="white", zorder=5)
    if footprint is not None and len(footprint) >= 3:
        poly = np.vstack([footprint, footprint[:1]])
        ax.plot(poly[:, 0], poly[:, 1], "--", color="white", lw=1.2, zorder=4)
    pts = np.asarray(load_points).reshape(-1, 2)
    ax.plot(pts[:, 0], pts[:, 1], "o", ms=9, mfc="red", mec="white", zorder=6)
    for (x, y), f in zip(pts, np.asarray(load_forces).ravel()):
        ax.annotate(f"{f:.3g} N", (x, y), xytext=(6, -12), textcoords="offset points", fontsize=8, color="white", zorder=6)

    ax.set_xlim(0, lx)
    ax.set_ylim(0, ly)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "Bending stress of the floor (white: deflection contours)")
    handles = [
        plt.Line2D([], [], ls="", marker="^", mfc="white", mec="black", label="load cell"),
        plt.Line2D([], [], ls="", marker="o", mfc="red", mec="white", label="wheel / load"),
    ]
    if len(model.support_nodes):
        handles.append(plt.Line2D([], [], ls="", marker="s", mfc="black", mec="white", label="support"))
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=len(handles), fontsize=8, frameon=False)
    fig.tight_layout()
    path = Path(path)
    # Write beside the target, then rename: a failed write leaves no partial PNG.
    tmp = path.with_name(f".{path.name}.tmp.png")
    try:
        fig.savefig(tmp, dpi=120)
        tmp.replace(path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path
