"""Soak of the bench path: `floorloc fake-board --speed X` recorded by `floorloc record` for an hour of board time.

    python benchmarks/bench_soak.py [--board-seconds 3600] [--speed 40] [--fault-every 60] [--out DIR]

The fake board (examples/paper_sim.toml, its robot driving a realistic figure-8) runs --speed times faster
than real time, so an hour of board time takes --board-seconds / --speed seconds; every --fault-every
seconds of board time it corrupts one line, truncates one and sends 200 bytes of garbage.  `floorloc record`
keeps every frame.  Reported: each process's resident memory (VmRSS) a few seconds in and at the end, and
its peak (VmHWM); the frames kept against those the board sent intact; the faults the reader counted
against those injected (each corrupted or truncated line is one corrupted message and one dropped frame);
and whether `floorloc localize` of the recording (its first --replay-frames frames, twice, one seed) gives
the same estimates both times.  Nothing of this is timed in the tests; run it by hand.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "paper_sim.toml"
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]


def memory(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM [kB] of a process (Linux /proc)."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--board-seconds", type=float, default=3600.0)
    ap.add_argument("--speed", type=float, default=40.0)
    ap.add_argument("--fault-every", type=float, default=60.0)
    ap.add_argument("--replay-frames", type=int, default=400)
    ap.add_argument("--out", type=Path, help="keep the recording here (default: a temporary folder)")
    args = ap.parse_args()
    work = Path(args.out or tempfile.mkdtemp(prefix="floorloc-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    faults = int(args.board_seconds // args.fault_every) - 1
    events = "; ".join(
        f"{k * args.fault_every:g} corrupt 1; {k * args.fault_every + 1:g} truncate 1; "
        f"{k * args.fault_every + 2:g} garbage 200"
        for k in range(1, faults + 1)
    )
    board = subprocess.Popen(
        [*CLI, "fake-board", str(CONFIG), "--realistic", "--speed", str(args.speed), "--duration", "120"]
        + ["--calibration-out", str(work / "cal.toml"), "--events", events],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    port = board.stdout.readline().strip()
    frames = int(args.board_seconds * 20)
    t0 = time.monotonic()
    rec = subprocess.Popen(
        [*CLI, "record", str(CONFIG), "--port", port, "--calibration", str(work / "cal.toml")]
        + ["--out", str(work / "rec"), "--max-frames", str(frames)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(5.0)
    start = {"board": memory(board.pid), "record": memory(rec.pid)}
    end = {}
    while rec.poll() is None:
        try:
            end = {"board": memory(board.pid), "record": memory(rec.pid)}
        except FileNotFoundError:
            break
        time.sleep(1.0)
    _, rec_err = rec.communicate()
    wall = time.monotonic() - t0
    board.terminate()
    _, board_err = board.communicate(timeout=30)
    kept = int(re.search(r"(\d+) frames kept", rec_err)[1])
    counts = {k: int(v) for v, k in re.findall(r"(\d+) (corrupted|dropped|resets|garbage bytes)", rec_err)}
    lines = (work / "rec" / "frames.csv").read_text().splitlines()
    # Replay: localize the start of the recording twice with one seed.
    head = work / "head.csv"
    head.write_text("\n".join(lines[: args.replay_frames + 1]) + "\n")
    ests = []
    for k in range(2):
        est = work / f"est{k}.tum"
        subprocess.run([*CLI, "localize", str(CONFIG), str(head), "--out", str(est), "--seed", "3"], check=True)
        ests.append(est.read_text())
    report = {
        "board_seconds": args.board_seconds,
        "speed": args.speed,
        "wall_seconds": round(wall, 1),
        "frames_asked": frames,
        "frames_kept": kept,
        "rows_in_file": len(lines) - 1,
        "faults_injected": {"corrupt": faults, "truncate": faults, "garbage_bytes": 200 * faults},
        "reader_counts": counts,
        "memory_kB_start": start,
        "memory_kB_end": end,
        "replay_identical": ests[0] == ests[1],
        "header_has_sample_times": lines[0].split(",")[-1].startswith("t_"),
        "board_errors": "error:" in board_err,
    }
    print(json.dumps(report, indent=1))
    if not args.out:
        for p in sorted(work.rglob("*"), reverse=True):
            p.unlink() if p.is_file() else p.rmdir()
        work.rmdir()


if __name__ == "__main__":
    main()
