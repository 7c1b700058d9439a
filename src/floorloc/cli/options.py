"""What several commands share: the options they declare alike (each one's text in one place), option
parsers, the default floor, the filter's options, progress bars."""

from __future__ import annotations

import contextlib
import math
from importlib import resources
from pathlib import Path

import click
from rich.console import Console
from rich.progress import ProgressColumn
from rich.text import Text

from floorloc.config import FloorConfig, load_config
from floorloc.sim import TRAJECTORIES

#: The embedded default floor, the paper's simulation.
DEFAULT_CONFIG = "paper_sim.toml"

#: --trajectory's values: sim's kinds, the waypoints one with its file.
TRAJECTORY_METAVAR = "{" + ",".join(k if k != "waypoints" else "waypoints:FILE" for k in TRAJECTORIES) + "}"


#: A file a command reads or writes, and a folder it fills (given the other: a usage error).
FILE = click.Path(dir_okay=False, path_type=Path)
FOLDER = click.Path(file_okay=False, path_type=Path)


class FiniteRange(click.FloatRange):
    """click.FloatRange that also refuses nan and ±inf (a range check alone lets nan through)."""

    def convert(self, value, param, ctx):
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


#: A number above zero (a duration, a rate, a distance, a mass).
POSITIVE = FiniteRange(min=0, min_open=True)


def trajectory(help: str = "The path the robot is commanded along.", several: bool = False):
    """--trajectory: a kind of sim's, or waypoints:FILE (parse it with ``parse_trajectory``); ``several``: given
    once per robot as ID=SPEC where the config has [[robots]] (a tuple, empty when not given)."""
    if several:
        help += " Several robots ([[robots]]): ID=SPEC, once per robot. [default: figure8 for one robot]"
        return click.option("--trajectory", multiple=True, metavar=f"[ID=]{TRAJECTORY_METAVAR}", help=help)
    return click.option("--trajectory", default="figure8", show_default=True, metavar=TRAJECTORY_METAVAR, help=help)


def duration(default: float = 20.0, help: str = "Length of the simulated run [s]."):
    """--duration [s] of a simulated run."""
    return click.option("--duration", type=POSITIVE, default=default, show_default=True, help=help)


def seed(help: str = "Seed of the filter's random generator."):
    """--seed of what the command draws at random (the help says what)."""
    return click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help=help)


def method(choices, help: str):
    """--method: the estimator, one of CHOICES (the library's names), the particle filter by default."""
    return click.option("--method", type=click.Choice(choices), default="pf", show_default=True, help=help)


def particles():
    """--particles of the filter, the config's [filter] when not given."""
    return click.option(
        "--particles", type=click.IntRange(min=2), help="Particle count (default: the config's [filter])."
    )


def drift():
    """--drift/--no-drift: each channel's zero drift as a state (``floorloc.filters.bias``), overriding [filter]."""
    return click.option(
        "--drift/--no-drift",
        default=None,
        help="pf, pf-paper: estimate each load cell's zero drift online (runs of an hour or more without a "
        "re-tare; it costs a little accuracy on short runs); default: the config's [filter] drift (off).",
    )


def latency(help: str):
    """--latency [s] of the readings behind their timestamps, overriding the config's [filter]."""
    return click.option("--latency", type=FiniteRange(min=0, max=1.0), help=help)


def pose(name: str, help: str):
    """An X,Y,THETA option [m, m, rad] -> a tuple of three floats, or None."""
    return click.option(name, callback=triple("X,Y,THETA"), metavar="X,Y,THETA", help=help)


def json_flag(help: str = "Print a JSON object instead of a table."):
    """--json: print a JSON object."""
    return click.option("--json", "as_json", is_flag=True, help=help)


def deprecated_config():
    """--config FILE, hidden: CONFIG's old spelling, kept working (the command says what it does with it)."""
    return click.option("--config", "config_option", hidden=True, help="Deprecated: give CONFIG as the argument.")


def port():
    """--port of the board."""
    return click.option("--port", required=True, help="The board's serial port (a device, a pty, or a fake board's).")


def calibration():
    """--calibration FILE from ``floorloc calibrate`` (the parameter ``calibration_path``)."""
    return click.option(
        "--calibration", "calibration_path", required=True, help="Calibration file from `floorloc calibrate`."
    )


def max_frames(what: str):
    """--max-frames: stop after this many WHAT (frames, poses)."""
    return click.option(
        "--max-frames", type=click.IntRange(min=1), help=f"Stop after this many {what} (default: Ctrl-C)."
    )


def triple(names: str):
    """A click callback: "X,Y,Z" (or each of a repeated option) -> a tuple of three finite floats."""

    def parse(ctx, param, value):
        out = []
        for text in value if isinstance(value, tuple) else (value,):
            if text is None:
                continue
            parts = text.split(",")
            try:
                nums = [float(p) for p in parts]
            except ValueError:
                nums = []
            if len(nums) != 3 or not all(math.isfinite(v) for v in nums):
                raise click.BadParameter(f"{text!r}: expected {names}, three finite numbers separated by commas")
            out.append(tuple(nums))
        return tuple(out) if isinstance(value, tuple) else (out[0] if out else None)

    return parse


def example_path(name: str) -> Path:
    """The path of a shipped example floor (``floorloc/examples/NAME``)."""
    return Path(str(resources.files("floorloc") / "examples" / name))


def load_or_default(config: str | None) -> FloorConfig:
    """CONFIG's floor, or the embedded paper simulation when none is given."""
    return load_config(config if config else example_path(DEFAULT_CONFIG))


def parse_trajectory(text: str):
    """--trajectory's value -> (kind, waypoint file or None)."""
    if text.startswith("waypoints:"):
        path = text.split(":", 1)[1]
        if not path:
            raise click.BadParameter("waypoints:FILE needs a file", param_hint="--trajectory")
        return "waypoints", path
    kinds = [k for k in TRAJECTORIES if k != "waypoints"]
    if text not in kinds:
        raise click.BadParameter(f"{text!r}: expected {', '.join(kinds)} or waypoints:FILE", param_hint="--trajectory")
    return text, None


def filter_options(
    particles=None,
    resampling=None,
    resample_threshold=None,
    recovery=None,
    top_k=None,
    initial_pose=None,
    velocity_noise=None,
    yaw_rate_noise=None,
    latency=None,
    drift=None,
):
    """The filter options given on the command line (None: the config's)."""
    from floorloc.localization import Options

    return Options(
        particles=particles,
        resampling=resampling,
        resample_threshold=resample_threshold,
        recovery=recovery,
        top_k=top_k,
        initial_pose=initial_pose,
        velocity_noise=velocity_noise,
        yaw_rate_noise=yaw_rate_noise,
        latency=latency,
        drift=drift,
    )


class LazyProgress:
    """A progress bar that appears with the first frame: an error before it prints nothing but the error."""

    def __init__(self, total: int, label: str):
        self.total, self.label, self.bar, self.task = total, label, None, None

    def __enter__(self):
        return self.advance

    def advance(self, k: int) -> None:
        if self.bar is None:
            self.bar = progress_bar(self.total, self.label)
            self.bar.__enter__()
            self.task = self.bar.add_task(self.label, total=self.total)
        self.bar.advance(self.task)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)
        return False


def progress_bar(total: int, label: str, rate: str | None = None):
    """A transient rich progress bar on stderr; ``rate``: the unit of a rate column ('N tasks/s'), if any."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)
    return Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        *([_Rate(rate)] if rate else []),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,  # a log or a pipe gets no bar (and no empty line)
    )


class Interrupted:
    """While entered, the first Ctrl-C or SIGTERM raises KeyboardInterrupt and later ones are ignored, so
    that what the command does to stop (cancel, end its workers, close its files) is not itself cut short.
    ``signum``: the signal that came (None: none).  Outside the main thread it changes nothing."""

    def __init__(self):
        self.signum, self._previous = None, {}

    def _stop(self, signum, frame):
        if self.signum is None:
            self.signum = signum
            raise KeyboardInterrupt

    def __enter__(self):
        import signal

        with contextlib.suppress(ValueError):  # not the main thread
            for s in (signal.SIGINT, signal.SIGTERM):
                self._previous[s] = signal.signal(s, self._stop)
        return self

    def __exit__(self, *exc):
        import signal

        for s, handler in self._previous.items():
            signal.signal(s, handler)
        return False

    @property
    def exit_code(self) -> int:
        """The shell's status for the signal: 128 + its number (130 for Ctrl-C)."""
        import signal

        return 128 + (self.signum or signal.SIGINT)


class CountProgress:
    """A bar on stderr of tasks done of a total, with their rate and the time left (on a terminal; nothing
    elsewhere), and ``note``\\ s: lines on stderr above it.  ``update(done, total)``: the first call sets
    where it starts and shows the bar, so that what is printed before it (or an error) is printed alone."""

    def __init__(self, label: str, unit: str = "tasks"):
        self.label, self.unit = label, unit
        self.done = None
        self.bar, self.task = None, None

    def __enter__(self):
        return self

    def update(self, done: int, total: int) -> None:
        if self.bar is None:
            self.bar = progress_bar(total, self.label, rate=self.unit)
            self.bar.__enter__()
            self.task = self.bar.add_task("", total=total, completed=done)
        else:
            self.bar.update(self.task, completed=done, total=total)
        self.done = done

    def note(self, text: str) -> None:
        console = self.bar.console if self.bar is not None else Console(stderr=True)
        console.print(text, markup=False, highlight=False, soft_wrap=True)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)
        return False


class _Rate(ProgressColumn):
    """A rich column: the task's rate, 'N unit/s'."""

    def __init__(self, unit: str):
        super().__init__()
        self.unit = unit

    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:.2g} {self.unit}/s" if speed else f"- {self.unit}/s", style="progress.data.speed")
