"""Progress bars on stderr: mission time (simulate, explore, record) and the stages of a long job
(process, slam2d)."""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm


class MissionBar:
    """A tqdm bar of mission seconds (``unit``: "sim s" or "s"), hidden when ``quiet``.

    :meth:`route` advances it once per mission second (route missions call back every control
    step); :meth:`exploring` at every call, with the known map area and the distance driven.
    """

    def __init__(self, total_s: float, unit: str, quiet: bool, exploring: bool = False) -> None:
        tail = "[{elapsed}] {postfix}" if exploring else "[{elapsed}<{remaining}]"
        self.bar = tqdm(
            total=round(total_s, 2),
            unit=unit,
            disable=quiet or None,
            file=sys.stderr,
            bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} " + unit + " " + tail,
        )
        self._last = 0.0

    def route(self, t: float) -> None:
        """Advance the bar to mission time ``t`` (s), at most once per mission second."""
        if t - self._last >= 1.0:
            self.bar.update(t - self._last)
            self._last = t

    def exploring(self, t: float, known_m2: float, distance_m: float) -> None:
        """Advance the bar to ``t`` (s), showing the known map area (m2) and the distance driven
        (m)."""
        self.bar.set_postfix_str(f"map {known_m2:.1f} m2, {distance_m:.1f} m driven", refresh=False)
        self.bar.update(t - self._last)
        self._last = t

    def close(self) -> None:
        """Close the bar."""
        self.bar.close()


class StageBars:
    """One tqdm bar per stage of a long job (``bars(stage, done, total)``), on stderr; a new stage
    closes the bar before."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bar: Any = None
        self.stage = ""

    def __call__(self, stage: str, done: int, total: int) -> None:
        """Show ``done`` of ``total`` for ``stage`` (a new bar when the stage changes)."""
        if stage != self.stage:
            self.close()
            self.stage = stage
            self.bar = tqdm(
                total=max(total, 1),
                desc=f"{stage:9s}",
                file=sys.stderr,
                disable=self.quiet or None,
                leave=False,
            )
        if self.bar is not None:
            self.bar.total = max(total, 1)
            self.bar.n = done
            self.bar.refresh()

    def close(self) -> None:
        """Close the current bar."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
