"""The impact progress bar: simulated time in ms, steps per second, an ETA from the mean rate."""

import io
import re
import time

from rubblebridge.progress import SimTimeBar


def _last_line(buf: io.StringIO) -> str:
    return re.split(r"[\r\n]", buf.getvalue().strip())[-1]


def test_bar_reads_simulated_ms_steps_per_second_and_a_sane_eta():
    buf = io.StringIO()
    bar = SimTimeBar("impact (test)", t_end_s=0.15, t0_s=0.0, step0=0, file=buf)
    time.sleep(0.2)
    bar.bar.mininterval = 0.0
    bar.update(0.015, 100)   # a tenth of the run in ~0.2 s of wall time: ETA ~ 9 x 0.2 s
    line = _last_line(buf)
    assert "t = 15.00 / 150.0 ms" in line, line
    rate = float(re.search(r"([0-9.]+) steps/s", line).group(1))
    assert 100 / 0.4 < rate < 100 / 0.2, line
    m, s = re.search(r"< (\d+):(\d+)", line).groups()
    eta = 60 * int(m) + int(s)
    assert 1 <= eta <= 4, line   # 9 x 0.2 s = 1.8 s, rounded to whole seconds by tqdm
    assert not re.search(r"[0-9.]s/s", line), line   # not the old "3138.57s/s"
    bar.close()


def test_resumed_part_rate_excludes_the_time_before_the_resume():
    buf = io.StringIO()
    bar = SimTimeBar("impact (test)", t_end_s=0.15, t0_s=0.075, step0=5000, file=buf)
    bar.bar.mininterval = 0.0
    time.sleep(0.2)
    bar.update(0.090, 5100)
    line = _last_line(buf)
    assert "t = 90.00 / 150.0 ms" in line, line
    m, s = re.search(r"< (\d+):(\d+)", line).groups()
    assert 60 * int(m) + int(s) <= 2, line   # 60 ms left at 15 ms per ~0.2 s: ~0.8 s, not minutes
    # 100 steps in >= 0.2 s: <= 500 steps/s shown (rounded: "500" at exactly 0.2 s); counting the 5000 steps
    # before the resume would show >= 25,500
    assert float(re.search(r"([0-9.]+) steps/s", line).group(1)) < 2 * 100 / 0.2


def test_disabled_bar_writes_nothing():
    buf = io.StringIO()
    bar = SimTimeBar("impact (test)", 0.1, enabled=False, file=buf)
    bar.update(0.05, 10)
    bar.close()
    assert buf.getvalue() == ""
