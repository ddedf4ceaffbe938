"""A user's mistake through ``fewt``'s entry point: one line, the right exit code, nothing started."""

import contextlib
import io
import logging
import os
import subprocess
import sys
from types import SimpleNamespace

import pytest
import torch

from fewt_policy.cli import main
from tests.fewt_policy.episodes import write_episodes

pytestmark = pytest.mark.slow


def fewt(*args) -> SimpleNamespace:
    """``fewt *args`` in this process: ``main()`` as the console script calls it, with its stdout and
    stderr captured and argparse's exit turned into the exit code. A fresh Python per command costs 3-4 s
    here, more than any of these failing commands; the console script itself is run as a process in
    :func:`test_the_console_script_exits_with_mains_code_and_prints_the_traceback_only_with_verbose`.
    Log records go to the captured stderr too, as the console's logging sends them to the terminal, so
    that a logged traceback is seen."""
    out, err = io.StringIO(), io.StringIO()
    handler = logging.StreamHandler(err)
    logging.getLogger().addHandler(handler)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exit_:  # argparse's usage errors
                code = exit_.code
    finally:
        logging.getLogger().removeHandler(handler)
    return SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


def fewt_process(*args) -> subprocess.CompletedProcess:
    """``fewt *args`` as a user runs it: a new Python through the console script's module."""
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-m", "fewt_policy.cli", *args], capture_output=True, text=True,
                          timeout=300, env=env)


def assert_one_line_error(res, command: str, code: int, *needles: str):
    assert res.returncode == code, (res.returncode, res.stderr[-2000:])
    lines = [line for line in res.stderr.splitlines() if line.startswith(f"fewt {command}: error:")]
    assert len(lines) == 1, res.stderr[-2000:]
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def bad_checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpts")
    marker = root / "pwned"

    class RunsCommand:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    torch.save({"format": 1, "config": {}, "model": RunsCommand()}, root / "evil.pt")
    (root / "corrupt.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all")
    return root, marker


def test_train_errors(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "out"
    res = fewt("train", "--data", str(tmp_path / "missing"), "--out", str(out), "--steps", "1")
    assert_one_line_error(res, "train", 1, "missing", "does not exist")
    res = fewt("train", "--data", str(empty), "--out", str(out), "--steps", "1")
    assert_one_line_error(res, "train", 1, "no episode_<i>.hdf5")
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "episode_0.hdf5").write_bytes(b"not an hdf5 file")
    res = fewt("train", "--data", str(corrupt), "--out", str(out), "--steps", "1")
    assert_one_line_error(res, "train", 1, "episode_0.hdf5")
    data = write_episodes(tmp_path / "ok", n=2)
    res = fewt("train", "--data", str(data), "--out", str(out), "--steps", "1", "--set", "warp_drive=1")
    assert_one_line_error(res, "train", 2, "warp_drive")
    assert not out.exists()  # nothing was started


def test_the_console_script_exits_with_mains_code_and_prints_the_traceback_only_with_verbose(tmp_path):
    args = ("train", "--data", str(tmp_path / "missing"), "--steps", "1")
    res = fewt_process(*args)
    assert_one_line_error(res, "train", 1, "missing", "does not exist")
    res = fewt_process("train", "--preset", "actt", "--data", str(tmp_path))  # argparse's exit
    assert_one_line_error(res, "train", 2, "actt")
    res = fewt_process("-v", *args)
    assert res.returncode == 1 and "Traceback" in res.stderr


def test_record_and_eval_usage_errors(tmp_path, bad_checkpoints):
    out = tmp_path / "rec"
    res = fewt("record", "--task", "fold_laundry", "--episodes", "2", "--out", str(out))
    assert_one_line_error(res, "record", 2, "fold_laundry", "transfer_cube")
    res = fewt("record", "--task", "transfer_cube", "--episodes", "-3", "--out", str(out))
    assert_one_line_error(res, "record", 2, "-3", "positive")
    assert not out.exists()
    root, _ = bad_checkpoints
    res = fewt("eval", "--ckpt", str(root / "evil.pt"), "--task", "fold_laundry")
    assert_one_line_error(res, "eval", 2, "fold_laundry")
    assert "eval fold_laundry" not in res.stderr  # no progress bar was started


def test_every_checkpoint_command_refuses_a_code_executing_pickle(tmp_path, bad_checkpoints):
    root, marker = bad_checkpoints
    episode = write_episodes(tmp_path / "d", n=1) / "episode_0.hdf5"
    for args in (
        ("eval", "--ckpt", str(root / "evil.pt"), "--task", "transfer_cube", "--episodes", "1"),
        ("gradcam", "--ckpt", str(root / "evil.pt"), "--episode", str(episode), "--out", str(tmp_path / "g.png")),
        ("export", "--ckpt", str(root / "evil.pt"), "--out", str(tmp_path / "p.onnx")),
    ):
        res = fewt(*args)
        assert_one_line_error(res, args[0], 1, "arbitrary Python objects", "nothing in it was executed")
    assert not marker.exists()


def test_missing_and_corrupt_checkpoints(tmp_path, bad_checkpoints):
    root, _ = bad_checkpoints
    res = fewt("eval", "--ckpt", str(tmp_path / "none.safetensors"), "--task", "transfer_cube")
    assert_one_line_error(res, "eval", 1, "does not exist")
    res = fewt("eval", "--ckpt", str(root / "corrupt.safetensors"), "--task", "transfer_cube")
    assert_one_line_error(res, "eval", 1, "cannot be read")
    res = fewt("export", "--ckpt", str(root / "corrupt.safetensors"), "--out", str(tmp_path / "p.onnx"))
    assert_one_line_error(res, "export", 1, "cannot be read")
    res = fewt("export", "--ckpt", str(root / "corrupt.safetensors"), "--out", str(tmp_path / "p.pt"))
    assert_one_line_error(res, "export", 2, "p.pt", ".onnx")
    assert not (tmp_path / "p.onnx").exists()


def test_other_commands_fail_in_one_line(tmp_path, bad_checkpoints):
    res = fewt("blocks", "--image-size", "0x0")
    assert_one_line_error(res, "blocks", 2, "image size must be positive")
    res = fewt("video", str(tmp_path / "missing.hdf5"), str(tmp_path / "v.mp4"))
    assert_one_line_error(res, "video", 1, "missing.hdf5")
    res = fewt("quickstart", "--budget-minutes", "-1", "--out", str(tmp_path / "qs"))
    assert_one_line_error(res, "quickstart", 2, "budget_minutes")
    assert not (tmp_path / "qs").exists()
    res = fewt("plots", "--runs", str(tmp_path / "no_run"), "--out", str(tmp_path))
    assert_one_line_error(res, "plots", 1, "no_run")
    res = fewt("train", "--preset", "actt", "--data", str(tmp_path))
    assert_one_line_error(res, "train", 2, "actt")
    root, marker = bad_checkpoints
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes((root / "evil.pt").read_bytes())
    data = write_episodes(tmp_path / "d", n=2)
    res = fewt("train", "--data", str(data), "--out", str(run), "--steps", "1", "--resume", "--resize")
    assert_one_line_error(res, "train", 1, "arbitrary Python objects")
    assert not marker.exists()
