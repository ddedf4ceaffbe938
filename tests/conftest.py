import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs two pytest-xdist workers on the two cores: one thread each, for torch and for the
    # command-line tools the tests start, so that the workers do not oversubscribe the cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Inductor compiles in-process, not in its pool of compile workers: the two test workers already keep
    # both cores busy, and each process that compiles would start a pool whose workers import torch
    # (the compile tests took 140 s of CPU with this against 203 s without, one process; docs/benchmarks/log.md).
    os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")

import torch  # noqa: E402  (after OMP_NUM_THREADS)

if os.environ.get("PYTEST_XDIST_WORKER"):
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


# The longest tests (1-4 minutes each on the 2-core CI machine: `--durations` in a CI log), longest first.
LONGEST_FIRST = ("test_closed_loop.py", "test_kill_safety.py", "test_quickstart.py", "test_table3.py",
                 "test_lerobot.py", "test_scripted_and_recording.py", "test_cli_output.py", "test_comparison.py",
                 "test_export.py")


def pytest_collection_modifyitems(config, items):
    """Longest tests first: `make test` hands tests to its two workers one at a time in this order
    (``--dist load --maxschedchunk 1``), so no long test starts late and ends the run alone on one worker.
    The order only schedules; the sort is stable, so the order within each group stays."""

    def rank(item) -> tuple[int, int]:
        name = item.path.name
        long = LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)
        return item.get_closest_marker("slow") is None, long

    items.sort(key=rank)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    yield
