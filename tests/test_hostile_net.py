"""The network and MCAP surfaces against hostile input: ``--mcap`` onto special files, pages of other sites at the
view, datagrams that would end the controls listener, listeners off loopback, SIGTERM in the middle of an MCAP
file, and the smaller rough edges.  One case per finding; each failed before its fix.

Special files are made here (FIFOs, links, device nodes as root) in the test's own folder, never the machine's
/dev.  Nothing here asserts on time: a signal is sent once the process has shown it is in the run (its staged
file exists, its first pose is out), and the run is far longer than what the signal needs."""

from __future__ import annotations

import asyncio
import http.client
import io
import json
import logging
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time

import pytest
from click.testing import CliRunner
from conftest import EXAMPLES, require
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from floorloc.cli import cli
from floorloc.io.udp import ControlReceiver
from floorloc.view.server import ViewServer

SIM = str(EXAMPLES / "paper_sim.toml")
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]
BOARD = [SIM, "--port", "/nonexistent/floorloc-port"]  # never opened: what is refused is refused first
ROOT = os.geteuid() == 0
needs_root = pytest.mark.skipif(not ROOT, reason="making a device node (os.mknod) needs root")


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_one_line(res, code: int, message: str) -> None:
    assert res.exit_code == code, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert "Traceback" not in res.output


def read_mcap(data: bytes) -> tuple[int, int, int]:
    """(messages the summary counts, chunk indexes, messages read) of an MCAP file, with the indexed reader."""
    mcap_reader = require("mcap.reader", "the MCAP files are read back with the mcap package")
    reader = mcap_reader.make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None  # finished: a summary section
    return summary.statistics.message_count, len(summary.chunk_indexes), sum(1 for _ in reader.iter_messages())


def topic_count(data: bytes, topic: str) -> int:
    mcap_reader = require("mcap.reader", "the MCAP files are read back with the mcap package")
    return sum(1 for _, ch, _ in mcap_reader.make_reader(io.BytesIO(data)).iter_messages() if ch.topic == topic)


def simulated(tmp_path_factory, duration: float):
    """A simulated run of the paper's floor, ``duration`` s long, seed 2 -> its folder."""
    out = tmp_path_factory.mktemp("net") / "run"
    res = invoke("simulate", SIM, "--duration", str(duration), "--seed", "2", "--out", out)
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    return simulated(tmp_path_factory, 1)


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    """A run far longer than a signal takes to arrive (40 s: a minute or more of localizing)."""
    return simulated(tmp_path_factory, 40)


# ----------------------------------------------------------------------------- --mcap onto special files


def _localize_mcap(run, out, mcap):
    return invoke("localize", SIM, run / "frames.csv", "--particles", "200", "--out", out, "--mcap", mcap)


def test_mcap_onto_a_fifo_a_link_and_devices_writes_through_and_never_replaces_them(short_run, tmp_path):
    pytest.importorskip("foxglove")
    # a FIFO: streamed to (its reader gets a whole, indexed file), still a FIFO
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    got = {}
    reader = threading.Thread(target=lambda: got.setdefault("data", fifo.read_bytes()), daemon=True)
    reader.start()
    res = _localize_mcap(short_run, tmp_path / "a.tum", fifo)
    reader.join(30)
    assert res.exit_code == 0, res.output
    assert stat.S_ISFIFO(fifo.lstat().st_mode)
    count, chunks, read = read_mcap(got["data"])
    assert count == read > 0 and chunks >= 1
    # a link: its target written, the link kept
    target = tmp_path / "target.mcap"
    target.write_text("an older file\n")
    link = tmp_path / "link.mcap"
    link.symlink_to(target.name)
    res = _localize_mcap(short_run, tmp_path / "b.tum", link)
    assert res.exit_code == 0, res.output
    assert link.is_symlink() and os.readlink(link) == target.name
    assert read_mcap(target.read_bytes())[0] == count  # the same run: as many messages as through the FIFO
    assert f"the run as MCAP to {link}" in res.stdout  # localize names the MCAP file in its summary
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith((".tmp", ".partial"))]


@needs_root
def test_mcap_onto_a_null_device_streams_and_onto_a_full_one_is_one_line(short_run, tmp_path):
    pytest.importorskip("foxglove")
    null, full = tmp_path / "null", tmp_path / "full"
    os.mknod(null, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    os.mknod(full, stat.S_IFCHR | 0o666, os.makedev(1, 7))
    res = _localize_mcap(short_run, tmp_path / "a.tum", null)
    assert res.exit_code == 0, res.output
    res = _localize_mcap(short_run, tmp_path / "b.tum", full)
    assert_one_line(res, 1, f"--mcap {full}: cannot write (No space left on device)")
    for dev, minor in ((null, 3), (full, 7)):  # still the devices they were
        st = dev.lstat()
        assert stat.S_ISCHR(st.st_mode) and os.major(st.st_rdev) == 1 and os.minor(st.st_rdev) == minor
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["a.tum", "full", "null"]


# ----------------------------------------------------------------------------- the view and other sites


def _get(port: int, path: str, headers: dict) -> int:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        conn.request("GET", path, headers=headers)
        return conn.getresponse().status
    finally:
        conn.close()


def test_the_view_refuses_other_sites_origin_and_a_rebound_host(caplog):
    caplog.set_level(logging.WARNING, logger="floorloc.view.server")
    with ViewServer("127.0.0.1", 0) as server:
        port = server.port
        own = f"127.0.0.1:{port}"
        assert _get(port, "/", {"Host": own}) == 200
        assert _get(port, "/", {"Host": f"localhost:{port}"}) == 200
        # DNS rebinding: a page of evil.example whose name now resolves to 127.0.0.1
        assert _get(port, "/", {"Host": f"evil.example:{port}"}) == 403
        upgrade = {"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13"}
        upgrade["Sec-WebSocket-Key"] = "dGhlIHNhbXBsZSBub25jZQ=="
        rebound = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}
        assert _get(port, "/ws", upgrade | rebound) == 403

        async def tab(origin):
            async with connect(f"ws://{own}/ws", origin=origin) as ws:
                return json.loads(await asyncio.wait_for(ws.recv(), 5))["type"]

        # a page of another site the user visits opens the view's websocket: refused
        for origin in ("http://evil.example", "null", f"http://127.0.0.1:{port + 1}"):
            with pytest.raises(InvalidStatus) as refused:
                asyncio.run(tab(origin))
            assert refused.value.response.status_code == 403
        assert asyncio.run(tab(f"http://{own}")) == "scene"  # the view's own page
        assert asyncio.run(tab(None)) == "scene"  # a client that is no browser sends no Origin
    assert server.refused == 5 and server.clients == 0
    warnings = [r for r in caplog.records if r.name == "floorloc.view.server"]
    assert len(warnings) == 1 and "refused" in warnings[0].getMessage()  # logged once, counted after


# ----------------------------------------------------------------------------- datagrams at --controls


def test_no_datagram_ends_the_controls_listener():
    rx = ControlReceiver("127.0.0.1", 0)
    try:
        hostile = [
            b'{"t": 1' + b"0" * 400 + b', "v": 0, "omega": 0}',  # an integer no float holds: OverflowError
            b"[" * 60_000,  # RecursionError in json, were it read: longer than a datagram may be
            b"[" * 3_000,  # short enough to read, too deep to parse
            b'{"t": "5.0", "v": "0.1", "omega": "0"}',  # strings are not numbers
            b" " * 5_000 + b'{"t": 5.0, "v": 0.1, "omega": 0.0}',  # longer than a datagram may be
        ]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for junk in hostile:
                s.sendto(junk, ("127.0.0.1", rx.port))
            s.sendto(b'{"t": 5.0, "v": 0.1, "omega": 0.0}', ("127.0.0.1", rx.port))  # and a command after them
            deadline = time.monotonic() + 10
            while rx.received + rx.malformed < len(hostile) + 1 and time.monotonic() < deadline:
                time.sleep(0.01)
        assert (rx.malformed, rx.received) == (len(hostile), 1)
        assert rx.command_at(5.0) == (0.1, 0.0) and rx._thread.is_alive()
    finally:
        rx.close()


# ----------------------------------------------------------------------------- listeners off loopback


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("udp://0.0.0.0:9870", "--controls udp://0.0.0.0:9870: not a loopback address; add --allow-remote"),
        ("udp://[::]:9870", "not a loopback address; add --allow-remote"),
        ("udp://[::1", "udp://[::1: expected udp://HOST:PORT"),
    ],
    ids=["every interface", "every IPv6 interface", "an unclosed IPv6 bracket"],
)
def test_controls_on_every_interface_needs_allow_remote_and_a_bad_url_is_one_line(url, message, tmp_path):
    res = invoke("live", *BOARD, "--calibration", tmp_path / "cal.toml", "--controls", url)
    assert_one_line(res, 2, message)


# ----------------------------------------------------------------------------- SIGTERM and an MCAP file


def test_a_signal_inside_a_held_block_waits_for_its_end():
    """What keeps a frame whole in the MCAP writer: SIGTERM there is raised once the frame is logged."""
    from floorloc.interrupts import Terminated, handled, held

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals are handled in the main thread")
    steps, before = [], signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated), handled():
        with held():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0)  # a chance for the handler to run: it must not raise here
            steps.append("logged")
        steps.append("after")
    assert steps == ["logged"] and signal.getsignal(signal.SIGTERM) is before  # and the handler put back


def _wait_for(predicate, proc, what: str, limit: float = 120.0) -> None:
    """Wait for predicate() (a bound, not a timing assertion: a loaded machine may be slow)."""
    deadline = time.monotonic() + limit
    while not predicate():
        if proc.poll() is not None:
            pytest.fail(f"the command ended before {what}: {proc.communicate()[1]}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no {what} in {limit:g} s")
        time.sleep(0.02)


@pytest.mark.parametrize("command", ["localize", "replay"])
def test_sigterm_cuts_a_run_short_and_no_truncated_mcap_takes_the_files_place(command, long_run, tmp_path):
    pytest.importorskip("foxglove")
    mcap = tmp_path / "r.mcap"
    mcap.write_bytes(b"the file from before\n")
    args = ["--particles", "2000", "--mcap", mcap]
    if command == "localize":
        args = [long_run / "frames.csv", "--out", tmp_path / "e.tum", *args]
    else:
        args = [long_run, *args]
    proc = subprocess.Popen([*CLI, command, SIM, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    def started():  # the MCAP file staged beside its place: the run is under way, SIGTERM handled
        return any(p.name != mcap.name and mcap.name in p.name for p in tmp_path.iterdir())

    _wait_for(started, proc, "staged MCAP file")
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    lines = err.decode().splitlines()
    assert proc.returncode == 143, lines
    assert len(lines) == 1 and lines[0].startswith(f"{command}: stopped by SIGTERM after "), lines
    assert f"the unfinished --mcap {mcap} removed" in lines[0]
    assert mcap.read_bytes() == b"the file from before\n"  # what was there stays; no half run put in its place
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["r.mcap"]  # no .tmp, no .partial


def test_live_ended_by_sigterm_finishes_its_mcap_file(tmp_path):
    pytest.importorskip("foxglove")
    board = subprocess.Popen(
        [*CLI, "fake-board", SIM, "--duration", "120", "--seed", "4", "--no-stdin-events"]
        + ["--calibration-out", str(tmp_path / "cal.toml")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    live = None
    try:
        port = board.stdout.readline().strip()
        assert port, board.stderr.read()
        mcap = tmp_path / "live.mcap"
        live = subprocess.Popen(
            [*CLI, "live", SIM, "--port", port, "--calibration", str(tmp_path / "cal.toml")]
            + ["--particles", "300", "--mcap", str(mcap)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        before = [live.stdout.readline() for _ in range(5)]  # poses: the session is under way
        assert all(ln.startswith("{") for ln in before), "".join(before) + live.stderr.read()
        live.send_signal(signal.SIGTERM)
        out, err = live.communicate(timeout=60)
    finally:
        for proc in (live, board):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=10)
    printed = len(before) + len(out.splitlines())
    assert live.returncode == 0, err  # SIGTERM ends a session as Ctrl-C does
    done = [ln for ln in err.splitlines() if ln.startswith("mcap: ")]
    assert len(done) == 1 and done[0].endswith(f" frames written to {mcap} (finished, with its summary)"), err
    frames = int(done[0].split()[1])
    assert frames in (printed - 1, printed)  # the signal may come between a pose's line and its frame
    count, chunks, read = read_mcap(mcap.read_bytes())
    assert count == read and chunks >= 1  # finished: its summary counts what it holds, indexed
    assert topic_count(mcap.read_bytes(), "/floorloc/estimate") == frames
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["cal.toml", "live.mcap"]


# ----------------------------------------------------------------------------- the smaller ones


@pytest.mark.parametrize("command", ["localize", "live"])
def test_out_and_mcap_on_one_file_is_refused(command, short_run, tmp_path):
    same = tmp_path / "x"
    if command == "localize":
        res = invoke("localize", SIM, short_run / "frames.csv", "--out", same, "--mcap", same)
    else:
        res = invoke("live", *BOARD, "--calibration", tmp_path / "cal.toml", "--out", same, "--mcap", same)
    assert_one_line(res, 1, f"--mcap {same}: is also --out; give each output its own file")
    assert not same.exists()


def test_publish_to_port_zero_is_refused(tmp_path):
    res = invoke("live", *BOARD, "--calibration", tmp_path / "cal.toml", "--publish", "udp://127.0.0.1:0")
    assert_one_line(res, 2, "udp://127.0.0.1:0: port 0 is no destination")


def test_a_command_nested_too_deep_is_counted_and_the_tab_kept():
    got = []
    with ViewServer("127.0.0.1", 0, on_command=got.append) as server:

        async def tab():
            async with connect(f"ws://127.0.0.1:{server.port}/ws") as ws:
                for _ in range(2):  # the scene and the trail
                    await ws.recv()
                await ws.send("[" * 60_000)  # within the 64 KiB a frame may be: RecursionError, were it not caught
                await ws.send(json.dumps({"cmd": "seek", "t": 10**400}))  # no float holds it: OverflowError
                await ws.send(json.dumps({"cmd": "seek", "t": True}))
                await ws.send(json.dumps({"cmd": "seek", "t": 1.5}))
                deadline = time.monotonic() + 60  # a bound for a broken server, not a timing assertion
                while not got and ws.close_code is None and time.monotonic() < deadline:
                    await asyncio.sleep(0.01)
                server.publish(b"still here")
                return await asyncio.wait_for(ws.recv(), 5)

        assert asyncio.run(tab()) == b"still here"
    assert server.bad_commands == 3 and got == [{"cmd": "seek", "t": 1.5}]


def test_what_was_clean_stays_clean_traversal_huge_headers_and_huge_frames():
    with ViewServer("127.0.0.1", 0) as server:
        own = {"Host": f"127.0.0.1:{server.port}"}
        assert _get(server.port, "/../../etc/passwd", own) == 404
        assert _get(server.port, "/", own | {"X-Big": "a" * 20_000}) == 431

        async def big():
            async with connect(f"ws://127.0.0.1:{server.port}/ws", max_size=None) as ws:
                await ws.send("x" * (2**16 + 1))
                with pytest.raises(ConnectionClosed) as closed:
                    while True:
                        await asyncio.wait_for(ws.recv(), 5)
                return closed.value.rcvd.code

        assert asyncio.run(big()) == 1009
