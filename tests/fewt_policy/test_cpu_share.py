"""Training on a shared CPU: the thread count follows the cores other processes leave free."""

import subprocess
import sys
import time

import pytest
import torch

from fewt_policy import cpu_share
from fewt_policy.cpu_share import CpuShare


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_threads_follow_the_free_cores(monkeypatch, two_threads):
    # a 2-core machine: feed /proc/stat readings in which other processes use 1.0, 0.3, 0 and 2 cores
    clock = {"t": 0.0, "busy": 0.0, "total": 0.0, "own": 0.0}
    monkeypatch.setattr(cpu_share, "_allowed_cpus", lambda: [0, 1])
    monkeypatch.setattr(cpu_share, "_busy_seconds", lambda cpus, ticks: (clock["busy"], clock["total"]))
    monkeypatch.setattr(cpu_share, "_own_seconds", lambda: clock["own"])
    monkeypatch.setattr(cpu_share.time, "monotonic", lambda: clock["t"])
    share = CpuShare(interval=5.0)
    assert share.enabled and share.max_threads == 2

    def after(seconds, others, own):
        clock["t"] += seconds
        clock["total"] += 2 * seconds
        clock["own"] += own * seconds
        clock["busy"] += (others + own) * seconds
        return share.update()

    assert after(1.0, 1.0, 1.0) == 2  # not due yet: nothing measured
    assert after(5.0, 1.0, 1.0) == 1  # one core busy elsewhere: one thread
    assert after(5.0, 0.3, 1.0) == 2  # background noise: both
    assert after(5.0, 2.0, 0.0) == 1  # never below one
    assert after(5.0, 0.0, 2.0) == 2
    assert [t for _, t in share.changes] == [1, 2, 1, 2]
    share.restore()
    assert torch.get_num_threads() == 2


def test_disabled_or_single_threaded_changes_nothing(two_threads):
    assert not CpuShare(enabled=False).enabled
    torch.set_num_threads(1)
    assert not CpuShare().enabled  # nothing to lower


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/stat")
def test_a_spinning_process_is_measured_as_others(two_threads):
    share = CpuShare(interval=0.5)
    spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.6)
        share._last = (time.monotonic() - 1.0, cpu_share._busy_seconds(share.cpus, share._ticks),
                       cpu_share._own_seconds())
        time.sleep(1.0)
        others = share.others()
    finally:
        spin.kill()
        spin.wait()
    assert others is not None and others >= 0.7, others  # the spinner's core (and anything else running)
