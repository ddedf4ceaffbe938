"""Closed loop: a small FEWT trained on two recorded demonstrations solves TransferCube in MuJoCo.

A loss that falls proves nothing about a policy; this test rolls the trained policy out in the
environment on a seed it was trained on and asks for the task's final stage (the cube transferred
to the other gripper, in the air), with the whole pipeline as a user runs it: ``record`` ->
``train`` (the ``cpu`` recipe, shrunk) -> ``evaluate``.
"""

import pytest

pytest.importorskip("mujoco")
pytestmark = [pytest.mark.slow, pytest.mark.mujoco]

# The cpu recipe at a CI size: 64x80 images, width 64, one encoder layer, no dropout or augmentation
# (the test asks the policy to reproduce demonstrations it has seen, not to generalise).
SMALL = dict(image_size=(64, 80), hidden_dim=64, n_heads=2, dim_feedforward=128, n_encoder_layers=1,
             n_vae_encoder_layers=1, lr=1e-3, lr_backbone=1e-3, lr_warmup_steps=50, augment_shift=0, dropout=0.0,
             temporal_ensemble_coeff=0.01)
# Note: at this size the chunk queue misses the cube on seed 0 and temporal ensembling transfers it; the
# full-size recipe is the other way round (docs/results.md). One thread: the run is then reproducible.
STEPS = 600


def test_trained_policy_transfers_the_cube_on_a_training_seed(tmp_path):
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _record_train_and_roll_out(tmp_path)
    finally:
        torch.set_num_threads(threads)


def _record_train_and_roll_out(tmp_path):
    from fewt_policy.evaluate import EvalConfig, evaluate
    from fewt_policy.train import TrainConfig, train
    from sim_tasks.recording import RecordConfig, record

    data = tmp_path / "data"
    summary = record(RecordConfig(task="transfer_cube", episodes=2, out=str(data), image_size=SMALL["image_size"],
                                  seed=0, progress=False))
    assert summary.episodes == 2
    run = tmp_path / "run"
    train(TrainConfig(data=str(data), preset="fewt", scale="cpu", steps=STEPS, out=str(run), val_fraction=0.0,
                      save_every=STEPS, val_every=STEPS, overrides=SMALL, progress=False, tensorboard=False))
    result = evaluate(EvalConfig(ckpt=str(run / "last.safetensors"), task="transfer_cube", episodes=1, seed=0,
                                 workers=1, progress=False))
    episode = result["per_episode"][0]
    assert episode["success"], f"the trained policy reached stage {episode['max_stage']} of 4 on seed 0: {result}"
