"""Scripted success on a few seeds, the HDF5 round trip, resumption, corrupted files, determinism."""

import h5py
import numpy as np
import pytest

from fewt_io.episodes import DatasetError, read_episode, read_episode_info
from sim_tasks.recording import RecordConfig, record, write_video
from sim_tasks.scripted import plan_episode, replay_episode, scripted_episode
from sim_tasks.tasks import make_task

pytestmark = pytest.mark.mujoco


@pytest.mark.parametrize("task_name, seeds", [
    ("transfer_cube", [0, 1, 2, 4]),
    ("insertion", [0, 2, 3]),
    ("building_blocks", [0, 1]),
    ("drawer_storage", [0, 1]),
    ("lifted_curtain", [0]),
    ("strip_transfer", [0, 1]),
    ("mobile_transfer_cube", [0]),
])
def test_scripted_policy_succeeds(task_name, seeds):
    task = make_task(task_name)
    for seed in seeds:
        ep = replay_episode(task, plan_episode(task, seed), cameras=())
        assert ep.success, (seed, ep.max_stage)
        assert ep.reward.max() == task.max_stage and len(ep.action) == task.episode_len


def test_same_seed_identical_episode():
    task = make_task("transfer_cube")
    a = scripted_episode(task, 5, cameras=())
    b = scripted_episode(task, 5, cameras=())
    for key in ("qpos", "qvel", "action", "env_state", "reward"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


@pytest.mark.slow
def test_record_round_trip_resume_and_video(tmp_path):
    out = tmp_path / "data"
    cfg = RecordConfig(task="transfer_cube", episodes=2, out=str(out), image_size=(48, 64), progress=False)
    summary = record(cfg)
    assert summary.episodes == 2 and summary.succeeded == 2 and summary.size_bytes > 0
    ep = read_episode(out / "episode_1.hdf5")
    assert ep["qpos"].shape == (400, 14) and ep["action"].shape == (400, 14)
    assert ep["images"]["top"].shape == (400, 48, 64, 3) and ep["env_state"].shape == (400, 7)
    assert ep["attrs"]["sim"] and ep["attrs"]["task"] == "transfer_cube" and ep["reward"].max() == 4
    with h5py.File(out / "episode_0.hdf5") as f:
        seed0 = int(f.attrs["seed"])
        assert f["/observations/qpos"].dtype == np.float32
    # The recorded episode is exactly the scripted replay of its seed.
    again = scripted_episode(make_task("transfer_cube"), seed0, cameras=("top",), image_size=(48, 64))
    np.testing.assert_allclose(read_episode(out / "episode_0.hdf5")["action"], again.action.astype(np.float32))

    # Resume: a deleted episode is re-made, the others are kept untouched.
    mtime = (out / "episode_0.hdf5").stat().st_mtime_ns
    (out / "episode_1.hdf5").unlink()
    summary = record(RecordConfig(task="transfer_cube", episodes=3, out=str(out), image_size=(48, 64),
                                  progress=False))
    assert summary.kept == 1 and (out / "episode_0.hdf5").stat().st_mtime_ns == mtime
    assert sorted(p.name for p in out.iterdir()) == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]

    gif = write_video(out / "episode_0.hdf5", tmp_path / "ep.gif", stride=20)
    assert gif.stat().st_size > 0


def test_our_fields_of_view_are_recorded_and_frames_from_others_are_remade(tmp_path):
    import shutil

    from sim_tasks.constants import TOP_ZOOM_FOVY, WRIST_FOVY
    from sim_tasks.recording import _existing

    out = tmp_path / "data"
    # only our own cameras: each records its field of view, and each costs a render per step
    cfg = RecordConfig(task="transfer_cube", episodes=1, out=str(out), cameras=("left_wrist", "top_zoom"),
                       image_size=(24, 32), progress=False)
    record(cfg)
    path, good = out / "episode_0.hdf5", tmp_path / "good.hdf5"
    assert set(read_episode_info(path).cameras) == {"left_wrist", "top_zoom"}
    shutil.copy(path, good)
    with h5py.File(path) as f:
        assert f.attrs["wrist_fovy"] == WRIST_FOVY and f.attrs["top_zoom_fovy"] == TOP_ZOOM_FOVY
    # An episode without the attribute (gym-aloha's 20-degree wrist cameras) or with another zoom is
    # not kept; the check is the one record() makes before it records what is missing.
    for key, other in (("wrist_fovy", None), ("top_zoom_fovy", 30.0)):
        shutil.copy(good, path)
        with h5py.File(path, "r+") as f:
            if other is None:
                del f.attrs[key]
            else:
                f.attrs[key] = other
        assert _existing(cfg) == {} and not path.exists(), key
    # and record() re-records such an episode instead of mixing it with frames of its own cameras
    shutil.copy(good, path)
    with h5py.File(path, "r+") as f:
        f.attrs["top_zoom_fovy"] = 30.0
    summary = record(cfg)
    assert summary.kept == 0 and summary.succeeded == 1
    with h5py.File(path) as f:
        assert f.attrs["top_zoom_fovy"] == TOP_ZOOM_FOVY and f.attrs["wrist_fovy"] == WRIST_FOVY
        seed = int(f.attrs["seed"])
    assert _existing(cfg) == {0: seed}  # its own episode is kept


def _make_file(path, n=10, **overrides):
    from fewt_io.episodes import write_episode

    data = {"qpos": np.zeros((n, 14)), "qvel": np.zeros((n, 14)), "action": np.zeros((n, 14)),
            "images": {"top": np.zeros((n, 8, 8, 3), np.uint8)}, "reward": np.zeros(n), "env_state": np.zeros((n, 7))}
    data.update(overrides)
    write_episode(path, data, {"task": "transfer_cube", "seed": 0})


def test_reader_errors_name_file_and_key(tmp_path):
    good = tmp_path / "episode_0.hdf5"
    _make_file(good)
    assert read_episode_info(good).length == 10
    bad_len = tmp_path / "episode_1.hdf5"
    _make_file(bad_len, reward=np.zeros(9))
    with pytest.raises(DatasetError, match=r"episode_1\.hdf5: '/reward' has 9 steps"):
        read_episode(bad_len)
    missing = tmp_path / "episode_2.hdf5"
    _make_file(missing)
    with h5py.File(missing, "a") as f:
        del f["/observations/qpos"]
    with pytest.raises(DatasetError, match=r"episode_2\.hdf5: missing key '/observations/qpos'"):
        read_episode(missing)
    truncated = tmp_path / "episode_3.hdf5"
    _make_file(truncated)
    truncated.write_bytes(truncated.read_bytes()[:3000])
    with pytest.raises(DatasetError, match=r"episode_3\.hdf5: cannot be opened"):
        read_episode(truncated)


def test_write_is_atomic_on_failure(tmp_path):
    path = tmp_path / "episode_0.hdf5"
    with pytest.raises(Exception):  # noqa: B017 - any failure while writing
        _make_file(path, images={"top": object()})
    assert list(tmp_path.iterdir()) == []  # neither the episode nor a temporary file is left
