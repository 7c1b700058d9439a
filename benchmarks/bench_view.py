"""The live view's cost per frame: what the server spends to serialize and send a frame of 10^4 particles.

    python benchmarks/bench_view.py [--particles 10000] [--frames 2000] [--stream 200] [--clients 2] [--json]

Two figures, on examples/paper_sim.toml's floor and a cloud of 10^4 particles (drawn once, seeded):
  * encode: ``view.server.Publisher`` on the run's thread (the frame's JSON header, the float32 subsample, the
    hand-off to the server's loop), median and 99th percentile over --frames calls, no tab open;
  * stream: --stream frames published at 20 Hz to --clients tabs (websocket clients in another process), the
    server process's CPU time (its run thread and its asyncio loop together) per frame, and whether every tab
    received every frame (none dropped on loopback);
  * mcap: the same frames logged to an MCAP file (``view.foxglove.FoxgloveSink``, 500 particles a frame), CPU
    time per frame, where the [foxglove] extra is installed.
The target (issue 13): <= 2 ms a frame at 20 Hz with 10^4 particles.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from floorloc.config import load_config
from floorloc.floor import Floor
from floorloc.view.encode import Status, scene
from floorloc.view.replay import Step
from floorloc.view.server import Publisher, ViewServer

ROOT = Path(__file__).resolve().parents[1]

CLIENT = """
import asyncio, sys
from websockets.asyncio.client import connect
async def tab(url, n):
    got = 0
    async with connect(url, max_size=None) as ws:
        print("open", flush=True)
        while got < n:
            m = await asyncio.wait_for(ws.recv(), 10)
            got += isinstance(m, bytes)
    return got
async def main(url, n, k):
    print(*await asyncio.gather(*(tab(url, n) for _ in range(k))), flush=True)
asyncio.run(main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3])))
"""


def steps(floor: Floor, n: int, count: int, rng: np.random.Generator):
    """count Steps of a cloud of n particles (n, 5) about the floor's middle, readings (S,) [N] near the weight's
    share per cell."""
    lx, ly = floor.cfg.extent
    cloud = np.column_stack(
        [rng.normal(lx / 2, 0.01, n), rng.normal(ly / 2, 0.01, n), rng.uniform(-np.pi, np.pi, n), np.zeros((n, 2))]
    )
    share = floor.robot.weight / max(1, len(floor.load_cells))
    for k in range(count):
        z = share + rng.normal(0, 0.1, len(floor.sensor_ids))
        pose = cloud[k % n, :3]
        cov = np.diag([1e-8, 1e-8, 1e-4])
        yield Step(k, 0.05 * k, pose, cov, z, n / 2, 9.5, False, cloud, pose + 1e-4, True, k == 0)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=10_000)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--stream", type=int, default=200)
    ap.add_argument("--clients", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    floor = Floor(load_config(ROOT / "examples" / "paper_sim.toml"))
    rng = np.random.default_rng(args.seed)
    status = Status(rate=20.0)

    with ViewServer("127.0.0.1", 0) as server:
        server.set_scene(scene(floor))
        pub = Publisher(server, floor)
        times = []
        for step in steps(floor, args.particles, args.frames, rng):
            t0 = time.perf_counter()
            pub(step, status)
            times.append(time.perf_counter() - t0)
        encode_ms = 1e3 * np.array(times)
        size = len(json.dumps(scene(floor)))
        # stream: tabs in another process; this process's CPU time per frame at 20 Hz
        url = server.url.replace("http", "ws") + "ws"
        tabs = subprocess.Popen(
            [sys.executable, "-c", CLIENT, url, str(args.stream), str(args.clients)], stdout=subprocess.PIPE, text=True
        )
        for _ in range(args.clients):
            assert tabs.stdout.readline().strip() == "open"
        while server.clients < args.clients:
            time.sleep(0.01)
        cpu0, wall0 = time.process_time(), time.monotonic()
        for k, step in enumerate(steps(floor, args.particles, args.stream, rng)):
            pub(step, status)
            delay = wall0 + (k + 1) / 20.0 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        received = [int(v) for v in tabs.stdout.readline().split()]
        cpu = time.process_time() - cpu0
        tabs.wait(timeout=10)
        frame_bytes = len(pub.last_message)
    mcap_ms = None
    try:
        import tempfile

        from floorloc.view.foxglove import FoxgloveSink

        with tempfile.TemporaryDirectory() as tmp:
            sink = FoxgloveSink(floor, mcap=Path(tmp) / "bench.mcap")
            mcap_cpu = []
            for step in steps(floor, args.particles, args.stream, rng):
                t0 = time.thread_time()
                sink(step, status)
                mcap_cpu.append(time.thread_time() - t0)
            sink.close()
        mcap_ms = float(np.median(mcap_cpu) * 1e3)
    except ImportError:
        pass
    result = {
        "mcap_ms_median": mcap_ms,
        "particles": args.particles,
        "sent_particles": pub.particles,
        "encode_ms_median": float(np.median(encode_ms)),
        "encode_ms_p99": float(np.percentile(encode_ms, 99)),
        "stream_cpu_ms_per_frame": 1e3 * cpu / args.stream,
        "stream_frames": args.stream,
        "clients": args.clients,
        "received": received,
        "dropped": server.dropped,
        "scene_bytes": size,
        "frame_bytes": frame_bytes,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{args.particles} particles ({pub.particles} sent, {frame_bytes} B a frame): encode + hand-off "
            f"{result['encode_ms_median']:.3f} ms median, {result['encode_ms_p99']:.3f} ms p99 over {args.frames};\n"
            f"streaming {args.stream} frames at 20 Hz to {args.clients} tabs: {result['stream_cpu_ms_per_frame']:.3f}"
            f" ms CPU a frame (server process), received {received}, dropped {server.dropped}"
            + ("" if mcap_ms is None else f";\nMCAP file: {mcap_ms:.3f} ms CPU a frame (median)")
        )
    return result


if __name__ == "__main__":
    main()
