"""The hardware side: ``calibrate``, ``record`` and ``live`` against a board (``fake-board``, in its own module,
stands in for one), and ``groundtruth`` from an overhead camera.  pyserial and OpenCV are imported only when run."""

from __future__ import annotations

import click
import numpy as np
from rich.console import Console

from floorloc.bench.acquisition import LIVE_METHODS
from floorloc.bench.camera.references import TAG36H11_COUNT
from floorloc.cli import cli, options
from floorloc.cli.options import FILE, FOLDER, POSITIVE, FiniteRange, filter_options
from floorloc.cli.view import foxglove_options, link_options, live_outputs, mcap_option, view_options
from floorloc.config import load_config
from floorloc.floor import Floor
from floorloc.interrupts import handled
from floorloc.io.files import check_output_dir, check_output_file


@cli.command()
@click.argument("source")
@click.option("--tag-id", type=click.IntRange(0, TAG36H11_COUNT - 1), required=True, help="The robot's tag36h11 id.")
@click.option("--references", required=True, help="TOML of reference tags or marked points with floor positions.")
@click.option("--fps", type=POSITIVE, help="Frame rate, if the source has no times.")
@click.option("--time-offset", type=FiniteRange(), default=0.0, show_default=True, help="Added to camera times [s].")
@click.option(
    "--heading-offset",
    type=FiniteRange(),
    default=0.0,
    show_default=True,
    help="Robot heading minus the tag's x axis [rad].",
)
@click.option(
    "--tag-height",
    type=FiniteRange(min=0),
    default=0.0,
    show_default=True,
    help="Tag height above the floor [m] (parallax correction).",
)
@click.option("--camera-height", type=POSITIVE, help="Camera height above the floor [m].")
@click.option("--out", required=True, type=FILE, help="Trajectory (TUM).")
def groundtruth(source, tag_id, references, fps, time_offset, heading_offset, tag_height, camera_height, out):
    """Ground truth from an overhead camera: the robot's AprilTag in SOURCE (a video or an image folder) -> TUM."""
    from floorloc.bench.camera import track_tag

    track = track_tag(
        source,
        tag_id,
        references,
        fps=fps,
        time_offset=time_offset,
        heading_offset=heading_offset,
        tag_height=tag_height,
        camera_height=camera_height,
    )
    track.write(out)
    missing = len(track.missing_times)
    click.echo(
        f"{len(track.t)} poses written to {out}; tag {tag_id} not seen in {missing} of {track.frames} frames"
        + (f" (first at t = {track.missing_times[0]:.3f} s)" if missing else "")
        + f"; reference residual {track.residual_px:.2f} px"
    )


def _calibration(path, cfg):
    from floorloc.bench.calibration import load_calibration  # the bench commands import their modules lazily

    return load_calibration(path, cfg)


def _reader(port, **kw):
    from floorloc.io.serial import FrameReader

    return FrameReader(port, **kw)


def _bench_config(config, config_option, command: str) -> str:
    """CONFIG, given as the argument or (deprecated) as --config."""
    if config and config_option and config != config_option:
        raise click.UsageError(f"CONFIG given twice ({config} and --config {config_option})")
    if config_option:
        click.echo(f"warning: `floorloc {command} --config FILE` is deprecated: give CONFIG first", err=True)
    if not (config or config_option):
        raise click.UsageError("missing argument CONFIG (the floor's TOML)")
    return config or config_option


@cli.command()
@click.argument("config", required=False)
@options.port()
@options.deprecated_config()
@click.option("--mass", type=FiniteRange(min=0, max=1000, min_open=True), required=True, help="The known mass [kg].")
@click.option(
    "--fit-floor",
    is_flag=True,
    help="Then the mass on three marked points: fit the cells' stiffness relative to the plate.",
)
@click.option(
    "--settle",
    type=click.IntRange(min=0, max=12_000),  # 10 minutes at 20 Hz
    default=20,
    show_default=True,
    help="Frames skipped after each Enter, while the floor settles (20 frames = 1 s at 20 Hz).",
)
@click.option(
    "--window",
    type=click.IntRange(min=8, max=12_000),
    default=40,
    show_default=True,
    help="Frames averaged per measurement (tare, each cell, each mark); the stillness checks need 8.",
)
@click.option("--out", required=True, type=FILE, help="Calibration file (TOML).")
def calibrate(config, port, config_option, mass, fit_floor, settle, window, out):
    """Guided calibration of the floor in CONFIG: tare, then the known mass over each load cell; writes counts ->
    newtons per sensor.  Every measurement is checked (the floor still, the mass on one cell, scales a load cell
    can have, the floor fit within the noise); a failed check writes nothing."""

    from floorloc.bench.acquisition import default_fit_points, guided_calibration

    config = _bench_config(config, config_option, "calibrate")
    check_output_file(out, "--out", inputs=(config,))
    cfg = load_config(config)
    fl = Floor(cfg)

    def ask(message):
        click.prompt(message, default="", show_default=False, prompt_suffix=" ")

    with _reader(port, frame_timeout=5.0) as reader:
        report = guided_calibration(
            reader,
            fl,
            mass,
            ask,
            click.echo,
            settle=settle,
            window=window,
            fit_points=default_fit_points(fl) if fit_floor else (),
        )
    report.calibration.save(out, note=f"floorloc calibrate, {mass:g} kg")
    click.echo(
        f"calibration written to {out}; statics residual {report.residual_newtons * 1e3:.1f} mN; "
        f"noise while tared {np.median(report.noise_counts):.0f} counts (median channel)"
    )
    if report.floor_fit:
        f = report.floor_fit
        click.echo(
            f"floor fit: the load cells behave {f['stiffness_factor']:.3g}x as stiff (relative to the plate) "
            f"as the config says; residual {f['rms_residual_before_N'] * 1e3:.1f} -> "
            f"{f['rms_residual_N'] * 1e3:.1f} mN. "
            f"Multiply each load cell's stiffness in {config} by {f['stiffness_factor']:.3g}."
        )


@cli.command()
@click.argument("config", required=False)
@options.port()
@options.deprecated_config()
@options.calibration()
@click.option("--out", required=True, type=FOLDER, help="Folder for frames.csv.")
@options.max_frames("frames")
def record(config, port, config_option, calibration_path, out, max_frames):
    """Record the board's frames of the floor in CONFIG to OUT/frames.csv (appended and flushed as they come)
    until Ctrl-C."""
    from floorloc.bench.acquisition import record as run_record

    cfg = load_config(_bench_config(config, config_option, "record"))
    check_output_dir(out, "--out", files=("frames.csv",))
    cal = _calibration(calibration_path, cfg)
    with _reader(port) as reader:
        summary = run_record(
            reader, Floor(cfg), cal, out, max_frames=max_frames, warn=lambda m: click.echo(f"warning: {m}", err=True)
        )
        stats = reader.stats
    click.echo(
        f"recording in {out / 'frames.csv'}: {summary['frames_kept']} frames kept; the reader saw " + stats.summary(),
        err=True,
    )


@cli.command()
@click.argument("config", required=False)
@options.port()
@options.deprecated_config()
@options.calibration()
@options.method(LIVE_METHODS, "Localization method.")
@options.particles()
@options.seed()
@options.latency("How long the readings lag [s]; overrides [filter].")
@options.drift()
@click.option("--out", type=FILE, help="Also append the poses to this TUM file.")
@options.max_frames("poses")
@view_options()
@mcap_option()
@foxglove_options
@link_options
def live(
    config, port, config_option, calibration_path, method, particles, seed, latency, drift, out, max_frames, **view
):
    """Localize the robot on the floor in CONFIG live: one JSON pose per frame on stdout, a status line on stderr.

    The first second is localized but not printed: it is checked first (readings that cannot carry the robot,
    or every estimate off the floor, stop with an error).  Each pose then says whether it lies on the floor
    (on_floor)."""
    from floorloc.bench.acquisition import json_line
    from floorloc.bench.acquisition import live as run_live
    from floorloc.localization import off_floor_warning

    config = _bench_config(config, config_option, "live")
    cfg = load_config(config)
    check_output_file(out, "--out", inputs=(config, calibration_path))
    check_output_file(view["mcap"], "--mcap", inputs=(config, calibration_path, out), outputs={"--out": out})
    cal = _calibration(calibration_path, cfg)
    fl = Floor(cfg)
    err = Console(stderr=True)

    def emit(pose):
        click.echo(json_line(pose))

    def status(s):
        p = s["pose"]
        std = "?" if p["std_xy"] is None else f"{p['std_xy'] * 1e3:.2f}"
        err.print(
            f"{s['rate']:5.1f} Hz  latency {s['latency'] * 1e3:5.1f} ms  dropped {s['dropped']}  "
            f"skipped {s['skipped']}  corrupted {s['corrupted']}  off floor {s['off_floor']}  "
            f"x {p['x']:.4f} y {p['y']:.4f} m  θ {np.rad2deg(p['theta']):.1f}°  ± {std} mm",
            end="\r" if err.is_terminal else "\n",
            highlight=False,
        )

    opts = filter_options(particles=particles, latency=latency, drift=drift)
    # SIGTERM ends a session as Ctrl-C does (the files finished); --view, --mcap, --foxglove, --controls and
    # --publish are bound and opened before the field is built.
    with handled(), live_outputs(fl, view) as hooks:
        _ = fl.field  # build or load the influence field before the first frame arrives
        with _reader(port) as reader:
            summary = run_live(
                reader,
                fl,
                cal,
                emit,
                method=method,
                options=opts,
                seed=seed,
                tum_path=out,
                status=status,
                max_frames=max_frames,
                observer=hooks.observer,
                controls=hooks.controls,
            )
            stats = reader.stats
    click.echo(
        ("\n" if err.is_terminal else "") + f"live: {summary['poses']} poses; the reader saw " + stats.summary(),
        err=True,
    )
    if summary.get("backlog"):
        click.echo(f"live: dropped {summary['backlog']} frames already waiting on the port at start", err=True)
    if summary.get("skipped"):
        click.echo(f"live: the filter could not keep up and skipped {summary['skipped']} frames", err=True)
    if warning := off_floor_warning(summary["off_floor"], summary["poses"]):
        click.echo(f"warning: {warning}", err=True)
