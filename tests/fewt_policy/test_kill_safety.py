"""SIGKILL at any moment: rerunning resumes, nothing partial is left, results equal an uninterrupted run.
SIGTERM and Ctrl-C during training: the step reached is saved, and the rerun loses nothing."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.fewt_policy.episodes import TINY, write_episodes

pytestmark = pytest.mark.slow


@pytest.fixture
def ctrl_c_as_in_a_terminal():
    """SIGINT raises KeyboardInterrupt here and in the children started meanwhile, as in a terminal.

    A test process started in the background (``make test &`` in a script) inherits SIGINT ignored, and
    so would every child it starts: a Ctrl-C test there would test nothing. An ignored signal is
    inherited across exec, a handled one comes back as the default."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def _start(*args, own_group: bool = False) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "fewt_policy.cli", *args], env=env, start_new_session=own_group,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _run(*args) -> None:
    proc = _start(*args)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]


def _kill_when(proc: subprocess.Popen, condition, timeout: float = 300) -> bool:
    """SIGKILL ``proc`` as soon as ``condition()`` holds; False if it ended first."""
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        if condition():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.002)
    return False


def _hidden(d: Path) -> list[str]:
    return sorted(p.name for p in d.rglob(".*") if p.is_file())


def _train_args(data, out, steps):
    args = ["train", "--preset", "act", "--scale", "full", "--data", str(data), "--out", str(out),
            "--steps", str(steps),
            "--save-every", "2", "--val-every", "4", "--log-every", "1", "--no-bf16", "--resume"]
    for k, v in TINY.items():
        args += ["--set", f"{k}={json.dumps(list(v) if isinstance(v, tuple) else v)}"]
    return args


def _losses(run: Path) -> list[tuple[str, str]]:
    with open(run / "metrics.csv", newline="") as f:
        return [(r["step"], r["train/loss"]) for r in csv.DictReader(f) if r.get("train/loss")]


@pytest.mark.parametrize("moment", ["between checkpoints", "while a checkpoint is written"])
def test_killed_training_resumes_with_the_same_losses(tmp_path, moment):
    data = write_episodes(tmp_path / "data", n=3)
    full, part = tmp_path / "full", tmp_path / "part"
    _run(*_train_args(data, full, 8))
    if moment == "between checkpoints":
        proc = _start(*_train_args(data, part, 8))
        assert _kill_when(proc, lambda: (part / "last.safetensors").exists()), "the run ended before the kill"
    else:
        caught = False
        for _ in range(3):  # a checkpoint write lasts a fraction of a second: try to land in it
            shutil.rmtree(part, ignore_errors=True)
            proc = _start(*_train_args(data, part, 8))
            # The write may finish between seeing its temporary and the kill landing: then try again.
            caught = _kill_when(proc, lambda: any(part.glob(".last.safetensors.tmp*"))) and bool(_hidden(part))
            if caught:
                break
        if not caught:  # what a kill in mid-write leaves: a torn temporary beside the last checkpoint
            proc = _start(*_train_args(data, part, 8))
            assert _kill_when(proc, lambda: (part / "last.safetensors").exists())
            torn = (part / "last.safetensors").read_bytes()
            (part / ".last.safetensors.tmp99999").write_bytes(torn[: len(torn) // 2])
        assert _hidden(part), "no temporary file left by the killed write"
    _run(*_train_args(data, part, 8))
    assert _losses(part) == _losses(full)
    assert _hidden(part) == []  # no half-written checkpoint or log survives the rerun


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_stopped_training_saves_the_step_it_reached(tmp_path, signum, ctrl_c_as_in_a_terminal):
    from fewt_policy.train import load_checkpoint

    data = write_episodes(tmp_path / "data", n=3)
    full, part = tmp_path / "full", tmp_path / "part"
    steps = 24  # the signal goes after step 3 and lands at the end of the step it meets: mid-run
    # With a DataLoader worker, and the signal sent to the whole process group, as a scheduler's
    # preemption or a Ctrl-C in a terminal does: the worker gets it too.
    args = lambda out: [*_train_args(data, out, steps), "--save-every", str(10 * steps), "--val-every",  # noqa: E731
                        str(steps), "--workers", "1"]
    proc = _start(*args(part), own_group=True)
    t0 = time.monotonic()
    while len(_losses(part) if (part / "metrics.csv").exists() else []) < 3:
        assert proc.poll() is None and time.monotonic() - t0 < 300, proc.stderr.read()[-3000:]
        time.sleep(0.01)
    os.killpg(proc.pid, signum)
    _, err = proc.communicate(timeout=120)
    # Once the run is saved the signal takes its usual course: death by SIGTERM; for Ctrl-C a
    # KeyboardInterrupt, which the CLI turns into one line and the shell's exit code 130.
    assert proc.returncode == (-signal.SIGTERM if signum == signal.SIGTERM else 130), err[-3000:]
    assert f"stopped by {signal.Signals(signum).name} at step" in err
    reached = load_checkpoint(part / "last.safetensors")["step"]
    assert 3 <= reached < steps  # no periodic checkpoint was due: this one was written on the signal
    assert int(_losses(part)[-1][0]) == reached  # the step that finished before it stopped
    assert _hidden(part) == []
    if signum == signal.SIGTERM:  # going on from a checkpoint written on a signal; either signal writes the same
        _run(*args(part))
        _run(*args(full))
        assert _losses(part) == _losses(full)


def test_a_signal_during_training_is_held_until_the_step_ends_then_delivered(ctrl_c_as_in_a_terminal):
    from fewt_policy.train import _StopOnSignal

    before = signal.getsignal(signal.SIGINT)
    with _StopOnSignal() as stop:
        signal.raise_signal(signal.SIGINT)  # held: no KeyboardInterrupt here
        assert stop.signum == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):  # once saved, it takes its usual course
            stop.deliver()
    assert signal.getsignal(signal.SIGINT) is before
    with _StopOnSignal() as stop:
        signal.raise_signal(signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C is not held
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


def test_a_signal_the_process_ignores_stays_ignored_during_training():
    """Under ``cmd &`` in a script SIGINT comes ignored: the run must not stop on it (and then end
    with exit status 0 as if it had finished all its steps)."""
    from fewt_policy.train import _StopOnSignal

    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with _StopOnSignal() as stop:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN  # the other one is still held
            signal.raise_signal(signal.SIGINT)
            assert stop.signum is None
            stop.deliver()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_killed_recording_resumes_without_partial_files(tmp_path):
    from fewt_io.episodes import list_episodes, read_episode

    pytest.importorskip("mujoco")
    out = tmp_path / "rec"
    args = ["record", "--task", "transfer_cube", "--episodes", "3", "--out", str(out), "--size", "48x64"]
    proc = _start(*args)
    assert _kill_when(proc, lambda: (out / "episode_0.hdf5").exists())  # while the second episode runs
    _run(*args)
    files = list_episodes(out)
    assert [Path(f).name for f in files] == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]
    assert _hidden(out) == []
    for f in files:
        assert read_episode(f)["action"].shape == (400, 14)


def test_killed_evaluation_resumes_with_identical_results(tmp_path):
    pytest.importorskip("mujoco")
    from fewt_policy import FEWTPolicy, make_config
    from fewt_policy.checkpoint import save_checkpoint

    ckpt = tmp_path / "p.safetensors"
    save_checkpoint(ckpt, FEWTPolicy(make_config("act", **{**TINY, "image_size": (48, 64)})), step=0)
    args = ["eval", "--ckpt", str(ckpt), "--task", "transfer_cube", "--episodes", "2", "--seed", "5"]
    _run(*args, "--out", str(tmp_path / "full.json"))
    log = tmp_path / ".part.json.rollouts.jsonl"
    proc = _start(*args, "--out", str(tmp_path / "part.json"))
    # The log's first line is its key; the second is the first rollout: kill in the second one.
    assert _kill_when(proc, lambda: log.exists() and len(log.read_text().splitlines()) >= 2)
    assert not (tmp_path / "part.json").exists()
    _run(*args, "--out", str(tmp_path / "part.json"))
    full, part = (json.loads((tmp_path / n).read_text()) for n in ("full.json", "part.json"))
    assert part["per_episode"] == full["per_episode"] and part["success_rate"] == full["success_rate"]


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # a process that ended meanwhile
            continue
        if int(fields[1]) == pid and fields[0] not in ("Z", "X"):
            kids.append(int(stat.parent.name))
    return kids


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; workers die with their parent on Linux")
@pytest.mark.parametrize("command", ["record", "eval"])
def test_a_killed_parallel_run_leaves_no_worker_behind(tmp_path, command):
    # A plain process pool's workers outlive a SIGKILLed parent, waiting on their queue for good (two recording
    # workers were found so, an hour after the Table III runner got SIGTERM mid-recording).
    pytest.importorskip("mujoco")
    from fewt_policy import FEWTPolicy, make_config
    from fewt_policy.checkpoint import save_checkpoint

    if command == "record":
        args = ["record", "--task", "transfer_cube", "--episodes", "6", "--out", str(tmp_path / "rec"),
                "--size", "48x64", "--workers", "2"]
    else:
        ckpt = tmp_path / "p.safetensors"
        save_checkpoint(ckpt, FEWTPolicy(make_config("act", **{**TINY, "image_size": (48, 64)})), step=0)
        args = ["eval", "--ckpt", str(ckpt), "--task", "transfer_cube", "--episodes", "6", "--workers", "2",
                "--out", str(tmp_path / "eval.json")]
    proc = _start(*args)
    deadline = time.monotonic() + 240
    workers: list[int] = []
    while len(workers) < 2:  # both workers started (a resource tracker may be a child too)
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()[-3000:]
        time.sleep(0.2)
        workers = [p for p in _children(proc.pid) if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
    time.sleep(3)  # into their first task
    left = _children(proc.pid)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 60
    while not all(_gone(p) for p in left) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert [p for p in left if not _gone(p)] == [], f"{command}: processes left after SIGKILL to their parent"
