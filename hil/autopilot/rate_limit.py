"""Reports that a flood cannot multiply: a few per period and kind, then a count.

A ground station (or anyone on the machine) can send refused commands as fast as a socket
goes; each is answered (COMMAND_ACK), but the STATUSTEXT and the log line that say why are
limited here, so that neither the station's screen nor the log grows with the flood.
"""

from __future__ import annotations

from collections.abc import Hashable

__all__ = ["ReportLimiter"]


class ReportLimiter:
    """At most ``burst`` reports per ``period_s`` (s) and key; the others are counted.

    :meth:`allow` says whether to report now and how many were held back since the last
    report; :meth:`due` hands out the counts of floods that ended, once their period is over,
    so that "N more suppressed" is said even when nothing follows the flood. A small burst
    keeps the reasons of a few refusals in a row (a user's, a station's connect sequence);
    a flood gets ``burst`` a period.
    """

    def __init__(self, period_s: float = 1.0, burst: int = 1) -> None:
        self.period_s = period_s
        self.burst = burst
        self._window: dict[Hashable, list] = {}  # key: [start s, reports in the window]
        self._held: dict[Hashable, int] = {}
        self.suppressed = 0  # in all, since start

    def allow(self, key: Hashable, now: float) -> int | None:
        """None if a report of ``key`` at ``now`` (s) is to be held back (it is counted), else
        the number held back since the previous report of ``key``."""
        window = self._window.get(key)
        if window is None or now - window[0] >= self.period_s:
            window = self._window[key] = [now, 0]
        if window[1] >= self.burst:
            self._held[key] = self._held.get(key, 0) + 1
            self.suppressed += 1
            return None
        window[1] += 1
        return self._held.pop(key, 0)

    def due(self, now: float) -> list[tuple[Hashable, int]]:
        """(key, count) of every key whose reports were held back and whose period is over;
        the summary counts as a report of a new period."""
        if not self._held:
            return []
        out = []
        for key in [k for k in self._held if now - self._window[k][0] >= self.period_s]:
            out.append((key, self._held.pop(key)))
            self._window[key] = [now, 1]
        return out
