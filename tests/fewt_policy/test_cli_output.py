"""What the ``fewt`` commands print and write on their default path: only what the user needs."""

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fewt_policy.episodes import write_episodes

pytestmark = pytest.mark.slow

TINY_SET = ["--set", "image_size=[64,64]", "--set", "hidden_dim=32", "--set", "dim_feedforward=64", "--set",
            "n_heads=2", "--set", "chunk_size=8", "--set", "n_action_steps=8", "--set", "backbone_attn_factor=8"]


def fewt(*args, cwd=None, stderr_to=None, code_prefix=None):
    """Run ``fewt``; ``stderr_to`` sends stderr to that file (not a terminal), ``code_prefix`` runs
    Python before the command (to take a module away)."""
    env = dict(os.environ, MUJOCO_GL="egl")
    cmd = [sys.executable, "-m", "fewt_policy.cli", *args]
    if code_prefix:
        cmd = [sys.executable, "-c", f"{code_prefix}; import sys; from fewt_policy.cli import main; "
               f"sys.exit(main({list(args)!r}))"]
    if stderr_to is not None:
        with open(stderr_to, "w") as err:
            res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=err, text=True, timeout=600, env=env, cwd=cwd)
        res.stderr = Path(stderr_to).read_text()
        return res
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=cwd)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny FEWT run trained through the CLI with stderr to a file, as under nohup or CI."""
    root = tmp_path_factory.mktemp("cli_output")
    data = write_episodes(root / "data", n=2, length=24, size=(64, 64))
    res = fewt("train", "--preset", "fewt", "--scale", "cpu", "--data", str(data), "--out", str(root / "run"),
               "--steps", "60", "--val-every", "30", "--save-every", "30", *TINY_SET, stderr_to=root / "train.err")
    assert res.returncode == 0, res.stderr[-2000:]
    return root, data, res


def _bar_updates(stderr: str) -> int:
    """How many times a progress bar was drawn (tqdm separates redraws with carriage returns)."""
    return sum(1 for part in stderr.replace("\r", "\n").splitlines() if part.startswith("Training"))


def test_train_prints_one_summary_line_and_a_quiet_log(run):
    root, _, res = run
    (line,) = res.stdout.strip().splitlines()
    assert line.startswith("trained to step 60 in ") and "best.safetensors" in line and "{" not in line
    # 60 steps in a few seconds: the bar is drawn at its start and its end, not twice per step
    assert _bar_updates(res.stderr) <= 3, res.stderr
    assert "INFO" not in res.stderr or all(" fewt" in x or "freqattn" in x or "sim_tasks" in x
                                           for x in res.stderr.splitlines() if x.startswith("INFO"))


def test_checkpoints_and_results_are_readable_by_the_group(run):
    root, _, _ = run
    mask = os.umask(0)
    os.umask(mask)
    for name in ("last.safetensors", "best.safetensors", "config.json"):
        mode = stat.S_IMODE(os.stat(root / "run" / name).st_mode)
        assert mode == 0o666 & ~mask, (name, oct(mode))


def test_export_prints_one_line_and_without_onnx_says_what_to_install(run, tmp_path):
    root, _, _ = run
    res = fewt("export", "--ckpt", str(root / "run" / "last.safetensors"), "--out", str(tmp_path / "p.onnx"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.count("\n") == 1 and "max |diff|" in res.stdout
    assert len(res.stderr.splitlines()) <= 1, res.stderr  # our own INFO line at most; no onnx_ir passes
    res = fewt("export", "--ckpt", str(root / "run" / "last.safetensors"), "--out", str(tmp_path / "q.onnx"),
               code_prefix="import sys; sys.modules['onnxscript'] = None")
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "pip install 'freqattn[export]'" in res.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "q.onnx").exists()


def test_a_tiny_policy_is_refused_a_dynamic_image_size(run, tmp_path):
    root, _, _ = run
    res = fewt("export", "--ckpt", str(root / "run" / "last.safetensors"), "--out", str(tmp_path / "d.onnx"),
               "--dynamic-image-size")
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "export it without dynamic_image_size" in res.stderr and "64x64" in res.stderr
    assert not (tmp_path / "d.onnx").exists()


def test_gradcam_out_without_suffix_writes_and_prints_the_png(run, tmp_path):
    root, data, _ = run
    res = fewt("gradcam", "--ckpt", str(root / "run" / "last.safetensors"), "--episode", str(data / "episode_0.hdf5"),
               "--frame", "3", "--out", str(tmp_path / "cam"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == str(tmp_path / "cam.png") and (tmp_path / "cam.png").is_file()


def test_video_formats_and_a_missing_episode(run, tmp_path):
    _, data, _ = run
    res = fewt("video", str(data / "episode_0.hdf5"), str(tmp_path / "v.avi"))
    assert res.returncode == 1 and "written as .mp4 or .gif; got" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "v.avi").exists()
    res = fewt("video", str(data / "episode_0.hdf5"), str(tmp_path / "v.gif"))
    assert res.returncode == 0 and res.stdout.strip() == str(tmp_path / "v.gif")
    res = fewt("video", str(data / "episode_9.hdf5"), str(tmp_path / "w.gif"))
    assert res.returncode == 1 and "no such episode file" in res.stderr and "corrupt" not in res.stderr


def test_flops_counts_at_the_scale_and_without_third_party_warnings():
    res = fewt("flops", "--presets", "act", "--scale", "cpu")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "at 120x160" in res.stdout
    assert "Warning" not in res.stderr and "deprecated" not in res.stderr, res.stderr


def test_record_and_eval_print_their_results_once_and_no_third_party_info(tmp_path):
    pytest.importorskip("mujoco")
    res = fewt("record", "--task", "transfer_cube", "--episodes", "1", "--out", str(tmp_path / "d"), "--size",
               "64x64")
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.count("scripted success") == 1 and "scripted success" not in res.stderr
    assert "OpenGL" not in res.stderr and "Exception ignored" not in res.stderr, res.stderr


def test_an_env_never_closed_exits_quietly():
    pytest.importorskip("mujoco")
    code = ("from sim_tasks import make_env; env = make_env('transfer_cube', cameras=('top',), image_size=(32, 32)); "
            "env.reset(seed=0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, MUJOCO_GL="egl"))
    assert res.returncode == 0 and "Exception ignored" not in res.stderr, res.stderr


def test_eval_json_and_table(run, tmp_path):
    pytest.importorskip("mujoco")
    root, _, _ = run
    res = fewt("eval", "--ckpt", str(root / "run" / "last.safetensors"), "--task", "transfer_cube", "--episodes", "1",
               "--out", str(tmp_path / "e.json"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 1
    assert "OpenGL" not in res.stderr and "Exception ignored" not in res.stderr, res.stderr
