"""Sweeps: the same tasks give the same rows in this process and on a Dask cluster; a restart skips what
is done."""

from __future__ import annotations

import pytest
from conftest import require

from floorloc import sweep

SPEC = """configs = ["paper_sim.toml"]
scenarios = ["white"]
methods = ["pf", "cop"]
particles = [300]
seeds = [0, {stop}]
duration = 1.0
"""


def _spec(tmp_path, stop: int):
    path = tmp_path / f"spec{stop}.toml"
    path.write_text(SPEC.format(stop=stop))
    return sweep.load_spec(path)


def _figures(rows):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("local")
    tasks = _spec(tmp, 2)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FLOORLOC_CACHE_DIR", str(tmp / "cache"))
        rows, ran = sweep.run_sweep(tasks, tmp / "out", workers=1)
    return tmp, tasks, rows, ran


def test_a_sweep_on_a_dask_cluster_gives_the_local_rows(local, tmp_path, monkeypatch):
    require("distributed", "the sweep's Dask executor (pip install floorloc[dask])")
    from distributed import Client, LocalCluster

    tmp, tasks, rows, ran = local
    # The same influence field (a worker thread that builds its own may round its last bits differently)
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(tmp / "cache"))
    assert ran == 4 and [r["task"] for r in rows] == [t.key for t in tasks]
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None)
    with cluster, Client(cluster) as client:
        dask_rows, dask_ran = sweep.run_sweep(_spec(tmp_path, 2), tmp_path / "out", client=client)
    assert dask_ran == 4
    assert _figures(dask_rows) == _figures(rows)
    pooled_dask, pooled_local = sweep.pooled(tasks, dask_rows), sweep.pooled(tasks, rows)
    for group in pooled_local:
        for m, fig in pooled_local[group].items():
            assert {k: v for k, v in pooled_dask[group][m].items() if k != "seconds_per_run"} == {
                k: v for k, v in fig.items() if k != "seconds_per_run"
            }
    # and read back from results.csv, the rows are the same numbers
    assert _figures(sweep.finished_rows(tmp_path / "out")[t.key] for t in tasks) == _figures(rows)


def test_a_restarted_sweep_runs_only_the_tasks_not_done(local):
    tmp, tasks, rows, _ = local
    more = _spec(tmp, 3)
    seen = []
    all_rows, ran = sweep.run_sweep(more, tmp / "out", workers=1, progress=lambda d, n: seen.append((d, n)))
    assert ran == 2 and seen[0] == (4, 6) and seen[-1] == (6, 6)
    assert _figures(all_rows[:2]) == _figures(rows[:2])  # seed 0 and 1 of pf, read back from results.csv
    lines = (tmp / "out" / sweep.RESULTS).read_text().splitlines()
    assert len(lines) == 1 + 6 and lines[0].startswith("task,config,")
    figures = sweep.pooled(more, all_rows)
    (group,) = figures
    assert figures[group]["pf"]["runs"] == 3 and figures[group]["cop"]["runs"] == 3
