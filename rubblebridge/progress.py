"""Progress of a simulation in simulated time: ``t = 12.3 / 150 ms``, steps per second, ETA.

One bar for every engine's impact stage (``lammps-rubble``, ``lammps-smd`` / ``-peri``,
``reference``). The bar counts simulated milliseconds; the rate and the ETA are the mean over
the whole run part (tqdm ``smoothing=0``: wall time since the bar was opened, the simulated
time of a resumed part excluded), so the ETA is sane from the first update and does not jump
with the time step. Steps per second are shown beside it.
"""

from __future__ import annotations

import time
from typing import IO

__all__ = ["SimTimeBar"]

BAR_FORMAT = ("{desc}: {percentage:3.0f}%|{bar}| t = {n:.2f} / {total:.1f} ms "
              "[{elapsed} < {remaining}, {postfix}]")


class SimTimeBar:
    """A tqdm bar over simulated time. ``t0_s``, ``t_end_s`` in s; ``step0`` the engine's step
    count when the bar opens. ``update(t_s, step)`` moves it to simulated time ``t_s`` (s) and
    step ``step``; ``close()`` ends it. Disabled (no output, no tqdm import) with ``enabled=False``."""

    def __init__(self, desc: str, t_end_s: float, t0_s: float = 0.0, step0: int = 0, *,
                 enabled: bool = True, file: IO[str] | None = None):
        self.step0, self.wall0 = int(step0), time.perf_counter()
        self.bar = None
        if enabled:
            from tqdm import tqdm  # noqa: PLC0415

            self.bar = tqdm(total=1e3 * t_end_s, initial=min(1e3 * t0_s, 1e3 * t_end_s), desc=desc,
                            bar_format=BAR_FORMAT, smoothing=0.0, leave=False, file=file,
                            mininterval=0.5, postfix="0 steps/s")

    def update(self, t_s: float, step: int) -> None:
        if self.bar is None:
            return
        wall = time.perf_counter() - self.wall0
        rate = (int(step) - self.step0) / wall if wall > 0 else 0.0
        self.bar.set_postfix_str(f"{rate:.3g} steps/s", refresh=False)
        self.bar.update(max(0.0, min(self.bar.total, 1e3 * t_s) - self.bar.n))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
