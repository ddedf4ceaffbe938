"""The inference input contract (fewt_policy.observation): what select_action takes, and what it refuses."""

import numpy as np
import pytest
import torch

from fewt_policy import FEWTPolicy
from tests.fewt_policy.episodes import tiny_config


def _policy(preset="act", **kw):
    torch.manual_seed(0)
    policy = FEWTPolicy(tiny_config(preset, **kw)).eval()
    # non-trivial statistics, so that a qpos handled wrongly changes the action
    dims = {"qpos": policy.config.state_dim, "actions": policy.config.action_dim, "imu": policy.config.imu_dim}
    policy.set_normalization({k: {"mean": torch.linspace(-1, 1, d), "std": torch.linspace(0.5, 2, d)}
                              for k, d in dims.items()})
    return policy


def _uint8_frame(h=64, w=64, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_uint8_and_float_images_give_the_same_action():
    policy = _policy()
    frame = _uint8_frame()
    qpos = np.linspace(-0.5, 0.5, 14)
    as_uint8 = policy.predict_action_chunk({"qpos": qpos, "images": {"top": frame}})
    # the same image as the float CHW tensor the training batches use, built independently of the converter
    chw = torch.tensor(frame, dtype=torch.float32).permute(2, 0, 1) / 255.0
    as_float = policy.predict_action_chunk({"qpos": torch.tensor(qpos, dtype=torch.float32)[None],
                                            "images": chw[None, None]})
    torch.testing.assert_close(as_uint8, as_float)
    # and the image matters: a black frame gives another action (so the equality above is not vacuous)
    black = policy.predict_action_chunk({"qpos": qpos, "images": {"top": np.zeros_like(frame)}})
    assert (black - as_uint8).abs().max() > 1e-3


def test_every_accepted_layout_gives_the_same_chunk():
    policy = _policy()
    frame = _uint8_frame()
    qpos = np.linspace(-0.5, 0.5, 14).astype(np.float64)
    ref = policy.predict_action_chunk({"qpos": qpos, "images": {"top": frame}})
    chw = torch.from_numpy(frame).permute(2, 0, 1)
    layouts = [
        {"qpos": torch.tensor(qpos)[None], "images": {"top": torch.from_numpy(frame)[None]}},  # (B, H, W, 3) torch
        {"qpos": qpos, "images": {"top": chw.numpy()}},  # (3, H, W) numpy uint8
        {"qpos": qpos[None], "images": {"top": (chw.float() / 255)[None]}},  # LeRobot: (B, 3, H, W) float
        {"qpos": qpos, "images": chw[None].numpy()},  # one (N, 3, H, W) array
        {"qpos": qpos, "images": {"top": frame, "unused_camera": frame}},  # extra cameras are ignored
    ]
    for obs in layouts:
        torch.testing.assert_close(policy.predict_action_chunk(obs), ref)


def test_an_environment_observation_works_as_it_comes():
    pytest.importorskip("mujoco")
    from sim_tasks import make_env

    policy = _policy()
    env = make_env("transfer_cube", cameras=("top",), image_size=(64, 64))
    try:
        obs, _ = env.reset(seed=0)
        assert obs["images"]["top"].dtype == np.uint8 and isinstance(obs["qpos"], np.ndarray)
        policy.reset()
        action = policy.select_action(obs)
        assert action.shape == (1, 14) and torch.isfinite(action).all()
        obs, *_ = env.step(action[0].numpy().astype(np.float64))
    finally:
        env.close()


def test_a_float_image_outside_zero_one_is_refused():
    policy = _policy()
    frame = _uint8_frame().astype(np.float32)  # a uint8 image cast to float without scaling
    with pytest.raises(ValueError, match=r"values in \[.*\]; expected float images in \[0, 1\]"):
        policy.select_action({"qpos": np.zeros(14), "images": {"top": frame}})
    with pytest.raises(ValueError, match="expected float images in"):
        policy.select_action({"qpos": torch.zeros(1, 14), "images": torch.full((1, 1, 3, 64, 64), 1.5)})


def test_types_are_checked_before_shapes_and_errors_name_what_was_expected():
    policy = _policy()
    frame = _uint8_frame()
    with pytest.raises(TypeError, match=r"observation\['qpos'\] must be a numpy array or a torch.Tensor; got list"):
        policy.select_action({"qpos": [0.0] * 14, "images": {"top": frame}})
    with pytest.raises(TypeError, match="dtype torch.int32; expected uint8"):
        policy.select_action({"qpos": np.zeros(14), "images": {"top": frame.astype(np.int32)}})
    with pytest.raises(ValueError, match=r"shape \(13,\); expected \(14,\) or \(B, 14\)"):
        policy.select_action({"qpos": np.zeros(13), "images": {"top": frame}})
    with pytest.raises(ValueError, match=r"shape \(32, 32, 3\); expected \(64, 64, 3\) or \(3, 64, 64\)"):
        policy.select_action({"qpos": np.zeros(14), "images": {"top": frame[:32, :32]}})
    with pytest.raises(ValueError, match=r"lacks cameras \['top'\]"):
        policy.select_action({"qpos": np.zeros(14), "images": {"left_wrist": frame}})
    with pytest.raises(ValueError, match="disagree on the batch axis"):
        policy.select_action({"qpos": np.zeros((2, 14)), "images": {"top": frame}})
    with pytest.raises(TypeError, match="must be a mapping"):
        policy.select_action(np.zeros(14))


def test_training_batches_refuse_unscaled_images():
    policy = _policy().train()
    cfg = policy.config
    batch = {"qpos": torch.zeros(2, 14), "images": torch.randint(0, 256, (2, 1, 3, *cfg.image_size), dtype=torch.uint8),
             "actions": torch.zeros(2, cfg.chunk_size, 14), "is_pad": torch.zeros(2, cfg.chunk_size, dtype=torch.bool)}
    with pytest.raises(TypeError, match="dtype torch.uint8; expected a float tensor in"):
        policy(batch)
    batch["images"] = batch["images"].float()
    with pytest.raises(ValueError, match="expected float images in"):
        policy(batch)


def test_imu_policies_take_the_imu_the_same_way():
    policy = _policy("fewt_imu")
    frame = _uint8_frame()
    imu = np.linspace(-1, 1, policy.config.imu_dim)
    a = policy.predict_action_chunk({"qpos": np.zeros(14), "imu": imu, "images": {"top": frame}})
    b = policy.predict_action_chunk({"qpos": torch.zeros(1, 14), "imu": torch.tensor(imu)[None],
                                     "images": {"top": frame[None]}})
    torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match=r"missing keys \['imu'\]"):
        policy.select_action({"qpos": np.zeros(14), "images": {"top": frame}})
