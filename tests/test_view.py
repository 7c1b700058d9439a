"""The live view without a browser: the frame message, the server (its page, two tabs on one stream, commands),
and a replay that gives the offline poses, also across a seek."""

from __future__ import annotations

import asyncio
import json
import socket
import urllib.request

import numpy as np
import pytest
from conftest import EXAMPLES
from websockets.asyncio.client import connect

from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.floor import Floor
from floorloc.localization import Options, localize
from floorloc.sim import simulate
from floorloc.view.encode import VIEW_PARTICLES, Status, decode_frame, frame_header, frame_message, scene
from floorloc.view.replay import Replay
from floorloc.view.server import ViewServer, is_loopback

SIM = EXAMPLES / "paper_sim.toml"


@pytest.fixture(scope="module")
def floor():
    return Floor(load_config(SIM))


@pytest.fixture(scope="module")
def run(floor):
    return simulate(floor, "figure8", 1.5, rng=np.random.default_rng(4))


def _header(k=3, reset=False):
    return frame_header(
        k,
        1.25,
        np.array([0.5, 0.6, 1.0]),
        np.diag([1e-6, 2e-6, 1e-3]),
        np.array([1.0, np.nan, 3.0]),
        ess=512.0,
        chi2=np.inf,
        relocalized=True,
        status=Status(rate=20.0, faults={"corrupted": 2}),
        mass=10.0,
        reset=reset,
    )


def test_a_frame_message_decodes_to_its_header_and_a_float32_subsample():
    cloud = np.random.default_rng(0).uniform(0, 1, (10_000, 5))
    header, got = decode_frame(frame_message(_header(), cloud))
    assert header["k"] == 3 and header["readings"] == [1.0, None, 3.0] and header["chi2"] is None
    assert header["status"]["faults"] == {"corrupted": 2} and header["relocalized"] is True
    assert got.dtype == np.float32 and got.shape == (VIEW_PARTICLES, 3)
    assert np.array_equal(got, cloud[:: 10_000 // VIEW_PARTICLES, :3].astype(np.float32))
    # a small cloud goes whole; none is an empty block
    assert decode_frame(frame_message(_header(), cloud[:7]))[1].shape == (7, 3)
    assert decode_frame(frame_message(_header(), None))[1].shape == (0, 3)


def test_the_scene_draws_panels_supports_sensors_and_the_footprint(floor):
    s = scene(floor, duration=4.0)
    assert s["extent"] == [1.2, 1.2] and s["panels"] == [1, 1] and len(s["sensors"]) == 9
    assert {tuple(w) for w in s["robot"]["footprint"]} == {tuple(w) for w in s["robot"]["wheels"]}
    tiled = Floor(load_config(EXAMPLES / "raised_floor.toml"))
    t = scene(tiled)
    assert t["panels"][0] * t["panel"][0] == pytest.approx(t["extent"][0]) and max(t["panels"]) > 1
    json.dumps(t, allow_nan=False)  # the page gets valid JSON


def test_loopback_is_what_binds_without_a_flag():
    assert all(map(is_loopback, ("127.0.0.1", "127.0.1.1", "::1", "localhost")))
    assert not any(map(is_loopback, ("0.0.0.0", "192.168.1.4", "example.org", "::")))


def test_two_tabs_get_the_same_stream_and_commands_reach_the_run(floor):
    got_commands = []
    with ViewServer("127.0.0.1", 0, on_command=got_commands.append) as server:
        server.set_scene(scene(floor))
        page = urllib.request.urlopen(server.url, timeout=5)
        assert page.headers["Content-Type"].startswith("text/html") and b"view.js" in page.read()
        js = urllib.request.urlopen(server.url + "view.js", timeout=5).read()
        assert b"new WebSocket" in js and b"http" not in js.replace(b"https:", b"")  # nothing fetched elsewhere
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(server.url + "../etc/passwd", timeout=5)

        async def tab(n):
            async with connect(server.url.replace("http", "ws") + "ws") as ws:
                first = [json.loads(await ws.recv()) for _ in range(2)]
                assert [m["type"] for m in first] == ["scene", "trail"]
                await ws.send("not json")
                await ws.send(json.dumps({"cmd": "seek", "t": 1.5}))
                return [decode_frame(await asyncio.wait_for(ws.recv(), 5))[0]["k"] for _ in range(n)]

        async def both():
            tabs = [asyncio.ensure_future(tab(30)) for _ in range(2)]
            while server.clients < 2:
                await asyncio.sleep(0.01)
            step_cloud = np.zeros((50, 3))
            for k in range(30):
                header = _header(k)
                server.publish(frame_message(header, step_cloud), (0.5, 0.5))
                await asyncio.sleep(0.002)
            return await asyncio.gather(*tabs)

        a, b = asyncio.run(both())
    assert a == b == list(range(30))
    assert server.dropped == 0 and server.bad_commands == 2
    assert got_commands == [{"cmd": "seek", "t": 1.5}] * 2


def test_a_port_in_use_is_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(FloorlocError, match=rf"^--view-port {port}: cannot serve on 127.0.0.1:{port} \(in use\)$"):
            ViewServer("127.0.0.1", port).start()


def test_a_replay_gives_the_offline_poses_and_a_seek_the_same_ones(floor, run):
    options = Options(particles=400)
    offline = localize(floor, run.t, run.readings, run.controls, seed=2, options=options)
    steps = []

    def sink(step, status):
        steps.append((step.k, step.reset, step.pose.copy(), step.truth))
        if step.k == 20 and len(steps) == 21:
            player.command({"cmd": "seek", "t": float(run.t[10] - run.t[0])})

    truth = list(run.truth)
    player = Replay(floor, run.t, run.readings, run.controls, options=options, seed=2, speed=None, truth=truth)
    player.sinks.append(sink)
    assert player.run() == 21 + len(run.t) - 10
    ks = [k for k, *_ in steps]
    assert ks == list(range(21)) + list(range(10, len(run.t)))
    assert [r for _, r, *_ in steps].count(True) == 2 and steps[21][1]  # the start and the seek reset the trail
    poses = np.array([p for _, _, p, _ in steps])
    assert np.allclose(poses[:21], offline.poses[:21], atol=1e-12)
    assert np.allclose(poses[21:], offline.poses[10:], atol=1e-12)  # the pipeline again from the start
    assert np.array_equal(steps[5][3], run.truth[5])


def test_a_replay_of_a_recording_with_sample_times_reads_each_channel_at_its_own_time(floor):
    """A realistic run carries each channel's sample time: the replay's poses are localize's with them, and differ
    from those that ignore them (the times reach the filter)."""
    real = simulate(floor, "figure8", 1.0, rng=np.random.default_rng(5), realistic=True)
    assert real.sample_times is not None
    options = Options(particles=300)
    offline = localize(
        floor, real.t, real.readings, real.controls, seed=3, options=options, sample_times=real.sample_times
    )
    plain = localize(floor, real.t, real.readings, real.controls, seed=3, options=options)
    poses = []
    player = Replay(
        floor, real.t, real.readings, real.controls, options=options, seed=3, speed=None, sample_times=real.sample_times
    )
    player.sinks.append(lambda step, status: poses.append(step.pose.copy()))
    assert player.run() == len(real.t)
    assert np.allclose(np.array(poses), offline.poses, atol=1e-12)
    assert not np.allclose(offline.poses, plain.poses, atol=1e-9)
