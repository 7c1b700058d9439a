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
    return _looked_up(COLOURS, _SPARE, name)


def _looked_up(table: dict, spare: tuple, name: str):
    """``table``'s entry for ``name`` or for its first word, else a spare one fixed by the name's CRC."""
    if name in table:
        return table[name]
    head = name.split(maxsplit=1)[0] if name.strip() else name
    if head in table:
        return table[head]
    return spare[zlib.crc32(name.encode()) % len(spare)]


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


#: One line style and marker per method and kind of line, the same in the trajectory and error figures: a
#: converged filter's estimate lies on the truth within a pixel at the floor's scale, so colour alone cannot
#: tell the lines apart.
STYLES = {
    "truth": ("-", ""),
    "pf": ("-", "o"),
    "pf-paper": ("--", "s"),
    "ekf": ("-.", "^"),
    "dead-reckoning": (":", "v"),
    "cop": ((0, (5, 1.5, 1, 1.5, 1, 1.5)), "D"),
    "estimate": ("--", "o"),
    "bound": ("--", ""),
}
_SPARE_STYLES = (((0, (3, 1, 1, 1)), "P"), ((0, (1, 1)), "*"), ((0, (8, 2)), "h"), ((0, (4, 1, 4, 3)), "X"))


def style(name: str) -> tuple:
    """(line style, marker) of a method or line kind in every figure, looked up like ``colour``."""
    return _looked_up(STYLES, _SPARE_STYLES, name)


_SMALLEST_WINDOW = 1e-4  # m: a zoom's least half-width, where a collapsed cloud is one point
_INSET_BELOW = 0.1  # a plate panel gets an inset when its cloud and truth span less than this fraction of it


def _cloud_window(p_xy, est_xy, origin, largest: float) -> float:
    """The half-width [m] of a square zoom around ``origin`` (2,) [m] holding 99 % of the particles p_xy (N, 2)
    [m] (or None) and the estimate est_xy (2,) [m] (or None), with a margin: the cloud fills the window rather
    than hiding under the estimate's marker.  At most ``largest`` [m] (a wide cloud shows its middle), unless
    the estimate or the cloud's median lies farther: those are always in view.  At least 0.1 mm."""
    reach, centres = [], []
    if p_xy is not None and len(p_xy):
        reach.append(float(np.quantile(np.abs(p_xy - origin).max(axis=1), 0.99)))
        centres.append(float(np.abs(np.median(p_xy, axis=0) - origin).max()))
    if est_xy is not None:
        centres.append(float(np.abs(est_xy - origin).max()))
    half = min(1.3 * max(reach + centres, default=0.0), largest)
    return max(half, 1.15 * max(centres, default=0.0), _SMALLEST_WINDOW)


def _free_spot(ax, cfg, avoid) -> tuple[float, float]:
    """The lower-left corner (axes fraction) of a square inset of side ``_INSET`` in a plate panel that
    covers the fewest load cells and points of ``avoid`` (each (2,) [m]), and of those the one farthest from
    the first of them (the truth)."""
    (x_lo, x_hi), (y_lo, y_hi) = ax.get_xlim(), ax.get_ylim()
    pts = np.array([s.position for s in cfg.sensors] + [np.asarray(a, dtype=float) for a in avoid])
    frac = (pts - [x_lo, y_lo]) / [x_hi - x_lo, y_hi - y_lo]
    weight = np.r_[np.ones(len(cfg.sensors)), np.full(len(avoid), 10.0)]  # the cloud's place above all
    best = None
    for x0 in np.arange(0.02, 0.99 - _INSET, 0.02):
        for y0 in np.arange(0.02, 0.99 - _INSET, 0.02):
            inside = np.all((frac > [x0 - 0.025, y0 - 0.025]) & (frac < [x0 + _INSET + 0.025, y0 + _INSET + 0.025]), 1)
            key = (float(weight[inside].sum()), -float(np.hypot(*(frac[len(cfg.sensors)] - (x0, y0) - _INSET / 2))))
            if best is None or key < best[0]:
                best = (key, (float(x0), float(y0)))
    return best[1]


_INSET = 0.3  # side of a plate panel's zoomed inset, as a fraction of the panel


def _zoomed_cloud(ax, p, est_xy, pose, half: float, c_method: str, fontsize: float = 8, marker: float = 9) -> None:
    """Particles p (N, D) [m] (or None), the estimate est_xy (2,) [m] (or None) and the true pose (3,)
    [m, m, rad] in a square of +-half [m] around the truth, drawn in mm from it."""
    o = np.asarray(pose[:2], dtype=float)
    if p is not None:
        q = (np.asarray(p)[:, :2] - o) * 1e3
        ax.plot(q[:, 0], q[:, 1], "o", ms=2.5, color=c_method, alpha=0.3, mew=0, zorder=6, gid="particles")
    ax.quiver(0, 0, np.cos(pose[2]), np.sin(pose[2]), color=colour("truth"), scale=6, width=0.012, zorder=6.5)
    if est_xy is not None:
        e = (np.asarray(est_xy) - o) * 1e3
        ax.plot(e[0], e[1], "X", ms=marker, mfc="none", mec="black", mew=1.0, zorder=7, gid="estimate")
    w = half * 1e3
    ax.set_xlim(-w, w)
    ax.set_ylim(-w, w)
    ax.set_aspect("equal")
    ax.set_xlabel("x − x_true [mm]", fontsize=fontsize)
    ax.set_ylabel("y − y_true [mm]", fontsize=fontsize)
    ax.tick_params(labelsize=fontsize - 2)


def particle_clouds_figure(cfg, t, truth, rows: dict, path) -> Path:
    """The paper's Fig. 4: particles and estimate at several iterations, one row per filter.

    t (T,) [s]; truth (T, 3) [m, m, rad]; rows: label -> (snapshots {frame: (N, D)}, estimates (T, 3),
    zoom [m] or None), snapshots as ``localization.localize`` keeps them: the key -1
    (``localization.START``) is the start cloud, drawn before frame 0's update, and is the first panel.
    Without a zoom a panel shows the whole plate [m], and where the cloud has shrunk to a speck an inset
    shows it around the truth [mm].  With a zoom a panel shows a square around the truth [mm] just large
    enough for 99 % of the cloud and the estimate, at most +-zoom: a converged cloud is a fraction of a
    millimetre across, and a fixed window would show only the estimate's marker.
    """
    frames = sorted({k for snaps, _, _ in rows.values() for k in snaps})
    fig = Figure(figsize=(3.2 * len(frames), 3.6 * len(rows) + 0.5), layout="constrained")
    axes = fig.subplots(len(rows), len(frames), squeeze=False)
    for r, (label, (snaps, est, zoom)) in enumerate(rows.items()):
        c_method = colour(label)
        for c, k in enumerate(frames):
            ax = axes[r, c]
            start = k < 0  # the start cloud: before any update, no estimate yet
            i = 0 if start else k
            p = snaps.get(k)
            est_xy = None if start else est[k, :2]
            if start:
                n = len(p) if p is not None else 0
                head = f"{label}: start\n(before iteration 0, {n} particles shown)"
            else:
                distinct = len(np.unique(p[:, :3], axis=0)) if p is not None else 0
                head = f"{label}: iteration {k}\n(t = {t[k]:.2f} s, {distinct} distinct shown)"
            if zoom is not None:
                half = _cloud_window(None if p is None else p[:, :2], est_xy, truth[i, :2], zoom)
                ax.set_title(f"{head[:-1]}, ±{half * 1e3:.2g} mm)", fontsize=9)
                _zoomed_cloud(ax, p, est_xy, truth[i], half, c_method)
                continue
            _plate_axes(ax, cfg, head)
            ax.set_xlabel("x [m]", fontsize=8)
            ax.set_ylabel("y [m]", fontsize=8)
            ax.tick_params(labelsize=7)
            if p is not None:
                ax.plot(p[:, 0], p[:, 1], "o", ms=2.5, color=c_method, alpha=0.3, mew=0, zorder=6, gid="particles")
            heading = np.cos(truth[i, 2]), np.sin(truth[i, 2])
            ax.quiver(*truth[i, :2], *heading, color=colour("truth"), scale=12, width=0.01, zorder=6.5)
            if est_xy is not None:
                ax.plot(*est_xy, "X", ms=9, mfc="none", mec="black", mew=1.0, zorder=7, gid="estimate")
            if cfg is None or start or p is None:
                continue
            half = _cloud_window(p[:, :2], est_xy, truth[i, :2], np.inf)
            if 2 * half < _INSET_BELOW * min(cfg.extent):  # a speck at the plate's scale: zoom on it beside
                tip = truth[i, :2] + np.array(heading) * 0.1 * max(cfg.extent)
                inset = ax.inset_axes([*_free_spot(ax, cfg, [truth[i, :2], tip, est_xy]), _INSET, _INSET])
                _zoomed_cloud(inset, p, est_xy, truth[i], half, c_method, marker=6)
                inset.set(xlabel="", ylabel="", xticks=[], yticks=[])
                inset.set_title(f"zoom: ±{half * 1e3:.2g} mm", fontsize=6, pad=2)
    handles = [Line2D([], [], color=colour("truth"), marker=">", lw=1.5, label="truth (pose, heading)")]
    handles.append(Line2D([], [], ls="", marker="^", mfc="white", mec="black", label="load cell"))
    for label in rows:
        method = label.split(" (", 1)[0]
        dots = Line2D([], [], ls="", marker="o", color=colour(label), alpha=0.6, label=f"{method} particles")
        handles.append(dots)
    handles.append(Line2D([], [], ls="", marker="X", ms=9, mfc="none", mec="black", label="estimate"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle("Particle clouds from the start over the iterations (the paper's Fig. 4)")
    return _save(fig, path)


def trajectory_figure(cfg, truth, estimates: dict, path, t=None) -> Path:
    """The paper's Figs. 5 and 8: true against estimated trajectory, and beside it each estimate's position
    error over time [mm, log scale]: at the floor's scale a converged estimate lies on the truth.

    truth (T, 3) [m, m, rad]; estimates: method -> (T, 3) [m, m, rad], pose by pose with the truth; t (T,) [s]
    the poses' times (None: the error's axis counts poses).  The view fits the tracks, not the floor (its
    outline and cells are drawn where they fall): a bench robot's loop on a 60 cm board fills the figure.
    """
    truth = np.asarray(truth, dtype=float)
    xy = np.vstack([truth[:, :2], *(np.asarray(e, dtype=float)[:, :2] for e in estimates.values())])
    xy = xy[np.isfinite(xy).all(axis=1)]
    lo, hi = (xy.min(axis=0), xy.max(axis=0)) if len(xy) else (np.zeros(2), np.ones(2))
    pad = 0.06 * max(float((hi - lo).max()), 0.01)
    lo, hi = lo - pad, hi + pad
    # The plate's box is cut to the view's aspect (kept within 1:2 and 5:2 by widening the view's short side),
    # every margin a fixed size in inches: the box is the view, with no blank band, and no layout pass to run.
    span = hi - lo
    aspect = float(np.clip(span[0] / span[1], 0.5, 2.5))
    grow = np.array([span[1] * aspect - span[0], span[0] / aspect - span[1]]).clip(min=0.0)
    lo, hi = lo - grow / 2, hi + grow / 2
    w_plate, h_plate = (4.6 * aspect, 4.6) if aspect <= 2.0 else (9.2, 9.2 / aspect)
    left, bottom, top, gap, side, right = 0.8, 0.55, 0.4, 0.95, 2.6, 0.2
    w, h = left + w_plate + gap + side + right, bottom + max(h_plate, 3.8) + top
    fig = Figure(figsize=(w, h))
    ax = fig.add_axes((left / w, bottom / h, w_plate / w, h_plate / h))
    x_side, h_errs = (left + w_plate + gap) / w, h - top - bottom - 2.0  # the key's 1.6 in above the errors
    keys = fig.add_axes((x_side, (bottom + h_errs + 0.4) / h, side / w, 1.6 / h))
    errs = fig.add_axes((x_side, bottom / h, side / w, h_errs / h))
    _plate_axes(ax, cfg, "True and estimated trajectory (the paper's Figs. 5 and 8)")
    ax.plot(truth[:, 0], truth[:, 1], "-", color=colour("truth"), lw=3.5, alpha=0.3, label="truth", zorder=2)
    ax.plot(truth[0, 0], truth[0, 1], "o", ms=7, mfc="white", mec=colour("truth"), label="start", zorder=9)
    n = len(truth)
    every = max(n // 12, 1)
    tt = np.arange(n) if t is None else np.asarray(t, dtype=float)
    for k, (name, est) in enumerate(estimates.items()):
        est = np.asarray(est, dtype=float)
        ls, marker = style(name)
        kw = {"color": colour(name), "ls": ls}
        # Markers a fraction of a step apart per method, so that no two methods' markers stack.
        at = (k * every // max(len(estimates), 1), every)
        ax.plot(est[:, 0], est[:, 1], marker=marker, markevery=at, ms=5, mfc="none", lw=1.1, label=name, **kw)
        error = np.hypot(est[:, 0] - truth[:, 0], est[:, 1] - truth[:, 1])
        errs.semilogy(tt, np.maximum(error, 1e-6) * 1e3, lw=0.9, label=f"{name} error", **kw)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    handles, labels = ax.get_legend_handles_labels()
    cells = np.array([s.position for s in cfg.sensors]).reshape(-1, 2) if cfg is not None else np.zeros((0, 2))
    if np.any(np.all((cells > lo) & (cells < hi), axis=1)):  # a key only for what the view shows
        handles.append(Line2D([], [], ls="", marker="^", mfc="white", mec="black"))
        labels.append("load cell")
    keys.axis("off")
    keys.legend(handles, labels, loc="upper left", fontsize=8, frameon=False)
    errs.set_title("position error (log scale)", fontsize=9)
    errs.set_xlabel("pose" if t is None else "t [s]", fontsize=8)
    errs.set_ylabel("position error [mm]", fontsize=8)
    errs.tick_params(which="both", labelsize=7)
    errs.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


def error_figure(t, errors: dict, path, bound=None, headings: dict | None = None) -> Path:
    """The paper's Figs. 6 and 9: position error over time per method [m -> mm, log scale]; bound (T,) [m] the
    PCRB's position bound; headings: method -> (T,) heading error [rad], drawn below as its magnitude
    [degrees, log scale]: the weak part of a small robot, which loads its cells almost alike at any heading.

    t (T,) [s]; errors: method -> (T,) position error [m].
    """
    rows = 2 if headings else 1
    fig = Figure(figsize=(8.6, 4.2 if rows == 1 else 6.8))
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    ax = axes[0]
    for name, err in errors.items():
        ax.semilogy(t, np.maximum(err, 1e-6) * 1e3, color=colour(name), ls=style(name)[0], lw=1, label=name)
    if bound is not None:
        ax.semilogy(t, bound * 1e3, "--", color=colour("bound"), lw=1.2, label="PCRB (position)")
    ax.set_ylabel("position error [mm]")
    ax.set_title("Position error over time (the paper's Figs. 6 and 9)")
    ax.grid(True, which="both", alpha=0.3)
    _legend_beside(ax)
    if headings:
        hx = axes[1]
        for name, err in headings.items():
            degrees = np.maximum(np.abs(np.rad2deg(err)), 1e-3)
            hx.semilogy(t, degrees, color=colour(name), ls=style(name)[0], lw=1, label=f"{name} heading")
        hx.set_ylabel("heading error [°]")
        hx.set_title("Heading error over time (its magnitude)", fontsize=10)
        hx.grid(True, which="both", alpha=0.3)
    axes[-1].set_xlabel("t [s]")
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
