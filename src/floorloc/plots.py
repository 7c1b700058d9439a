"""Every matplotlib import in floorloc lives here.  The library never imports this module.

Figures are ``matplotlib.figure.Figure`` objects, not pyplot's: no global figure list to close, and no
backend chosen at import (a notebook that imports floorloc keeps its own).
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from floorloc.io.files import write_with
from floorloc.plate.model import PlateModel

#: One colour per method and per kind of line, the same in every figure (demo, localize, evaluate).
COLOURS = {
    "truth": "black",
    "pf": "tab:blue",
    "pf-paper": "tab:orange",
    "ekf": "tab:green",
    "dead-reckoning": "tab:brown",
    "cop": "tab:purple",
    "estimate": "tab:red",  # one estimate of unnamed method (evaluate --plot)
    "bound": "0.4",  # the PCRB, dashed
}
_SPARE = ("tab:pink", "tab:olive", "tab:cyan", "tab:gray")  # names outside COLOURS, by a stable hash


def colour(name: str) -> str:
    """The colour of a method or line kind in every figure.

    A label such as ``"pf (zoom +-2 cm)"`` takes its first word's colour; any
    other name a fixed spare colour (the same in every run and figure).
    """
    if name in COLOURS:
        return COLOURS[name]
    head = name.split(maxsplit=1)[0] if name.strip() else name
    if head in COLOURS:
        return COLOURS[head]
    return _SPARE[zlib.crc32(name.encode()) % len(_SPARE)]


def _legend_beside(ax, **kw):
    """The axes' legend to their right, outside the plate, so it never hides a sensor."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8, **kw)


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
    fig = Figure(figsize=(7.2, 6.0))
    ax = fig.subplots()
    mesh = ax.pcolormesh(gx, gy, vm, shading="gouraud", cmap="jet", vmin=0, vmax=np.percentile(vm, 99))
    fig.colorbar(mesh, ax=ax, label="von Mises stress, top surface [kPa]", extend="max")
    w = model.deflection_at(d, np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    ax.contour(gx, gy, w * 1e6, levels=8, colors="white", linewidths=0.5, alpha=0.6)

    for s, (node, sensor) in enumerate(zip(model.sensor_nodes, model.cfg.sensors)):
        x, y = model.mesh.node_position(node)
        marker = "^" if sensor.kind == "load_cell" else "D"
        ax.plot(x, y, marker, ms=10, mfc="white", mec="black", zorder=5)
        ax.annotate(
            f"{sensor.id}\n{readings[s]:.3g} {sensor.unit}",
            (x, y),
            xytext=(7, 7),
            textcoords="offset points",
            fontsize=8,
            color="black",
            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "alpha": 0.75},
            zorder=6,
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
        ax.annotate(
            f"{f:.3g} N", (x, y), xytext=(6, -12), textcoords="offset points", fontsize=8, color="white", zorder=6
        )

    ax.set_xlim(0, lx)
    ax.set_ylim(0, ly)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "Bending stress of the floor (white: deflection contours)")
    handles = [
        Line2D([], [], ls="", marker="^", mfc="white", mec="black", label="load cell"),
        Line2D([], [], ls="", marker="o", mfc="red", mec="white", label="wheel / load"),
    ]
    if len(model.support_nodes):
        handles.append(Line2D([], [], ls="", marker="s", mfc="black", mec="white", label="support"))
    ax.legend(
        handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=len(handles), fontsize=8, frameon=False
    )
    fig.tight_layout()
    return _save(fig, path)


def _plate_axes(ax, cfg, title):
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    if cfg is None:  # a recorded run scored without its floor: just the trajectories
        return
    lx, ly = cfg.extent
    ax.add_patch(Rectangle((0, 0), lx, ly, fill=False, color="0.5", lw=1))
    cells = np.array([s.position for s in cfg.sensors])
    ax.plot(cells[:, 0], cells[:, 1], "^", ms=7, mfc="white", mec="black", ls="")
    ax.set_xlim(-0.02 * lx, 1.02 * lx)
    ax.set_ylim(-0.02 * ly, 1.02 * ly)


def _save(fig: Figure, path) -> Path:
    """Write the figure as PNG to ``path`` through ``floorloc.io.files.write_with`` (a temporary file renamed
    into place: a failed write leaves no PNG, and the message is one line), or into a binary file object
    (an ``io.BytesIO``: the caller writes the bytes later)."""
    if hasattr(path, "write"):
        fig.savefig(path, format="png", dpi=110)
        return path
    write_with(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    return Path(path)


def particle_clouds_figure(cfg, t, truth, rows: dict, path) -> Path:
    """The paper's Fig. 4: particles and estimate at several iterations, one row per filter.

    t (T,) [s]; truth (T, 3) [m, m, rad]; rows: label -> (snapshots {frame: (N, D)}, estimates (T, 3),
    zoom [m] or None), snapshots as ``localization.localize`` keeps them: the key -1
    (``localization.START``) is the start cloud, drawn before frame 0's update, and is the first panel.
    With a zoom the panel shows +-zoom around the truth instead of the whole plate.
    """
    frames = sorted({k for snaps, _, _ in rows.values() for k in snaps})
    fig = Figure(figsize=(3.0 * len(frames), 3.3 * len(rows) + 0.5), layout="constrained")
    axes = fig.subplots(len(rows), len(frames), squeeze=False)
    for r, (label, (snaps, est, zoom)) in enumerate(rows.items()):
        c_method = colour(label)
        for c, k in enumerate(frames):
            ax = axes[r, c]
            start = k < 0  # the start cloud: before any update, no estimate yet
            i = 0 if start else k
            if start:
                n = len(snaps[k]) if k in snaps else 0
                head = f"{label}: start\n(before iteration 0, {n} particles shown)"
            else:
                distinct = len(np.unique(snaps[k][:, :3], axis=0)) if k in snaps else 0
                head = f"{label}: iteration {k}\n(t = {t[k]:.2f} s, {distinct} distinct shown)"
            _plate_axes(ax, cfg, head)
            if k in snaps:
                p = snaps[k]
                # Above the estimate's cross: a converged cloud is smaller than the cross.
                ax.plot(p[:, 0], p[:, 1], "o", ms=2.5, color=c_method, alpha=0.3, mew=0, zorder=6)
            ax.quiver(
                truth[i, 0],
                truth[i, 1],
                np.cos(truth[i, 2]),
                np.sin(truth[i, 2]),
                color=colour("truth"),
                scale=12 if zoom is None else 6,
                width=0.01,
                zorder=4,
            )
            if not start:
                ax.plot(est[k, 0], est[k, 1], "X", ms=9, mfc=c_method, mec="black", mew=0.8, zorder=5)
            if zoom is not None:
                ax.set_xlim(truth[i, 0] - zoom, truth[i, 0] + zoom)
                ax.set_ylim(truth[i, 1] - zoom, truth[i, 1] + zoom)
                ax.tick_params(labelsize=6)
    handles = [Line2D([], [], color=colour("truth"), marker=">", lw=1.5, label="truth (pose, heading)")]
    handles.append(Line2D([], [], ls="", marker="^", mfc="white", mec="black", label="load cell"))
    for label in rows:
        method = label.split(" (", 1)[0]
        dots = Line2D([], [], ls="", marker="o", color=colour(label), alpha=0.6, label=f"{method} particles")
        handles.append(dots)
        handles.append(
            Line2D([], [], ls="", marker="X", ms=9, mfc=colour(label), mec="black", label=f"{method} estimate")
        )
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle("Particle clouds from the start over the iterations (the paper's Fig. 4)")
    return _save(fig, path)


def trajectory_figure(cfg, truth, estimates: dict, path) -> Path:
    """The paper's Fig. 5: true against estimated trajectory; estimates: method -> (T, 3)."""
    fig = Figure(figsize=(7.8, 6.0))
    ax = fig.subplots()
    _plate_axes(ax, cfg, "True and estimated trajectory (the paper's Figs. 5 and 8)")
    ax.plot(truth[:, 0], truth[:, 1], "-", color=colour("truth"), lw=2.5, label="truth")
    for name, est in estimates.items():
        ax.plot(est[:, 0], est[:, 1], "-", color=colour(name), lw=1, label=name)
    _legend_beside(ax)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    return _save(fig, path)


def error_figure(t, errors: dict, path, bound=None) -> Path:
    """The paper's Fig. 6: position error over time per method [m -> mm, log scale]; bound (T,) the PCRB."""
    fig = Figure(figsize=(8.6, 4.2))
    ax = fig.subplots()
    for name, err in errors.items():
        ax.semilogy(t, np.maximum(err, 1e-6) * 1e3, color=colour(name), lw=1, label=name)
    if bound is not None:
        ax.semilogy(t, bound * 1e3, "--", color=colour("bound"), lw=1.2, label="PCRB (position)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [mm]")
    ax.set_title("Position error over time (the paper's Figs. 6 and 9)")
    ax.grid(True, which="both", alpha=0.3)
    _legend_beside(ax)
    fig.tight_layout()
    return _save(fig, path)


def pedestal_figure(cfg, load_points, load_forces, readings, path, footprint=None) -> Path:
    """A floor of many panels: each panel's top-surface von Mises stress map in its square [kPa] (the 99th
    percentile caps the scale), panels (seams dashed), every load cell coloured by its reading [N], the loads
    and the robot's footprint.

    load_points (P, 2) [m], load_forces (P,) [N], readings (S,) [N].
    """
    from floorloc.plate.tiled.direct import floor_stress_maps

    nx, ny = cfg.floor.panels
    lx, ly = cfg.plate.size
    fig = Figure(figsize=(8.4, 6.0))
    ax = fig.subplots()
    maps = floor_stress_maps(cfg, np.asarray(load_points).reshape(-1, 2), np.asarray(load_forces).ravel())
    top_vm = max(float(np.percentile(np.concatenate([vm.ravel() for _, _, vm in maps]), 99)) / 1e3, 1e-12)
    for gx, gy, vm in maps:
        mesh = ax.pcolormesh(gx, gy, vm / 1e3, shading="gouraud", cmap="jet", vmin=0, vmax=top_vm)
    fig.colorbar(mesh, ax=ax, label="von Mises stress, top surface [kPa]", extend="max")
    for i in range(nx + 1):
        ax.plot([i * lx, i * lx], [0, ny * ly], "--", color="0.6", lw=0.8)
    for j in range(ny + 1):
        ax.plot([0, nx * lx], [j * ly, j * ly], "--", color="0.6", lw=0.8)
    pos = np.array([s.position for s in cfg.sensors])
    r = np.asarray(readings, dtype=float)
    top = max(float(np.abs(r).max()), 1e-12)
    sc = ax.scatter(pos[:, 0], pos[:, 1], c=r, cmap="coolwarm", vmin=-top, vmax=top, marker="^", s=80, ec="k")
    sc.set_zorder(5)
    fig.colorbar(sc, ax=ax, label="pedestal load cell reading [N]")
    ax.plot(np.asarray(load_points)[:, 0], np.asarray(load_points)[:, 1], "o", ms=5, mfc="red", mec="white")
    if footprint is not None:
        fp = np.vstack([footprint, footprint[:1]])
        ax.plot(fp[:, 0], fp[:, 1], "--", color="white", lw=1.2)
    ax.set_aspect("equal")
    total = np.sum(load_forces)
    ax.set_title(f"{nx} x {ny} panels: stress per panel, pedestal readings, load {total:.3g} N", fontsize=9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    return _save(fig, path)


def _sensors_and_supports(ax, cfg) -> None:
    """The floor's outline, load cells (triangles), stress sensors (diamonds) and plain supports (squares)."""
    lx, ly = cfg.extent
    ax.add_patch(Rectangle((0, 0), lx, ly, fill=False, color="0.3", lw=1))
    for kind, marker in (("load_cell", "^"), ("stress", "D")):
        pts = np.array([s.position for s in cfg.sensors if s.kind == kind]).reshape(-1, 2)
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], marker, ms=7, mfc="white", mec="black", ls="", label=kind.replace("_", " "))
    sup = np.array([s.position for s in cfg.supports]).reshape(-1, 2)
    if len(sup):
        ax.plot(sup[:, 0], sup[:, 1], "s", ms=6, mfc="0.6", mec="black", ls="", label="support")
    ax.set_aspect("equal")
    ax.set_xlim(-0.02 * lx, 1.02 * lx)
    ax.set_ylim(-0.02 * ly, 1.02 * ly)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def bound_map_figure(cfg, bmap, path) -> Path:
    """The two maps of ``floorloc.design.bounds.BoundMap``: the single-frame position bound (mean over
    headings) [mm] and the ambiguity (smallest chi^2 to a pose >= 5 cm or 10 degrees away, log scale), with
    the floor's sensors and supports; white where the robot does not fit."""
    from matplotlib.colors import LogNorm

    s = bmap.summary()
    fig = Figure(figsize=(11.0, 4.8))
    axes = fig.subplots(1, 2)
    m = axes[0].pcolormesh(bmap.xs, bmap.ys, s["position_mean"] * 1e3, shading="nearest", cmap="viridis")
    fig.colorbar(m, ax=axes[0], label="position bound, mean over headings [mm]")
    amb = s["ambiguity_min"]
    finite = amb[np.isfinite(amb) & (amb > 0)]
    norm = LogNorm(vmin=max(finite.min(), 1e-3), vmax=finite.max()) if finite.size else None
    m = axes[1].pcolormesh(bmap.xs, bmap.ys, np.where(amb > 0, amb, np.nan), shading="nearest", cmap="magma", norm=norm)
    fig.colorbar(m, ax=axes[1], label="ambiguity: smallest chi^2 to another pose")
    twin = " (half-turn twin left out)" if bmap.symmetric else ""
    for ax, title in zip(axes, ("single-frame position bound", "ambiguity" + twin)):
        _sensors_and_supports(ax, cfg)
        ax.set_title(title, fontsize=9)
    axes[1].legend(loc="lower right", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    return _save(fig, path)


def design_figure(
    cfg, chosen: np.ndarray, candidates: np.ndarray, others: dict, path, figures: dict | None = None, title: str = ""
) -> Path:
    """A designed layout: candidates (C, 2) [m] as dots, the chosen cells (N, 2) as triangles, and the
    layouts compared with it (``others``: label -> (K, 2) positions) as hollow markers.

    figures: label ("chosen" or a key of others) -> (design bound [m], admissible): the bound is written in
    the legend, and a layout that is not admissible is drawn dashed, crossed and marked so; title: what
    was designed (the figure's title says what the bound is).
    """
    figures = figures or {}

    def label(name: str) -> str:
        if name not in figures:
            return name
        bound, ok = figures[name]
        return f"{name}: {bound * 1e3:.4f} mm" + ("" if ok else ", NOT admissible")

    def bad(name: str) -> bool:
        return name in figures and not figures[name][1]

    fig = Figure(figsize=(9.6, 6.0), layout="constrained")
    ax = fig.subplots()
    lx, ly = cfg.extent
    ax.add_patch(Rectangle((0, 0), lx, ly, fill=False, color="0.3", lw=1))
    ax.plot(candidates[:, 0], candidates[:, 1], ".", ms=2, color="0.7", ls="", label="candidates")
    for (name, pts), marker, c in zip(
        others.items(), ("o", "s", "D", "v"), ("0.3", "tab:blue", "tab:cyan", "tab:olive")
    ):
        pts = np.asarray(pts).reshape(-1, 2)
        style = {"ls": "", "mfc": "none", "mec": c, "ms": 10}
        if bad(name):
            style["mew"] = 0.8
            ax.plot(pts[:, 0], pts[:, 1], "x", ms=6, color=c, ls="")
        ax.plot(pts[:, 0], pts[:, 1], marker, label=label(name), **style)
    ax.plot(chosen[:, 0], chosen[:, 1], "^", ms=9, color="tab:red" if not bad("chosen") else "0.5", ls="",
            label=label("chosen"))  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlim(-0.02 * lx, 1.02 * lx)
    ax.set_ylim(-0.02 * ly, 1.02 * ly)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    head = f"{title}: " if title else ""
    ax.set_title(
        f"{head}layouts and their design bound (mean single-frame position bound)\n"
        "admissible: every cell in compression and within capacity at every reachable pose; x: not admissible",
        fontsize=8,
    )
    _legend_beside(ax)
    return _save(fig, path)


def cell_count_figure(counts, bounds: dict, path) -> Path:
    """Design bound [mm] against the number of load cells, one line per layout family (label -> (K,) [m],
    NaN where the family has no admissible layout)."""
    fig = Figure(figsize=(6.0, 4.2))
    ax = fig.subplots()
    for (label, b), c in zip(bounds.items(), ("tab:red", "0.35", "tab:cyan", "tab:olive")):
        ax.plot(counts, np.asarray(b) * 1e3, "o-", label=label, color=c)
    ax.set_xlabel("load cells")
    ax.set_ylabel("design bound [mm]")
    ax.set_title("mean single-frame position bound over reachable poses (admissible layouts)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


#: One colour per robot of several, in config order (the methods' colours are for one robot's estimates).
ROBOT_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:cyan", "tab:olive")


def multi_robot_figure(cfg, truths: dict, estimates: dict, masses: dict, path, changes: dict | None = None) -> Path:
    """Several robots on one floor: every robot's true and estimated track over the floor (panel seams dashed,
    load cells), and each robot's estimated total mass over time against the truth.

    truths, estimates: id -> (t (T,) [s], poses (T, 3) [m, m, rad]); masses: id -> ((t, true mass (T,) [kg]),
    (t, estimate (T,) [kg], std (T,) [kg] or None)), either None when not known; changes: id -> the times [s]
    of its payload changes (marked).
    """
    fig = Figure(figsize=(12.0, 5.2), layout="constrained")
    ax, axm = fig.subplots(1, 2, width_ratios=[1.2, 1.0])
    _plate_axes(ax, cfg, "Several robots: true (thick) and estimated (thin) tracks")
    if cfg is not None and cfg.floor is not None:
        (nx, ny), (px, py) = cfg.floor.panels, cfg.plate.size
        for i in range(1, nx):
            ax.plot([i * px, i * px], [0, ny * py], "--", color="0.75", lw=0.7, zorder=0)
        for j in range(1, ny):
            ax.plot([0, nx * px], [j * py, j * py], "--", color="0.75", lw=0.7, zorder=0)
    for k, rid in enumerate(truths):
        c = ROBOT_COLOURS[k % len(ROBOT_COLOURS)]
        truth, est = truths[rid][1], estimates[rid][1]
        ax.plot(truth[:, 0], truth[:, 1], "-", color=c, lw=3.0, alpha=0.35, label=f"{rid} truth")
        ax.plot(est[:, 0], est[:, 1], "-", color=c, lw=1.0, label=f"{rid} estimate")
        ax.plot(truth[0, 0], truth[0, 1], "o", color=c, ms=6, mec="black")
        true_m, est_m = masses.get(rid, (None, None))
        if true_m is not None:
            axm.plot(true_m[0], true_m[1], "--", color=c, lw=1.5, label=f"{rid} true")
        if est_m is not None:
            t_e, m_e, std = (None if a is None else np.asarray(a, dtype=float) for a in est_m)
            axm.plot(t_e, m_e, "-", color=c, lw=1.0, label=f"{rid} estimate")
            if std is not None:
                axm.fill_between(t_e, m_e - 2 * std, m_e + 2 * std, color=c, alpha=0.2, lw=0)
        for when in (changes or {}).get(rid, ()):
            axm.axvline(when, color=c, lw=0.6, ls=":")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    _legend_beside(ax)
    axm.set_xlabel("t [s]")
    axm.set_ylabel("total mass [kg] (band: ±2 std)")
    axm.set_title("Each robot's mass, weighed by the floor", fontsize=9)
    axm.ticklabel_format(axis="y", useOffset=False)  # a known mass is a flat line at its kg, not 1e-11 + 10
    axm.grid(True, alpha=0.3)
    axm.legend(fontsize=8)
    return _save(fig, path)
