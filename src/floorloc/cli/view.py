"""``replay``: a recording played through the localization pipeline, shown in the browser (``--view``); and the
view's options, shared with ``live --view``.  The view's modules are imported only when asked for."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from floorloc.cli import cli, options
from floorloc.cli.options import POSITIVE, filter_options
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.floor import Floor
from floorloc.localization import METHODS

#: The view's port when none is given.
DEFAULT_VIEW_PORT = 8765


def view_options(port_names=("--view-port",)):
    """--view, the port, --host and --allow-remote, as one decorator."""

    def decorate(f):
        for option in reversed(
            (
                click.option("--view", is_flag=True, help="Serve the live view of the floor in a browser."),
                click.option(
                    *port_names,
                    "view_port",
                    type=click.IntRange(0, 65535),
                    default=DEFAULT_VIEW_PORT,
                    show_default=True,
                    help="The view's port (0: any free one); the URL is printed.",
                ),
                click.option(
                    "--host",
                    default="127.0.0.1",
                    show_default=True,
                    help="The view's interface; another than loopback needs --allow-remote.",
                ),
                click.option(
                    "--allow-remote",
                    is_flag=True,
                    help="Let --host be an interface other machines reach (the view has no authentication).",
                ),
            )
        ):
            f = option(f)
        return f

    return decorate


def check_host(host: str, allow_remote: bool) -> None:
    """A usage error for a non-loopback --host without --allow-remote; a warning with it."""
    from floorloc.view.server import is_loopback

    if is_loopback(host):
        return
    if not allow_remote:
        raise click.UsageError(
            f"--host {host}: not a loopback address; add --allow-remote to serve other machines (no authentication)"
        )
    click.echo(f"warning: the view on {host} is open to other machines, with no authentication", err=True)


def start_view(floor: Floor, host: str, port: int, on_command=None, duration=None, t0: float = 0.0):
    """Bind the view's server, send it the floor; -> (server, publisher).  Prints the URL on stderr (live's stdout
    is its poses)."""
    from floorloc.view.encode import scene
    from floorloc.view.server import Publisher, ViewServer

    server = ViewServer(host, port, on_command=on_command)
    url = server.start()
    server.set_scene(scene(floor, duration=duration, t0=t0))
    click.echo(f"view: {url}", err=True)
    return server, Publisher(server, floor)


@cli.command()
@click.argument("config")
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--speed", type=POSITIVE, default=1.0, show_default=True, help="Times real time (with --view).")
@view_options(("--port", "--view-port"))
@options.method(METHODS, "Estimator.")
@options.particles()
@options.seed()
@options.latency("How long the readings lag their timestamps [s]; overrides [filter].")
@click.option("--no-controls", is_flag=True, help="Ignore RUN_DIR/controls.csv (the no-controls motion model).")
@click.option("--max-frames", type=click.IntRange(min=1), help="Play only the first this many frames.")
def replay(
    config,
    run_dir,
    speed,
    view,
    view_port,
    host,
    allow_remote,
    method,
    particles,
    seed,
    latency,
    no_controls,
    max_frames,
):
    """Play the recording in RUN_DIR (frames.csv; controls.csv and groundtruth.tum when there) of the floor in
    CONFIG through the localization pipeline.  With --view, in real time (or --speed) in a browser page, with
    pause and seek, until Ctrl-C."""
    from floorloc.bench.acquisition import recording_columns
    from floorloc.io.recordings import (
        CONTROLS_FILE,
        FRAMES_FILE,
        GROUNDTRUTH_FILE,
        read_controls,
        read_frames,
        read_tum,
    )
    from floorloc.localization import controls_for_frames
    from floorloc.view.replay import Replay, truth_at

    if not view:
        raise click.UsageError("replay: give --view (where to show the run)")
    check_host(host, allow_remote)
    cfg = load_config(config)
    frames_path = run_dir / FRAMES_FILE
    if not frames_path.is_file():
        raise FloorlocError(f"{run_dir}: no {FRAMES_FILE} (a run's folder holds one)")
    rec = read_frames(frames_path, sensor_ids=cfg.sensor_ids, extra_columns=recording_columns(cfg.sensor_ids))
    t, readings = rec.t, rec.readings
    if max_frames:
        t, readings = t[:max_frames], readings[:max_frames]
    if len(t) == 0:
        raise FloorlocError(f"{frames_path}: no frames after the header (an empty recording)")
    u = None
    if (run_dir / CONTROLS_FILE).is_file() and not no_controls:
        u = controls_for_frames(t, *read_controls(run_dir / CONTROLS_FILE))
    truth = None
    if (run_dir / GROUNDTRUTH_FILE).is_file():
        t_gt, gt = read_tum(run_dir / GROUNDTRUTH_FILE)
        period = float(np.median(np.diff(t))) if len(t) > 1 else 0.05
        truth = truth_at(t_gt, gt, t, 0.5 * period)
    fl = Floor(cfg)
    opts = filter_options(particles=particles, latency=latency)
    player = Replay(fl, t, readings, u, method=method, options=opts, seed=seed, speed=speed, truth=truth)
    # The port first (a port in use is said before the influence field is built), then the floor.
    server, publisher = start_view(fl, host, view_port, player.command, duration=player.duration, t0=float(t[0]))
    player.sinks.append(publisher)
    try:
        _ = fl.field  # build or load the influence field before the first frame
        player.run(hold_at_end=True)
    except KeyboardInterrupt:
        pass
    finally:
        player.stop()
        server.stop()
    per_frame = 1e3 * publisher.seconds / max(publisher.frames, 1)
    click.echo(
        f"replay: {player.published} frames shown ({per_frame:.2f} ms/frame to serialize), "
        f"{player.status.extra.get('late', 0)} late, {server.dropped} dropped by the page's queues",
        err=True,
    )
