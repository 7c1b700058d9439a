"""The design bound against the number of load cells, the search against the regular grid and Kammer's
effective independence, and (``--track SEEDS``) whether the bound predicts the particle filter.

    python benchmarks/bench_design.py [--counts 4,6,9,12,16] [--density 550] [--spacing 0.05]
                                      [--plot cells.png] [--track 20] [--workers 2]

Floor: examples/paper_sim.toml with ``[plate] density`` set (plywood, ~550 kg/m^3), candidates on a
--spacing grid over the plate, the design poses drawn with seed 0.  For every count: the chosen layout
(``floorloc.design.layout.greedy_swap``), the best admissible regular grid on the candidates and
effective independence, each scored exactly (design bound [mm], least compression [N]).
--track: the chosen 9-cell layout and the best 3 x 3 grid simulated and localized with ``pf`` (white
noise, the accuracy table's figure-8, ``floorloc.evaluation.run_scenario``) over that many seeds.
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import tomli_w  # noqa: E402

from floorloc.config import load_config, parse_config, read_toml  # noqa: E402
from floorloc.design import layout as lay  # noqa: E402
from floorloc.evaluation import accuracy_table, run_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--counts", default="4,6,9,12,16")
    ap.add_argument("--density", type=float, default=550.0, help="[kg/m^3]; plywood")
    ap.add_argument("--spacing", type=float, default=0.05, help="candidate grid [m]")
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--track", type=int, default=0, help="seeds of the pf check (0: none)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--particles", type=int, default=None)
    args = ap.parse_args()
    path = ROOT / "examples" / "paper_sim.toml"
    raw = read_toml(path)
    raw["plate"]["density"] = args.density
    cfg = parse_config(raw)
    cand = lay.grid_candidates(cfg.extent, args.spacing)
    counts = [int(c) for c in args.counts.split(",")]
    own, _, _ = lay.direct_figures(cfg, *_poses(cfg))
    print(f"paper's 3 x 3 layout: design bound {own * 1e3:.4f} mm")
    print(f"{'cells':>5s} {'chosen':>9s} {'grid':>9s} {'EfI':>9s}  [mm; * = not admissible]  search [s wall, s CPU]")
    table = {"chosen": [], "best regular grid": [], "effective independence": []}
    layouts = {}
    for n in counts:
        t0, c0 = time.perf_counter(), time.process_time()
        pr = lay.setup(cfg, n, "load_cell", cand)
        res = lay.search(pr)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        grid = lay.best_of(pr, lay.regular_grids(pr, n))
        efi = lay.finish(pr.model, lay.effective_independence(pr.model, pr.free, n, "load_cell"), "load_cell")
        row = [res, grid[1] if grid else None, efi]
        for key, d in zip(table, row):
            table[key].append(np.nan if d is None or not d.admissible else d.bound)
        cells = " ".join(
            "        -" if d is None else f"{d.bound * 1e3:8.4f}{' ' if d.admissible else '*'}" for d in row
        )
        low = res.compression.min()
        print(
            f"{n:5d} {cells}  {seconds:6.1f} {cpu:6.1f}  ({res.evaluations:,} layouts, least compression {low:.2f} N)",
            flush=True,
        )
        layouts[n] = (pr, res, grid)
    if args.plot:
        from floorloc.plots import cell_count_figure

        cell_count_figure(counts, table, args.plot)
        print(f"figure written to {args.plot}")
    if args.track and 9 in layouts:
        pr, res, grid = layouts[9]
        with tempfile.TemporaryDirectory() as tmp:
            for label, chosen in (("chosen", res.chosen), ("best 3 x 3 grid", grid[1].chosen)):
                out = Path(tmp) / f"{label.split()[0]}.toml"
                out.write_text(tomli_w.dumps(lay.layout_config(raw, pr, chosen)))
                load_config(out)
                with ProcessPoolExecutor(args.workers) as pool:
                    figures = run_scenario(
                        "white", ("pf",), range(args.track), 10.0, args.particles, out, mapper=pool.map
                    )
                print(f"\n== {label}, pf, white noise, {args.track} seeds")
                print(accuracy_table(figures))


def _poses(cfg):
    wheels = np.array(cfg.robot.wheels)
    return lay.design_poses(cfg.extent, wheels, lay.DESIGN_POSES, np.random.default_rng(0)), lay.check_poses(
        cfg.extent, wheels
    )


if __name__ == "__main__":
    main()
