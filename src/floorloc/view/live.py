"""``acquisition.live``'s observer for the view (and any other ``replay.Sink``): each live estimate as a ``Step``
with the reader's counters in the ``Status``."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from floorloc.view.encode import Status
from floorloc.view.replay import Sink, Step

#: The reader's counters the status panel shows as faults (``io.decoder.ReaderStats``), when non-zero.
FAULTS = ("corrupted", "duplicates", "stale_channels", "saturated_channels", "stuck_events", "resets", "reconnects")


class LiveObserver:
    """Called by ``acquisition.live`` with each estimate's dict; hands a Step and the Status to every sink.

    extra: a callable -> a dict whose items the status shows as they are (e.g. datagram counts), at every frame;
    the controls' mode, when ``live`` has controls, is shown as ``controls``.
    """

    def __init__(self, sinks: Sequence[Sink] = (), extra: Callable[[], dict] | None = None):
        self.sinks = list(sinks)
        self.extra = extra
        self.status = Status(mode="live")
        self.k = 0
        self._times: list[float] = []

    def __call__(self, seen: dict) -> None:
        pose, e = seen["pose"], seen["estimate"]
        now = time.monotonic()
        self._times = [s for s in self._times if now - s < 1.0] + [now]
        st = self.status
        st.rate = (len(self._times) - 1) / max(now - self._times[0], 1e-3) if len(self._times) > 1 else 0.0
        reader = seen.get("reader", {})
        st.dropped = int(reader.get("dropped", 0))
        st.skipped = int(reader.get("skipped", 0))
        st.faults = {name: int(reader[name]) for name in FAULTS if reader.get(name)}
        st.relocalizations += bool(e.relocalized)
        st.extra = dict(self.extra()) if self.extra is not None else {}
        if seen.get("controls") is not None:
            st.extra["controls"] = seen["controls"]
        mean = np.asarray(seen["mean"], dtype=float)
        step = Step(
            self.k,
            float(pose["t"]),
            mean[:3],
            np.asarray(e.cov, dtype=float)[:3, :3],
            np.asarray(seen["readings"], dtype=float),
            float(e.ess),
            float(e.chi2),
            bool(e.relocalized),
            seen.get("particles"),
            None,
            bool(pose.get("on_floor", True)),
            bool(seen.get("reset", False)),
            seen.get("counts"),
        )
        for sink in self.sinks:
            sink(step, st)
        self.k += 1
