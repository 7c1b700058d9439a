"""``replay``: a recording played through the localization pipeline, shown in the browser (``--view``); and the
view's options, shared with ``live --view``.  The view's modules are imported only when asked for."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from pathlib import Path

import click
import numpy as np

from floorloc.cli import cli, options
from floorloc.cli.options import FILE, POSITIVE, filter_options
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.floor import Floor
from floorloc.interrupts import handled, terminated
from floorloc.localization import METHODS

#: The view's port when none is given (Foxglove's WebSocket keeps its own default, 8765).
DEFAULT_VIEW_PORT = 8780
DEFAULT_FOXGLOVE_PORT = 8765


def view_options(port_names=("--view-port",)):
    """--view, the port, --host and --allow-remote, as one decorator (above --foxglove's); --host is checked
    before the command does anything."""

    def decorate(f):
        command = f

        @functools.wraps(command)
        def f(*args, **kwargs):
            if kwargs.get("view") or kwargs.get("foxglove"):
                check_host(kwargs["host"], kwargs["allow_remote"])
            return command(*args, **kwargs)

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
                    help="The interface of --view and --foxglove; another than loopback needs --allow-remote.",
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


def mcap_option():
    """--mcap FILE: the run as an MCAP file (``view.foxglove``)."""
    return click.option("--mcap", type=FILE, help="Also write the run as an MCAP file (Foxglove's schemas).")


def foxglove_options(f):
    """--foxglove and --foxglove-port: the run over Foxglove's WebSocket protocol."""
    f = click.option(
        "--foxglove-port",
        type=click.IntRange(0, 65535),
        default=DEFAULT_FOXGLOVE_PORT,
        show_default=True,
        help="The Foxglove WebSocket's port (0: any free one).",
    )(f)
    return click.option(
        "--foxglove", is_flag=True, help="Serve the run to the Foxglove app over its WebSocket protocol (on --host)."
    )(f)


def start_foxglove(floor: Floor, mcap, foxglove: bool, host: str, port: int):
    """The Foxglove sink for --mcap and/or --foxglove, or None; prints the WebSocket's address on stderr."""
    if mcap is None and not foxglove:
        return None
    from floorloc.view.foxglove import FoxgloveSink

    sink = FoxgloveSink(floor, mcap=mcap, foxglove=(host, port) if foxglove else None)
    if foxglove:
        click.echo(f"foxglove: ws://{host}:{sink.port}", err=True)
    return sink


def localize_to_mcap(floor: Floor, t, readings, controls, mcap, method, seed, opts, progress, sample_times=None):
    """localize's trajectory with the run written to the MCAP file (nothing left there if it fails).  Ctrl-C or
    SIGTERM: the unfinished file removed, one line saying so, exit 130 or 143 (``cut_short``)."""
    from floorloc.view.replay import localize_through

    with handled():
        sink = None
        try:
            sink = start_foxglove(floor, mcap, False, "127.0.0.1", 0)
            traj = localize_through(floor, t, readings, controls, [sink], method, seed, opts, progress, sample_times)
        except KeyboardInterrupt as exc:
            if sink is not None:
                sink.abort()
            raise cut_short("localize", exc, mcap, sink, len(t), "no poses written") from None
        except BaseException:
            if sink is not None:
                sink.abort()
            raise
        sink.close()
    return traj


def cut_short(command: str, exc: KeyboardInterrupt, mcap, sink, total: int, also: str = "") -> click.exceptions.Exit:
    """A run with --mcap ended by Ctrl-C or SIGTERM before its end (its sink aborted, or None: stopped while the
    file was being opened, and removed then): one line saying what became of the file -> the Exit to raise (130
    for Ctrl-C, 143 for SIGTERM)."""
    from floorloc.interrupts import EXIT_INTERRUPTED, EXIT_TERMINATED

    by = "SIGTERM" if terminated(exc) else "Ctrl-C"
    frames = 0 if sink is None else sink.frames
    if sink is not None and sink.file is not None and not sink.file.regular:
        what = f"the --mcap stream {mcap} closed after {frames} frames"
    else:
        what = f"the unfinished --mcap {mcap} removed (a run cut short is not written)"
    also = f"{also}, " if also else ""
    click.echo(f"{command}: stopped by {by} after {frames} of {total} frames; {also}{what}", err=True)
    return click.exceptions.Exit(EXIT_TERMINATED if by == "SIGTERM" else EXIT_INTERRUPTED)


def _udp_url(ctx, param, value):
    """A click callback: udp://HOST:PORT checked before the command does anything (the value is kept); port 0
    (any free one) only where it listens (--controls), not where it sends (--publish)."""
    from floorloc.io.udp import parse_udp

    if value is not None:
        try:
            parse_udp(value, param.opts[0], port_zero=param.name == "controls_url")
        except FloorlocError as exc:
            raise click.BadParameter(str(exc).removeprefix(param.opts[0] + " ")) from None
    return value


def link_options(f):
    """live's --controls and --publish: the robot's commands in, the estimates out (docs/live.md).  --controls on
    an interface other than loopback needs --allow-remote (view_options'), checked before the command starts."""
    command = f

    @functools.wraps(command)
    def f(*args, **kwargs):
        if kwargs.get("controls_url"):
            from floorloc.io.udp import is_loopback, parse_udp

            host, _ = parse_udp(kwargs["controls_url"], "--controls")
            if not is_loopback(host):
                if not kwargs.get("allow_remote"):
                    raise click.UsageError(
                        f"--controls {kwargs['controls_url']}: not a loopback address; add --allow-remote to take "
                        "commands from other machines (no authentication)"
                    )
                click.echo(f"warning: --controls on {host} takes commands from other machines", err=True)
        return command(*args, **kwargs)

    f = click.option(
        "--publish",
        callback=_udp_url,
        metavar="udp://HOST:PORT",
        help="Send every estimate there as a JSON line (t, x, y, theta, covariance, status).",
    )(f)
    return click.option(
        "--controls",
        "controls_url",
        callback=_udp_url,
        metavar="udp://HOST:PORT",
        help="Listen there for the robot's commands, JSON lines {t, v, omega}: known-controls mode while they come.",
    )(f)


@dataclasses.dataclass
class LiveHooks:
    """What ``live_outputs`` gives ``acquisition.live``: its observer and controls (each None when not asked)."""

    observer: object = None
    controls: object = None


@contextlib.contextmanager
def live_outputs(floor: Floor, given: dict):
    """live's --view, --mcap, --foxglove, --controls and --publish (``given``: their options by name): their ports
    bound and file opened -> ``LiveHooks``.  On leaving, the servers stop, the sockets close, the MCAP file is
    finished (a failure removes it) and the datagram counts are said on stderr."""
    from floorloc.io.udp import ControlReceiver, PosePublisher, parse_udp

    hooks = LiveHooks()
    if not any(given.get(k) for k in ("view", "foxglove", "mcap", "controls_url", "publish")):
        yield hooks
        return
    from floorloc.view.live import LiveObserver

    server = sink = receiver = publisher = None
    observer = LiveObserver()
    try:
        if given.get("controls_url"):
            host, port = parse_udp(given["controls_url"], "--controls")
            receiver = ControlReceiver(host, port)
            click.echo(f"controls: listening on udp://{host}:{receiver.port}", err=True)
            hooks.controls = receiver.command_at
            observer.extra = lambda: {"commands": receiver.received, "malformed": receiver.malformed}
        if given.get("publish"):
            publisher = PosePublisher(*parse_udp(given["publish"], "--publish", port_zero=False))
            observer.sinks.append(lambda step, status: publisher.send(pose_message(step, status)))
        if given["view"]:
            server, view_publisher = start_view(floor, given["host"], given["view_port"])
            observer.sinks.append(view_publisher)
        sink = start_foxglove(floor, given["mcap"], given["foxglove"], given["host"], given["foxglove_port"])
        if sink is not None:
            observer.sinks.append(sink)
        hooks.observer = observer
        yield hooks
    except BaseException as exc:
        if sink is not None:
            sink.abort()
            if isinstance(exc, KeyboardInterrupt) and sink.file is not None:  # Ctrl-C or SIGTERM before the session
                fate = "removed" if sink.file.regular else "closed"
                click.echo(f"mcap: the unfinished {sink.path} {fate} (stopped before the first pose)", err=True)
            sink = None
        raise
    finally:
        if server is not None:
            server.stop()
            say_refused(server)
        if sink is not None:
            sink.close()
            if sink.path is not None:
                click.echo(f"mcap: {sink.frames} frames written to {sink.path} (finished, with its summary)", err=True)
        if receiver is not None:
            receiver.close()
            click.echo(
                f"controls: {receiver.received} commands received, {receiver.malformed} malformed datagrams ignored",
                err=True,
            )
        if publisher is not None:
            publisher.close()
            failed = f", {publisher.send_errors} failed" if publisher.send_errors else ""
            click.echo(f"publish: {publisher.sent} estimates sent{failed}", err=True)


def pose_message(step, status) -> dict:
    """The JSON line ``--publish`` sends per estimate (docs/live.md)."""
    cov = np.asarray(step.cov, dtype=float)
    return {
        "t": step.t,
        "x": float(step.pose[0]),
        "y": float(step.pose[1]),
        "theta": float(step.pose[2]),
        "cov": [[float(v) if np.isfinite(v) else None for v in row] for row in cov[:3, :3]],
        "status": {
            "on_floor": bool(step.on_floor),
            "relocalized": bool(step.relocalized),
            "ess": float(step.ess) if np.isfinite(step.ess) else None,
            "chi2": float(step.chi2) if np.isfinite(step.chi2) else None,
            "dropped": status.dropped,
            "skipped": status.skipped,
            **{k: v for k, v in status.extra.items() if k in ("controls", "malformed")},
        },
    }


def _first(player):
    """on_open for the view: the first page that opens starts the replay."""
    started = []

    def opened():
        if not started:
            started.append(True)
            player.command({"cmd": "play"})

    return opened


def say_refused(server) -> None:
    """The view's requests refused for their Origin or Host, said once on stderr at the end (if any)."""
    if server.refused:
        click.echo(
            f"view: refused {server.refused} requests from other sites (their Origin or Host was not the view's)",
            err=True,
        )


def check_host(host: str, allow_remote: bool) -> None:
    """A usage error for a non-loopback --host without --allow-remote; a warning with it."""
    from floorloc.io.udp import is_loopback

    if is_loopback(host):
        return
    if not allow_remote:
        raise click.UsageError(
            f"--host {host}: not a loopback address; add --allow-remote to serve other machines (no authentication)"
        )
    click.echo(f"warning: the view on {host} is open to other machines, with no authentication", err=True)


def start_view(floor: Floor, host: str, port: int, on_command=None, duration=None, t0: float = 0.0, on_open=None):
    """Bind the view's server, send it the floor; -> (server, publisher).  Prints the URL on stderr (live's stdout
    is its poses)."""
    from floorloc.view.encode import scene
    from floorloc.view.server import Publisher, ViewServer

    server = ViewServer(host, port, on_command=on_command, on_open=on_open)
    url = server.start()
    server.set_scene(scene(floor, duration=duration, t0=t0))
    click.echo(f"view: {url}" + (" (the replay starts when a page opens)" if on_open else ""), err=True)
    return server, Publisher(server, floor)


#: What replay reads in RUN_DIR (an --mcap FILE may be none of them).
RUN_INPUTS = ("frames.csv", "controls.csv", "groundtruth.tum")


@cli.command()
@click.argument("config")
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--speed", type=POSITIVE, default=1.0, show_default=True, help="Times real time (--view, --foxglove).")
@view_options(("--port", "--view-port"))
@options.method(METHODS, "Estimator.")
@options.particles()
@options.seed()
@options.latency("How long the readings lag their timestamps [s]; overrides [filter].")
@click.option("--no-controls", is_flag=True, help="Ignore RUN_DIR/controls.csv (the no-controls motion model).")
@click.option("--max-frames", type=click.IntRange(min=1), help="Play only the first this many frames.")
@mcap_option()
@foxglove_options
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
    mcap,
    foxglove,
    foxglove_port,
):
    """Play the recording in RUN_DIR (frames.csv; controls.csv and groundtruth.tum when there) of the floor in
    CONFIG through the localization pipeline.  With --view, in real time (or --speed) in a browser page, with
    pause and seek, until Ctrl-C; with --foxglove, in real time to the Foxglove app; with only --mcap, as fast as
    it goes into the file."""
    from floorloc.bench.acquisition import recording_columns
    from floorloc.io.files import check_output_file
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

    if not (view or mcap or foxglove):
        raise click.UsageError("replay: give --view, --foxglove or --mcap FILE (where the run goes)")
    cfg = load_config(config)
    check_output_file(mcap, "--mcap", inputs=(config, *(run_dir / n for n in RUN_INPUTS)))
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
    paced = view or foxglove
    speed = speed if paced else None
    player = Replay(
        fl,
        t,
        readings,
        u,
        method=method,
        options=opts,
        seed=seed,
        speed=speed,
        truth=truth,
        sample_times=rec.sample_times,
    )
    # The ports first (a port in use is said before the influence field is built), then the floor.
    server = publisher = sink = None
    ok, cut = False, None
    with handled():  # SIGTERM ends it as Ctrl-C does
        try:
            if view:  # the replay waits for the first page (paused until then)
                player.paused = True
                player.status.mode = "waiting for a page"
                server, publisher = start_view(
                    fl, host, view_port, player.command, player.duration, float(t[0]), on_open=_first(player)
                )
                player.sinks.append(publisher)
            sink = start_foxglove(fl, mcap, foxglove, host, foxglove_port)
            if sink is not None:
                player.sinks.append(sink)
            _ = fl.field  # build or load the influence field before the first frame
            player.run(hold_at_end=view)
            ok = True
        except KeyboardInterrupt as exc:  # how a --view session ends; an --mcap file it cuts short is not written
            ok = view or player.ended or mcap is None
            cut = None if ok else exc
        finally:
            player.stop()
            if server is not None:
                server.stop()
            if sink is not None and ok:
                sink.close()
            elif sink is not None:
                sink.abort()
    if server is not None:
        say_refused(server)
    if cut is not None:
        raise cut_short("replay", cut, mcap, sink, len(t))
    if mcap:
        click.echo(f"replay: {player.published} frames written to {mcap} (finished, with its summary)", err=True)
    if publisher is None:
        return
    per_frame = 1e3 * publisher.seconds / max(publisher.frames, 1)
    click.echo(
        f"replay: {player.published} frames shown ({per_frame:.2f} ms CPU a frame to serialize), "
        f"{player.status.extra.get('late', 0)} late, {server.dropped} dropped by the page's queues",
        err=True,
    )
