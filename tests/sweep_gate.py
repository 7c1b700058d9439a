"""A gate for a sweep's tasks, so that a test of a stopped sweep knows how many rows it finds whatever the
host's pace: one task goes through, every other waits while the file ``$FLOORLOC_TEST_GATE`` exists.

``install()`` (in the sweep's own process, before it runs) makes the sweep submit ``run_logged`` below in
place of ``floorloc.sweep.run_logged``; it is pickled by reference, so a local worker or a Dask worker (with
this folder on its PYTHONPATH and the variable in its environment) runs it too.  The library has no hook
for this: the test's processes are the only ones that import this module.
"""

from __future__ import annotations

import os
import time

from floorloc import sweep

#: The environment variable naming the gate file (the gate is closed while it exists).
GATE = "FLOORLOC_TEST_GATE"
#: How often a held task looks whether the gate is open [s].
POLL = 0.02

_run_logged = sweep.run_logged


def run_logged(task: sweep.Task) -> tuple[dict, list[str]]:
    """``floorloc.sweep.run_logged``, at once for the first task to come (the one that makes ``GATE.first``),
    after the gate opens for every other."""
    gate = os.environ[GATE]
    try:
        os.close(os.open(f"{gate}.first", os.O_WRONLY | os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        while os.path.exists(gate):
            time.sleep(POLL)
    return _run_logged(task)


def install() -> None:
    """Make this process's sweeps run their tasks through the gate."""
    sweep.run_logged = run_logged
