"""The run as robotics tools read it: ``localize --mcap`` and ``replay --mcap`` read back with the ``mcap``
package (channels, schemas, counts, timestamps, the poses themselves), and ``replay --foxglove`` to a client
of Foxglove's WebSocket protocol that subscribes to the estimate."""

from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import EXAMPLES, require

from floorloc.cli import cli
from floorloc.io.recordings import read_tum

require("foxglove", "--mcap and --foxglove write through foxglove-sdk (the [foxglove] extra)")
mcap_reader = require("mcap.reader", "the MCAP files are read back with the mcap package")

SIM = str(EXAMPLES / "paper_sim.toml")
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]
CHANNELS = {
    "/floorloc/estimate": "foxglove.PoseInFrame",
    "/floorloc/truth": "foxglove.PoseInFrame",
    "/floorloc/particles": "foxglove.PosesInFrame",
    "/floorloc/floor": "foxglove.SceneUpdate",
    "/floorloc/robot": "foxglove.SceneUpdate",
    "/floorloc/readings": "floorloc.Readings",
    "/floorloc/status": "floorloc.Status",
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcap") / "run"
    res = CliRunner().invoke(cli, ["simulate", SIM, "--duration", "2", "--seed", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def read_mcap(path):
    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        summary = reader.get_summary()
        messages = [(ch.topic, msg.log_time, msg.data) for _, ch, msg in reader.iter_messages()]
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    return schemas, messages


def test_localize_mcap_holds_every_frame_and_the_same_poses(run_dir, tmp_path):
    args = ["localize", SIM, str(run_dir / "frames.csv"), "--controls", str(run_dir / "controls.csv")]
    args += ["--particles", "600", "--seed", "3"]
    plain = CliRunner().invoke(cli, [*args, "--out", str(tmp_path / "plain.tum")])
    res = CliRunner().invoke(cli, [*args, "--out", str(tmp_path / "est.tum"), "--mcap", str(tmp_path / "run.mcap")])
    assert plain.exit_code == 0 and res.exit_code == 0, res.output
    assert (tmp_path / "plain.tum").read_text() == (tmp_path / "est.tum").read_text()  # the same pipeline
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["est.tum", "plain.tum", "run.mcap"]
    schemas, messages = read_mcap(tmp_path / "run.mcap")
    assert {k: v for k, v in schemas.items() if k != "/floorloc/truth"} == {
        k: v for k, v in CHANNELS.items() if k != "/floorloc/truth"
    }
    t, poses = read_tum(tmp_path / "est.tum")
    by_topic = {topic: [(ts, d) for tp, ts, d in messages if tp == topic] for topic in schemas}
    assert len(by_topic["/floorloc/floor"]) == 1
    for topic in ("/floorloc/estimate", "/floorloc/particles", "/floorloc/robot", "/floorloc/status"):
        assert [ts for ts, _ in by_topic[topic]] == [round(v * 1e9) for v in t], topic
    # each estimate message carries the pose the TUM file has (protobuf doubles, little endian)
    for (_, data), (x, y, _) in zip(by_topic["/floorloc/estimate"], poses):
        assert struct.pack("<d", x) in data and struct.pack("<d", y) in data
    status = [json.loads(d) for _, d in by_topic["/floorloc/status"]]
    assert status[-1]["particles"] == 600 and status[-1]["ess"] > 1 and status[-1]["mass"] == pytest.approx(10, 0.05)
    readings = json.loads(by_topic["/floorloc/readings"][0][1])
    assert list(readings) == [f"s{i}" for i in range(1, 10)]


def test_replay_mcap_adds_the_ground_truth_and_a_failed_run_leaves_no_file(run_dir, tmp_path):
    res = CliRunner().invoke(
        cli, ["replay", SIM, str(run_dir), "--mcap", str(tmp_path / "r.mcap"), "--particles", "300"]
    )
    assert res.exit_code == 0, res.output
    schemas, messages = read_mcap(tmp_path / "r.mcap")
    assert schemas == CHANNELS
    truth = [d for tp, _, d in messages if tp == "/floorloc/truth"]
    _, gt = read_tum(run_dir / "groundtruth.tum")
    assert len(truth) == len(gt) and struct.pack("<d", gt[7, 0]) in truth[7]
    # a recording of an empty floor (every reading 0 N): refused before the first frame, and no file left
    bad = tmp_path / "bad"
    bad.mkdir()
    lines = (run_dir / "frames.csv").read_text().splitlines()
    bad.joinpath("frames.csv").write_text(
        "\n".join([lines[0]] + [ln.split(",", 1)[0] + ",0" * 9 for ln in lines[1:]]) + "\n"
    )
    res = CliRunner().invoke(cli, ["replay", SIM, str(bad), "--mcap", str(tmp_path / "bad.mcap")])
    assert res.exit_code == 1 and "the load cells carry no load" in res.output
    assert not list(tmp_path.glob("bad.mcap*"))


def test_foxglove_websocket_sends_the_estimate_to_a_subscriber(run_dir, tmp_path):
    from websockets.asyncio.client import connect

    tum = tmp_path / "est.tum"
    args = ["--particles", "300", "--seed", "1"]
    res = CliRunner().invoke(
        cli,
        ["localize", SIM, str(run_dir / "frames.csv"), "--controls", str(run_dir / "controls.csv"), "--out", str(tum)]
        + args,
    )
    assert res.exit_code == 0, res.output
    _, poses = read_tum(tum)
    proc = subprocess.Popen(
        [*CLI, "replay", SIM, run_dir, "--foxglove", "--foxglove-port", "0", "--speed", "2", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stderr.readline()
        assert line.startswith("foxglove: ws://127.0.0.1:"), line + proc.stderr.read()
        url = line.split()[1]

        async def subscriber():
            async with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
                channels = {}
                while "/floorloc/estimate" not in channels:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    if msg.get("op") == "advertise":
                        channels |= {c["topic"]: c for c in msg["channels"]}
                est = channels["/floorloc/estimate"]
                assert est["schemaName"] == "foxglove.PoseInFrame" and est["encoding"] == "protobuf"
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": est["id"]}]}))
                got = []
                try:
                    while True:
                        m = await asyncio.wait_for(ws.recv(), 10)
                        if isinstance(m, bytes) and m[0] == 1:  # messageData: op, subscription, log time, payload
                            sub, ns = struct.unpack_from("<IQ", m, 1)
                            got.append((sub, ns, m[13:]))
                except Exception:  # the replay ended and closed the server
                    pass
                return got

        got = asyncio.run(subscriber())
        proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert len(got) >= 10 and {s for s, _, _ in got} == {7}
    ns = [n for _, n, _ in got]
    assert ns == sorted(ns) and ns[-1] == round(2.0e9)  # the last frame's time, t = 2 s
    k = round(ns[-1] / 5e7)
    assert struct.pack("<d", poses[k, 0]) in got[-1][2]  # the replay's pose is localize's
    assert np.isfinite(poses).all()
