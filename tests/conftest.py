"""Shared fixtures: every test gets its own influence-field cache directory; the session leaves no fake
board's folder in the temporary directory."""

from __future__ import annotations

import importlib
import os
import shutil
import tempfile
from pathlib import Path

import pytest

from floorloc.config import parse_config

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
POISSON = 0.3
THICKNESS = 0.01
#: Young's modulus that makes D = 1 N m for the unit plates of docs/references.md.
UNIT_E = 12 * (1 - POISSON**2) / THICKNESS**3


@pytest.fixture(autouse=True)
def _cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(tmp_path / "cache"))


def require(module: str, why: str):
    """Import an optional module, or skip with a visible reason; under CI=true a missing one fails."""
    try:
        return importlib.import_module(module)
    except ImportError:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{module} is required in CI: {why}", pytrace=False)
        pytest.skip(f"{module} not installed: {why}", allow_module_level=True)


def require_tools(why: str, *tools: str) -> None:
    """Skip with a visible reason unless every tool is there: a command on PATH, or (with a '/') a file;
    under CI=true a missing one fails."""
    missing = [t for t in tools if not (Path(t).exists() if "/" in t else shutil.which(t))]
    if not missing:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{', '.join(missing)} required in CI: {why}", pytrace=False)
    pytest.skip(f"{', '.join(missing)} not installed: {why}", allow_module_level=True)


FAKEBOARD_DIRS = "floorloc-fakeboard-"  # floorloc.bench.fakeboard.DIR_PREFIX: <prefix><pid>-<random>


def _fakeboard_dirs() -> set[Path]:
    return set(Path(tempfile.gettempdir()).glob(FAKEBOARD_DIRS + "*"))


def _abandoned(path: Path) -> bool:
    """A fake board's folder whose process is this one or has ended (a live one elsewhere may still close it)."""
    pid = path.name[len(FAKEBOARD_DIRS) :].split("-", 1)[0]
    if not pid.isdigit():
        return False
    if int(pid) == os.getpid():
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        pass
    return False


@pytest.fixture(scope="session", autouse=True)
def _no_fakeboard_left_behind():
    """Every fake board a test made (here or in a subprocess) was closed: none left its folder."""
    before = _fakeboard_dirs()
    yield
    left = sorted(p.name for p in _fakeboard_dirs() - before if _abandoned(p))
    assert not left, f"fake boards left their folders in {tempfile.gettempdir()}: {', '.join(left)}"


def unit_plate(n: int, edges="simply_supported", supports=(), sensors=None, size=(1.0, 1.0), poisson=POISSON):
    """A plate with D = 1 meshed n elements across its shorter side, as a validated config."""
    e = 12 * (1 - poisson**2) / THICKNESS**3
    return parse_config(
        {
            "plate": {
                "size": list(size),
                "thickness": THICKNESS,
                "youngs_modulus": e,
                "poisson_ratio": poisson,
                "element_size": min(size) / n,
                "edges": edges,
            },
            "supports": [{"position": list(p), "stiffness": "rigid"} for p in supports],
            "sensors": sensors
            or [
                {
                    "id": "c",
                    "kind": "stress",
                    "component": "xx",
                    "position": [size[0] / 2, size[1] / 2],
                    "noise_std": 1.0,
                }
            ],
        }
    )


def paper_filter(floor, run, snapshot_frames):
    """The paper's particle filter (pf-paper, 2000 particles, seed 0) over a simulated RUN, keeping the
    particle clouds at SNAPSHOT_FRAMES -> the localization's Trajectory."""
    from floorloc.localization import Options, localize

    options = Options(particles=2000)
    return localize(
        floor,
        run.t,
        run.readings,
        run.controls,
        method="pf-paper",
        seed=0,
        options=options,
        snapshot_frames=snapshot_frames,
    )
