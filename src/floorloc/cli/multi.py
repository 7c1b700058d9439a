"""Several robots on one floor (a config with ``[[robots]]``, or ``localize --robots auto``): what ``simulate``,
``localize`` and ``evaluate`` do for them.  The commands stay in ``runs`` and ``evaluate`` and hand over here
when the config (or the ground truth) has several robots; the work is the library's (``floorloc.sim.multi``,
``floorloc.filters.multi``, ``floorloc.evaluation.multi``).

Per-robot options are ``ID=VALUE``, one per robot, the id one of the config's: ``--trajectory r1=circle``,
``--payload r2=2:4,6:0``, ``--controls r1=run/controls_r1.csv``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path

import click
import numpy as np

from floorloc import __version__
from floorloc.cli.options import parse_trajectory
from floorloc.errors import FloorlocError, quote
from floorloc.floor import Floor
from floorloc.io.files import check_output_dir, write_tree

#: ``--robots auto`` names its tracks track<k> (their files track<k>.tum, track<k>.mass.csv).
TRACK_PREFIX = "track"


def robot_values(values: Sequence[str], option: str, ids: Sequence[str]) -> dict[str, str]:
    """``ID=VALUE`` strings -> {id: value}, in the order given.

    A value without ``=`` or an id given twice is a usage error; an id that is no robot of the config a
    FloorlocError (one line naming the option, the id and the robots there are).
    """
    out: dict[str, str] = {}
    for text in values:
        rid, sep, value = text.partition("=")
        if not sep or not rid or not value:
            raise click.BadParameter(f"{text!r}: expected ID=VALUE, ID one of the config's robots", param_hint=option)
        if rid not in ids:
            raise FloorlocError(f"{option} {text}: {quote(rid)} is no robot of the config (robots: {', '.join(ids)})")
        if rid in out:
            raise click.BadParameter(f"{text!r}: robot {rid!r} given twice", param_hint=option)
        out[rid] = value
    return out


def parse_payload(text: str, option: str = "--payload") -> list[tuple[float, float]]:
    """``T:KG,T:KG...`` -> [(t [s], extra mass [kg]), ...]; a usage error when malformed."""
    steps = []
    for part in text.split(","):
        when, sep, kg = part.partition(":")
        try:
            step = (float(when), float(kg))
        except ValueError:
            step = None
        if not sep or step is None or not all(math.isfinite(v) for v in step):
            raise click.BadParameter(f"{text!r}: expected T:KG[,T:KG...], times [s] and masses [kg]", param_hint=option)
        steps.append(step)
    return steps


# ----------------------------------------------------------------------------- simulate


def simulate_several(cfg, trajectory, payload, duration, rate, seed, realistic, kidnap, out) -> None:
    """``floorloc simulate`` for a config with [[robots]]: frames.csv and each robot's files in ``out``."""
    from floorloc.io.runs import multi_run_names, write_multi_run
    from floorloc.sim.multi import simulate_many

    if kidnap is not None:
        raise click.UsageError("--kidnap carries one robot ([robot]); this config has several ([[robots]])")
    ids = [r.id for r in cfg.robots]
    given = robot_values(trajectory, "--trajectory", ids)
    missing = [i for i in ids if i not in given]
    if missing:
        raise click.BadParameter(
            f"no trajectory for robot {missing[0]!r}: give --trajectory ID=SPEC for each of {', '.join(ids)}",
            param_hint="--trajectory",
        )
    specs = {rid: parse_trajectory(given[rid]) for rid in ids}
    steps = {rid: parse_payload(v) for rid, v in robot_values(payload, "--payload", ids).items()}
    check_output_dir(out, "--out", files=multi_run_names(ids))
    run = simulate_many(
        Floor(cfg), specs, duration, rate, rng=np.random.default_rng(seed), payloads=steps, realistic=realistic
    )
    write_multi_run(run, out)
    click.echo(
        f"{len(run.t)} frames of {len(ids)} robots ({', '.join(ids)}) written to {out}/ "
        "(frames.csv, groundtruth_<id>.tum, controls_<id>.csv, mass_<id>.csv)"
    )


# ----------------------------------------------------------------------------- localize


def robot_specs(floor: Floor):
    """The filter's description of every robot of the floor (``floorloc.filters.multi.RobotSpec``)."""
    from floorloc.filters.multi import RobotSpec

    return [RobotSpec(r.id, r.wheels, r.unit_loads, r.mass, r.payload) for r in floor.robots]


def estimate_files(results: dict, out: Path, comment: str) -> dict[str, str]:
    """The texts of ``<id>.tum`` and ``<id>.mass.csv`` for each track (``TrackResult``), by file name."""
    from floorloc.io.recordings import mass_text, tum_text

    files = {}
    for rid, res in results.items():
        files[f"{rid}.tum"] = tum_text(out / f"{rid}.tum", res.t, res.poses, comment)
        files[f"{rid}.mass.csv"] = mass_text(out / f"{rid}.mass.csv", res.t, res.mass, res.mass_std)
    return files


def localize_several(cfg, frames, controls, robots, method, seed, out, opts) -> None:
    """``floorloc localize`` for several robots: a [[robots]] config (each with its controls or none), or
    ``--robots auto`` (the config's [robot] type, put down and lifted off at unknown times)."""
    from floorloc.bench.acquisition import recording_columns
    from floorloc.io.recordings import read_controls, read_frames
    from floorloc.localization import controls_for_frames

    if method != "pf":
        raise click.UsageError(f"--method {method}: several robots are localized by the particle filter (pf) only")
    auto = robots == "auto"
    if auto:
        if cfg.robots is not None:
            raise click.UsageError("--robots auto tracks robots of the config's one [robot] type; it has [[robots]]")
        if controls:
            raise click.UsageError("--robots auto runs without controls (the robots' identities are unknown)")
        check_output_dir(out, "--out")
        ids = []
    else:
        ids = [r.id for r in cfg.robots]
        controls = robot_values(controls, "--controls", ids)
        check_output_dir(out, "--out", files=[f"{i}{ext}" for i in ids for ext in (".tum", ".mass.csv")])
    rec = read_frames(frames, sensor_ids=cfg.sensor_ids, extra_columns=recording_columns(cfg.sensor_ids))
    if len(rec.t) == 0:
        raise FloorlocError(f"{frames}: no frames after the header (an empty recording)")
    u = {}
    for rid in ids:
        if rid in controls:
            t_u, rows = read_controls(controls[rid])
            u[rid] = controls_for_frames(rec.t, t_u, rows)
        else:
            u[rid] = None
    fl = Floor(cfg)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    if auto:
        from floorloc.filters.multi import RobotSpec, localize_auto

        r = fl.robots[0]
        spec = RobotSpec(r.id, r.wheels, r.unit_loads, r.mass, r.payload)
        found = localize_auto(fl, spec, rec.t, rec.readings, opts, rng)
        results = {k if str(k).startswith(TRACK_PREFIX) else f"{TRACK_PREFIX}{k}": res for k, res in found.items()}
    else:
        from floorloc.filters.multi import localize_many

        results = localize_many(fl, robot_specs(fl), rec.t, rec.readings, u, opts, rng)
    elapsed = time.perf_counter() - t0
    how = "--robots auto" if auto else "--robots config"
    files = estimate_files(results, Path(out), f"floorloc {__version__} localize {how} --seed {seed}")
    write_tree(out, files)
    what = f"{len(results)} tracks" if auto else f"{len(results)} robots"
    click.echo(
        f"pf: {what} over {len(rec.t)} frames in {elapsed:.2f} s "
        f"({1e3 * elapsed / max(1, len(rec.t)):.2f} ms/frame); written to {out}/ "
        + ("(track<k>.tum, track<k>.mass.csv)" if auto else "(<id>.tum, <id>.mass.csv)")
    )
