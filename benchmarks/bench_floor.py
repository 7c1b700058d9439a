"""Speed of the floor model: the batch evaluator against the paper's per-pose FEM solve.

    python benchmarks/bench_floor.py [--poses N] [--json]

One process, one core, the same poses of examples/paper_sim.toml for both:
  * batch evaluator: exact influence fields (reciprocity), numba kernel;
  * per-pose solve: the paper's approach at its best, K factorized once,
    then per pose the consistent load vector, one back-solve, the readings;
and the time to precompute the influence field of a 100 x 100-element plate
with 9 sensors (assembly, factorization, 9 solves, per-element coefficients).
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")  # one core, before numpy and numba load

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from floorloc.config import load_config, parse_config  # noqa: E402
from floorloc.floor import Floor  # noqa: E402
from floorloc.plate.influence import InfluenceField  # noqa: E402
from floorloc.plate.model import PlateModel  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def random_poses(rng, n, floor: Floor) -> np.ndarray:
    lx, ly = floor.cfg.plate.size
    reach = np.hypot(*np.abs(floor.robot.wheels).max(axis=0))
    return np.column_stack([rng.uniform(reach, lx - reach, n), rng.uniform(reach, ly - reach, n), rng.uniform(-np.pi, np.pi, n)])


def plate_100x100() -> dict:
    """A 1 m plate, 0.01 m elements, a 3 x 3 grid of load cells on the grid lines: exactly 100 x 100 elements."""
    sensors = [
        {"id": f"s{3 * j + i + 1}", "kind": "load_cell", "position": [0.25 * (i + 1), 0.25 * (j + 1)],
         "stiffness": 2e6, "noise_std": 0.02}
        for j in range(3) for i in range(3)
    ]
    return {"plate": {"size": [1.0, 1.0], "thickness": 0.02, "youngs_modulus": 1e10, "poisson_ratio": 0.3,
                      "element_size": 0.01, "edges": "free"}, "sensors": sensors}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--poses", type=int, default=1_000_000, help="poses for the batch evaluator")
    ap.add_argument("--solves", type=int, default=2_000, help="poses for the per-pose solve")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    floor = Floor(load_config(ROOT / "examples" / "paper_sim.toml"), use_cache=False)
    rng = np.random.default_rng(0)
    poses = random_poses(rng, args.poses, floor)
    out = np.empty((len(poses), len(floor.sensor_ids)))
    floor.pose_readings(poses[:100], out=out[:100])  # JIT compile outside the timing
    t_batch = best_of(lambda: floor.pose_readings(poses, out=out), 5)

    model, robot = floor.model, floor.robot
    model.factor  # factorize once, outside the timing: the per-pose approach's best case
    few = poses[: args.solves]
    wheels = robot.wheel_positions(few)

    def per_pose():
        return np.array([model.readings(model.solve_loads(w, robot.loads)) for w in wheels])

    t_solve = best_of(per_pose, 3)
    direct = per_pose()
    agree = float(np.abs(direct - out[: len(few)]).max() / np.abs(direct).max())

    cfg100 = parse_config(plate_100x100())

    def precompute():
        m = PlateModel(cfg100)
        return InfluenceField.from_model(m), m

    field100, m100 = precompute()
    t_pre = best_of(precompute, 3)

    result = {
        "config": "examples/paper_sim.toml",
        "elements": model.mesh.n_elements,
        "dofs": int(model.mesh.n_dofs),
        "sensors": len(floor.sensor_ids),
        "wheels": len(robot.wheels),
        "influence_poses_per_s": args.poses / t_batch,
        "fem_poses_per_s": len(few) / t_solve,
        "speedup": (args.poses / t_batch) / (len(few) / t_solve),
        "max_rel_difference": agree,
        "precompute_100x100_s": t_pre,
        "precompute_100x100_elements": m100.mesh.n_elements,
        "precompute_100x100_dofs": int(m100.mesh.n_dofs),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"floor: {result['config']}, {result['elements']} elements, {result['dofs']} DOFs, "
          f"{result['sensors']} sensors, {result['wheels']} wheels; one core")
    print(f"batch evaluator (influence fields): {result['influence_poses_per_s']:>12,.0f} poses/s")
    print(f"per-pose FEM solve (K factorized once): {result['fem_poses_per_s']:>8,.0f} poses/s")
    print(f"speedup: {result['speedup']:,.0f}x; largest difference {agree:.1e} (relative)")
    print(f"influence field of a {m100.mesh.nx} x {m100.mesh.ny}-element plate ({result['precompute_100x100_dofs']:,} DOFs), "
          f"9 sensors: {t_pre:.3f} s")


if __name__ == "__main__":
    main()
