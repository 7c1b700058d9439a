"""The view in a real browser: headless Chromium (the system's, driven by Playwright) on the page of a ``replay
--view`` of a short simulated run.  The floor is drawn, the estimate moves between two screenshots, the status
numbers update, and the page reconnects by itself when the server is restarted on the same port.

Skipped (with the reason) where no Chromium is installed; under CI=true that fails instead."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from conftest import EXAMPLES, require

from floorloc.config import load_config
from floorloc.floor import Floor
from floorloc.io.runs import write_run
from floorloc.sim import simulate

SIM = str(EXAMPLES / "paper_sim.toml")
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]
#: Chromium's switches for a sandboxed, offline, headless run (Playwright adds --headless itself).
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
TIMEOUT_MS = 20_000  # the most any one wait may take before the test fails


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is required in CI: the browser test of the view", pytrace=False)
        pytest.skip("no chromium on PATH (sudo apt-get install chromium): the browser test of the view")
    return path


def start_replay(run_dir, port="0"):
    """`floorloc replay --view` in a subprocess -> (process, URL it printed)."""
    proc = subprocess.Popen(
        [*CLI, "replay", SIM, run_dir, "--view", "--port", port, "--particles", "1000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stderr.readline().strip()
    if not line.startswith("view: http://127.0.0.1:"):
        proc.kill()
        pytest.fail(f"replay printed {line!r}: {proc.stderr.read()}")
    return proc, line.split()[1]


def stop(proc) -> str:
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=10)
    return err


def test_the_page_draws_the_replay_and_reconnects_after_a_restart(tmp_path):
    sync_api = require("playwright.sync_api", "the browser test of the view")
    exe = chromium()
    run_dir = tmp_path / "run"
    write_run(simulate(Floor(load_config(SIM)), "figure8", 8.0, rng=np.random.default_rng(1)), run_dir)
    proc, url = start_replay(run_dir)
    port = url.rsplit(":", 1)[1].strip("/")
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch_persistent_context(
                str(tmp_path / "profile"),
                executable_path=exe,
                args=CHROMIUM_ARGS,
                headless=True,
                viewport={"width": 1100, "height": 800},
            )
            page = browser.new_page()
            page.goto(url, timeout=TIMEOUT_MS)
            page.wait_for_function("window.floorlocView.received >= 10", timeout=TIMEOUT_MS)
            # The floor is drawn: the plate's colour at its middle, the panel outline darker.
            rgb = page.evaluate(
                """() => { const c = document.getElementById('floor'), v = window.floorlocView;
                   const [lx, ly] = v.scene.extent; const x = Math.round(c.width * 0.5), y = Math.round(c.height * 0.08);
                   return Array.from(c.getContext('2d').getImageData(x, y, 1, 1).data).slice(0, 3); }"""
            )
            assert rgb == [0xEC, 0xE8, 0xDF], rgb
            first = page.evaluate("[window.floorlocView.frame.k, window.floorlocView.frame.pose]")
            text1 = page.inner_text("#s-frame")
            shot1 = page.locator("#floor").screenshot()
            page.wait_for_function(f"window.floorlocView.frame.k >= {first[0] + 15}", timeout=TIMEOUT_MS)
            second = page.evaluate("[window.floorlocView.frame.k, window.floorlocView.frame.pose]")
            shot2 = page.locator("#floor").screenshot(path=str(tmp_path / "view.png"))
            moved = ((second[1][0] - first[1][0]) ** 2 + (second[1][1] - first[1][1]) ** 2) ** 0.5
            assert moved > 0.01, (first, second)  # 15 frames of a figure 8 at ~0.1 m/s: several cm
            assert shot1 != shot2
            assert page.inner_text("#s-frame") != text1 and int(page.inner_text("#s-frame")) >= second[0]
            assert float(page.inner_text("#s-rate").split()[0]) > 5  # 20 Hz played, measured by the server
            assert page.inner_text("#s-chi2") != "–" and page.inner_text("#s-n") == "1000"
            assert page.inner_text("#s-mass").endswith("kg") and page.inner_text("#s-err").endswith("mm")
            assert page.inner_text("#conn") == "connected"
            # Pause stops the frames; a seek while paused shows the frame it moved to; play goes on from there.
            page.click("#pause")
            assert page.inner_text("#pause") == "play"
            page.wait_for_timeout(400)
            held = page.evaluate("window.floorlocView.frame.k")
            page.wait_for_timeout(400)
            assert page.evaluate("window.floorlocView.frame.k") == held
            page.click("#pause")  # play, then pause again: the button follows
            page.wait_for_function(f"window.floorlocView.frame.k > {held}", timeout=TIMEOUT_MS)
            page.click("#pause")
            page.evaluate(
                "(() => { const s = document.getElementById('seek'); s.value = 1.0; s.dispatchEvent(new Event('change')); })()"
            )
            page.wait_for_function("window.floorlocView.frame.k === 20", timeout=TIMEOUT_MS)
            assert page.evaluate("window.floorlocView.trail.length") == 1  # the trail starts again at the seek
            page.click("#pause")  # now "play"
            page.wait_for_function("window.floorlocView.frame.k > 25", timeout=TIMEOUT_MS)
            # A restart on the same port: the page says it lost the server, then picks the new one up by itself.
            err = stop(proc)
            assert "frames shown" in err, err
            page.wait_for_function("!window.floorlocView.connected", timeout=TIMEOUT_MS)
            assert "reconnecting" in page.inner_text("#conn")
            proc, url2 = start_replay(run_dir, port)
            assert url2 == url
            page.wait_for_function(
                "window.floorlocView.connected && window.floorlocView.frame.k < 40 "
                f"&& window.floorlocView.received > {page.evaluate('window.floorlocView.received')}",
                timeout=TIMEOUT_MS,
            )
            assert page.inner_text("#conn") == "connected"
            browser.close()
    finally:
        if proc.poll() is None:
            stop(proc)
