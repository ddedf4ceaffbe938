"""Policy network: shapes through every preset, parameter parity, loss, KL, ensembling, bad input."""

import math

import pytest
import torch

from fewt_policy import PRESETS, FEWTConfig, FEWTPolicy, TemporalEnsembler, make_config, make_policy
from fewt_policy.modeling_fewt import crop_images
from tests.fewt_policy.episodes import tiny_config


def n_trainable(m):
    return sum(p.numel() for p in m.parameters() if p.requires_grad)


def make_batch(cfg: FEWTConfig, b=2, pad_from=None):
    batch = {
        "qpos": torch.randn(b, cfg.state_dim),
        "images": torch.rand(b, len(cfg.cameras), 3, *cfg.image_size),
        "actions": torch.randn(b, cfg.chunk_size, cfg.action_dim),
        "is_pad": torch.zeros(b, cfg.chunk_size, dtype=torch.bool),
    }
    if pad_from is not None:
        batch["is_pad"][:, pad_from:] = True
    if cfg.use_imu:
        batch["imu"] = torch.randn(b, cfg.imu_dim)
    return batch


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_runs_train_and_inference(preset):
    cfg = tiny_config(preset, cameras=("top", "left_wrist"))
    policy = FEWTPolicy(cfg)
    loss, info = policy(make_batch(cfg))
    loss.backward()
    assert math.isfinite(loss.item()) and {"l1", "kl", "loss"} <= set(info)
    policy.eval()
    loss_eval, _ = policy(make_batch(cfg))  # validation runs in eval mode
    assert math.isfinite(loss_eval.item())
    obs = make_batch(cfg, b=1)
    del obs["actions"], obs["is_pad"]
    assert policy.predict_action_chunk(obs).shape == (1, cfg.chunk_size, cfg.action_dim)
    assert policy.select_action(obs).shape == (1, cfg.action_dim)


def n_backbone_norm(policy):
    norms = (torch.nn.GroupNorm, torch.nn.BatchNorm2d)
    return sum(p.numel() for m in policy.model.backbone.modules() if isinstance(m, norms) for p in m.parameters())


def test_parameter_parity_with_lerobot_and_act():
    # The full recipe is ACT's: frozen BatchNorm (buffers, not parameters), so the trainable count is
    # LeRobot's ACTPolicy's exactly (1 decoder layer, 1 camera, 14-D state/action): 51,613,582.
    act = make_policy("act", load_pretrained=False)
    assert n_backbone_norm(act) == 0 and n_trainable(act) == 51_613_582
    # ACT as published builds 7 decoder layers: 83.9 M.
    assert n_trainable(make_policy("act_original", load_pretrained=False)) == pytest.approx(83.9e6, rel=0.005)
    # Trained from scratch (the cpu recipe), the norms learn a scale and a shift per channel:
    # 2 x (64 + 4 x 64 + 5 x 128 + 5 x 256 + 5 x 512) = 9,600 for ResNet18.
    assert n_backbone_norm(make_policy("act", "cpu")) == 9_600


def test_block_deltas_match_table1():
    base = n_trainable(make_policy("act", load_pretrained=False))
    assert n_trainable(make_policy("ema_act", load_pretrained=False)) - base == 2624
    assert n_trainable(make_policy("fe_ema_act", load_pretrained=False)) - base == 5489


def test_act_original_reads_first_decoder_layer():
    cfg = tiny_config("act_original")
    assert cfg.n_decoder_layers == 7 and cfg.decoder_output_layer == 1
    policy = FEWTPolicy(cfg).eval()
    obs = make_batch(cfg, b=1)
    del obs["actions"], obs["is_pad"]
    before = policy.predict_action_chunk(obs)
    with torch.no_grad():
        for layer in policy.model.decoder[1:]:  # layers 2-7 cannot influence the output
            for p in layer.parameters():
                p.add_(1.0)
    torch.testing.assert_close(policy.predict_action_chunk(obs), before)


def test_l1_averages_over_valid_entries_only():
    cfg = tiny_config(use_vae=False)
    policy = FEWTPolicy(cfg).eval()
    batch = make_batch(cfg, pad_from=5)
    loss, info = policy(batch)
    batch2 = dict(batch, actions=batch["actions"].clone())
    batch2["actions"][:, 5:] = 1e6  # padded targets must not matter
    loss2, _ = policy(batch2)
    assert loss.item() == pytest.approx(loss2.item())
    with torch.no_grad():
        pred, _ = policy.model(*policy._prepare(batch))
    target = (batch["actions"] - policy.actions_mean) / policy.actions_std
    expected = (pred - target)[:, :5].abs().mean()
    assert info["l1"] == pytest.approx(expected.item(), rel=1e-5)
    assert info["kl"] == 0.0


def test_kl_closed_form(monkeypatch):
    cfg = tiny_config(kl_weight=2.5)
    policy = FEWTPolicy(cfg)
    mu = torch.tensor([[0.5, -1.0, 0.0, 2.0], [0.0, 0.0, 0.0, 0.0]])
    logvar = torch.tensor([[0.0, math.log(2.0), -1.0, 0.3], [0.0, 0.0, 0.0, 0.0]])
    monkeypatch.setattr(policy.model, "encode_latent", lambda *a, **k: (mu, logvar))
    _, info = policy(make_batch(cfg))
    per_sample = 0.5 * (mu**2 + logvar.exp() - 1 - logvar).sum(-1)
    assert info["kl"] == pytest.approx(per_sample.mean().item(), rel=1e-6)
    assert info["loss"] == pytest.approx(info["l1"] + 2.5 * info["kl"], rel=1e-6)


def test_temporal_ensembler_matches_offline_reference():
    """Online ensembling against ACT's offline all_time_actions buffer (imitate_episodes.py)."""
    k, steps, a, coeff = 5, 13, 3, 0.01
    torch.manual_seed(0)
    chunks = torch.randn(steps, 1, k, a)
    buf = torch.zeros(steps, steps + k, a)
    for t in range(steps):
        buf[t, t : t + k] = chunks[t, 0]
    ens = TemporalEnsembler(coeff, k)
    for t in range(steps):
        online = ens.update(chunks[t])
        populated = list(range(max(0, t - k + 1), t + 1))  # oldest first
        preds = buf[populated, t]
        w = torch.exp(-coeff * torch.arange(len(populated), dtype=torch.float32))
        offline = (preds * (w / w.sum())[:, None]).sum(0)
        torch.testing.assert_close(online[0], offline)


def test_select_action_queue_and_ensembling_modes():
    cfg = tiny_config(n_action_steps=3)
    policy = FEWTPolicy(cfg).eval()
    obs = make_batch(cfg, b=1)
    del obs["actions"], obs["is_pad"]
    chunk = policy.predict_action_chunk(obs)
    got = [policy.select_action(obs) for _ in range(3)]
    torch.testing.assert_close(torch.cat(got), chunk[0, :3])
    ens = FEWTPolicy(tiny_config(n_action_steps=1, temporal_ensemble_coeff=0.01)).eval()
    ens.load_state_dict(policy.state_dict())
    torch.testing.assert_close(ens.select_action(obs), chunk[:, 0])  # first step: one prediction


def test_normalization_stats_are_saved_with_the_weights():
    cfg = tiny_config()
    policy = FEWTPolicy(cfg)
    stats = {"qpos": {"mean": torch.arange(14.0), "std": torch.full((14,), 1e-4)},
             "actions": {"mean": torch.ones(14), "std": torch.full((14,), 2.0)}}
    policy.set_normalization(stats)
    assert torch.all(policy.qpos_std == 1e-2)  # clipped like ACT
    restored = FEWTPolicy(cfg)
    restored.load_state_dict(policy.state_dict())
    torch.testing.assert_close(restored.normalization_stats()["qpos"]["mean"], torch.arange(14.0))


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda b: b.update(qpos=torch.randn(2, 13)), r"batch\['qpos'\] has shape \(2, 13\); expected \(2, 14\)"),
        (lambda b: b.update(images=torch.rand(2, 1, 3, 32, 32)), r"batch\['images'\] has shape"),
        (lambda b: b.pop("images"), "missing keys"),
        (lambda b: b["qpos"].__setitem__((0, 0), float("nan")), "non-finite"),
        (lambda b: b.update(is_pad=torch.zeros(2, 8)), "must be bool"),
        (lambda b: b.update(actions=torch.randn(2, 7, 14)), r"batch\['actions'\] has shape \(2, 7, 14\)"),
    ],
)
def test_bad_batches_raise(mutate, match):
    cfg = tiny_config()
    batch = make_batch(cfg)
    mutate(batch)
    with pytest.raises(ValueError, match=match):
        FEWTPolicy(cfg)(batch)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(hidden_dim=30, n_heads=4), "divisible by n_heads"),
        (dict(backbone_attn="cbam"), "backbone_attn must be one of"),
        (dict(decoder_output_layer=3, n_decoder_layers=2), "decoder_output_layer"),
        (dict(ts_dwt=True, ts_dwt_layers=(5,)), "ts_dwt_layers"),
        (dict(temporal_ensemble_coeff=0.01, n_action_steps=10), "n_action_steps=1"),
        (dict(image_size=(16, 16)), "image_size"),
        (dict(cameras=()), "cameras"),
        (dict(image_size=(96, 128), image_crop=(96, 130)), r"image_crop must be None or \(h, w\).*\(96, 130\)"),
        (dict(image_crop=(16, 16)), "image_crop"),
    ],
)
def test_bad_configs_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FEWTConfig(**kwargs)


def test_make_config_errors_and_cpu_scale():
    with pytest.raises(ValueError, match="unknown preset 'acts'"):
        make_config("acts")
    with pytest.raises(ValueError, match="no fields"):
        make_config("act", hiden_dim=3)
    cpu = make_config("fewt", "cpu")
    assert cpu.image_size == (120, 160) and cpu.hidden_dim == 128 and cpu.backbone_attn == "fe_ema"
    assert cpu.encoder_ts_dwt_layers == (cpu.n_encoder_layers - 1,)


def test_scale_holds_out_validation_episodes_as_its_recipe_says(tmp_path):
    from fewt_policy import RECIPES, Recipe
    from fewt_policy.train import TrainConfig

    # both recipes hold out 20% of the episodes for the validation loss; the scale owns the number
    assert TrainConfig(data=str(tmp_path), scale="cpu").val_fraction == RECIPES["cpu"].val_fraction == 0.2
    assert TrainConfig(data=str(tmp_path), scale="full").val_fraction == RECIPES["full"].val_fraction == 0.2
    assert TrainConfig(data=str(tmp_path), scale="cpu", val_fraction=0.0).val_fraction == 0.0  # an override wins
    with pytest.raises(ValueError, match="val_fraction must be in \\[0, 1\\) or None; got 1.5"):
        TrainConfig(data=str(tmp_path), val_fraction=1.5)
    with pytest.raises(ValueError, match="Recipe.val_fraction must be in \\[0, 1\\); got -0.1"):
        Recipe(policy={}, steps=10, val_fraction=-0.1)
    # a recipe that holds out another fraction is another study (its digest differs)
    base = Recipe(policy={}, steps=10)
    assert Recipe(policy={}, steps=10, val_fraction=0.0).digest() != base.digest()
    assert Recipe(policy={}, steps=10, val_fraction=0.2).digest() == base.digest()


def test_cls_only_last_vae_layer_matches_the_full_layer():
    """The CVAE encoder computes only the CLS token in its last layer: exactly what the full layer gives."""
    cfg = tiny_config(n_vae_encoder_layers=2)
    policy = FEWTPolicy(cfg).eval()
    batch = make_batch(cfg, pad_from=5)
    qpos, _, _ = policy._prepare(batch)
    actions = policy._norm("actions", batch["actions"])
    mu, logvar = policy.model.encode_latent(qpos, actions, batch["is_pad"], None)
    m = policy.model
    x = torch.cat([m.vae_cls_embed.weight[None].expand(2, 1, -1), m.vae_state_proj(qpos)[:, None],
                   m.vae_action_proj(actions)], 1)
    mask = torch.cat([batch["is_pad"].new_zeros(2, 2), batch["is_pad"]], 1)
    for layer in m.vae_encoder:
        x = layer(x, m.vae_pos, key_padding_mask=mask)
    ref_mu, ref_logvar = m.vae_latent_proj(x[:, 0]).chunk(2, -1)
    torch.testing.assert_close(mu, ref_mu)
    torch.testing.assert_close(logvar, ref_logvar)


def test_temporal_ensemble_coeff_is_a_number_or_none():
    for bad in ("None", -0.1, True):
        with pytest.raises(ValueError, match=r"temporal_ensemble_coeff must be None \(the chunk queue\) or a number"):
            make_config("act", "cpu", temporal_ensemble_coeff=bad)
    assert make_config("act", "cpu", temporal_ensemble_coeff=0.01, n_action_steps=1).action_steps == 1


def _coordinate_images(b, n, h, w):
    """Images whose every pixel holds ``1000 y + x``, so a crop's values say where it was cut."""
    yx = torch.arange(h)[:, None] * 1000 + torch.arange(w)[None, :]
    return yx.float().expand(b, n, 3, h, w).clone()


def test_crop_images_cuts_windows_without_resampling():
    images = _coordinate_images(4, 2, 40, 50)
    centre = crop_images(images, (33, 42), random=False)
    assert centre.shape == (4, 2, 3, 33, 42)
    assert centre[0, 0, 0, 0, 0].item() == 3 * 1000 + 4  # offsets (40 - 33) // 2 and (50 - 42) // 2
    torch.manual_seed(0)
    offsets = set()
    for _ in range(50):
        crops = crop_images(images, (33, 42), random=True)
        corner = crops[..., 0, 0, 0].flatten().long()  # (B N,) top-left values
        for top, left in zip((corner // 1000).tolist(), (corner % 1000).tolist()):
            assert 0 <= top <= 7 and 0 <= left <= 8
            offsets.add((top, left))
        # every crop is the exact window of the original at its offset
        expected = _coordinate_images(1, 1, 40, 50)[0, 0, 0, top : top + 33, left : left + 42]
        torch.testing.assert_close(crops[-1, -1, 0], expected, rtol=0, atol=0)
    assert {t for t, _ in offsets} == set(range(8)) and {x for _, x in offsets} == set(range(9))
    with pytest.raises(ValueError, match="crop 41x42 is larger than the images, 40x50"):
        crop_images(images, (41, 42), random=False)


def test_image_crop_reads_the_centre_window_at_inference_and_trains_on_random_ones():
    cfg = tiny_config(image_crop=(tiny_config().image_size[0] - 8, tiny_config().image_size[1] - 8))
    torch.manual_seed(0)
    policy = FEWTPolicy(cfg).eval()
    obs = make_batch(cfg, b=1)
    del obs["actions"], obs["is_pad"]
    before = policy.predict_action_chunk(obs)
    border = {**obs, "images": obs["images"].clone()}
    border["images"][..., :4, :] = 1.0 - border["images"][..., :4, :]  # outside the centre window
    border["images"][..., :, -4:] = 1.0 - border["images"][..., :, -4:]
    torch.testing.assert_close(policy.predict_action_chunk(border), before)
    inside = {**obs, "images": obs["images"].clone()}
    inside["images"][..., 4:8, 4:8] = 1.0 - inside["images"][..., 4:8, 4:8]
    assert not torch.allclose(policy.predict_action_chunk(inside), before)
    # in training the windows move: without the CVAE's sampling or dropout, the same batch gives
    # one loss without a crop and different ones with it
    batch = make_batch(cfg)
    for crop, n_losses in ((None, 1), (cfg.image_crop, 4)):
        torch.manual_seed(1)
        policy = FEWTPolicy(cfg.replace(image_crop=crop, use_vae=False)).train()
        assert len({policy(batch)[0].item() for _ in range(4)}) == n_losses
