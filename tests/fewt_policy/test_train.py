"""Training: learning, resume, checkpoint provenance, seeding, FE-EMA logging, DDP, bf16, compile, refusals."""

import csv
import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors import safe_open

from fewt_policy.checkpoint import peek_checkpoint
from fewt_policy.dataset import (
    EpisodeDataset,
    list_episodes,
)
from fewt_policy.train import TrainConfig, load_checkpoint, load_policy, train
from tests.fewt_policy.episodes import TINY, losses, rewrite_checkpoint, tiny_train_config, write_episodes


@pytest.mark.slow
def test_tiny_policy_overfits_one_episode(tmp_path):
    data = write_episodes(tmp_path / "one", n=1, length=16, size=(48, 48))
    cfg = TrainConfig(data=str(data), preset="act", scale="full", steps=200, out=str(tmp_path / "run"),
                      val_fraction=0.0, log_every=10, save_every=1000, progress=False, tensorboard=False, batch_size=8,
                      overrides=dict(TINY, image_size=(48, 48), lr=1e-3, lr_backbone=1e-3, kl_weight=1.0))
    train(cfg)
    logged = losses(tmp_path / "run")
    with open(tmp_path / "run" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    l1 = [float(r["train/l1"]) for r in rows]
    assert l1[0] > 0.5 and l1[-1] < 0.1, l1
    # the pace since the previous row: over the first row's span it is the pace since the start
    window, overall = ([float(r[f"train/samples_per_s{k}"]) for r in rows] for k in ("_window", ""))
    assert window[0] == overall[0] and all(w > 0 for w in window) and len(window) == 20
    assert logged[-1][0] == 200
    policy = load_policy(tmp_path / "run" / "last.safetensors")
    ds = EpisodeDataset(list_episodes(data), policy.config)
    errs = []
    for t in range(16):
        s = ds[(0, t)]
        pred = policy.predict_action_chunk({"qpos": s["qpos"][None], "images": s["images"][None]})[0]
        valid = ~s["is_pad"]
        errs.append(((pred[valid] - s["actions"][valid]).abs() / policy.actions_std).mean().item())
    assert np.mean(errs) < 0.2  # inference (z = 0, eval mode) reproduces the demonstration


def test_resume_continues_exactly(tiny_data, tmp_path):
    full = tmp_path / "full"
    train(tiny_train_config(tiny_data, full))
    part = tmp_path / "part"
    train(tiny_train_config(tiny_data, part, steps=3))  # "killed" after step 3 (last checkpoint written at 3)
    train(tiny_train_config(tiny_data, part, steps=6, resume=True))
    assert losses(part) == losses(full)
    assert [s for s, _ in losses(part)] == [1, 2, 3, 4, 5, 6]
    a, b = load_checkpoint(full / "last.safetensors"), load_checkpoint(part / "last.safetensors")
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k])


def test_the_training_setup_is_checked_on_resume_old_checkpoints_included(tiny_data, tmp_path):
    # Checkpoints record the training setup (batch, schedule, clipping, augmentation) beside the policy
    # config; older ones carried it inside the config. Both resume under the setup they were trained with
    # and refuse another one.
    from fewt_policy import TrainingSetup
    from fewt_policy.train import CheckpointError

    run = tmp_path / "r"
    train(tiny_train_config(tiny_data, run, steps=3))
    ckpt = load_checkpoint(run / "last.safetensors")
    assert TrainingSetup(**ckpt["training_setup"]) == tiny_train_config(tiny_data, run).training_setup()
    with pytest.raises(CheckpointError, match="another training setup"):
        train(tiny_train_config(tiny_data, run, steps=4, resume=True,
                                overrides=dict(TINY, dropout=0.1, grad_clip_norm=1.0)))
    # The old layout: the setup's fields inside the config, none beside it.
    with safe_open(str(run / "last.safetensors"), framework="pt") as f:
        config, state = json.loads(f.metadata()["config"]), json.loads(f.metadata()["state"])
    state["__dict__"] = [kv for kv in state["__dict__"] if kv[0] != "training_setup"]
    legacy = {**config, **TrainingSetup(grad_clip_norm=2.0).to_dict()}
    (tmp_path / "old").mkdir()
    old = rewrite_checkpoint(run / "last.safetensors", tmp_path / "old" / "last.safetensors", config=legacy,
                             state=state)
    assert "training_setup" not in load_checkpoint(old) and load_policy(old).config == load_policy(
        run / "last.safetensors").config
    with pytest.raises(CheckpointError, match="another training setup"):
        train(tiny_train_config(tiny_data, old.parent, steps=4, resume=True))
    legacy_overrides = dict(TINY, dropout=0.1, grad_clip_norm=2.0)
    train(tiny_train_config(tiny_data, old.parent, steps=4, resume=True, overrides=legacy_overrides))
    assert load_checkpoint(old)["step"] == 4


def test_overrides_name_fields_of_the_policy_or_the_training_setup(tiny_data):
    cfg = TrainConfig(data=str(tiny_data), scale="cpu", overrides={"chunk_size": 50, "lr_warmup_steps": 7})
    assert cfg.policy_config().chunk_size == 50 and cfg.training_setup().lr_warmup_steps == 7
    assert cfg.training_setup().lr_schedule == "cosine"  # the rest is the recipe's
    with pytest.raises(ValueError, match=r"unknown config fields \['chunk_sise'\]"):
        TrainConfig(data=str(tiny_data), overrides={"chunk_sise": 50})


def test_checkpoints_say_which_steps_each_process_trained_and_how(tiny_data, tmp_path):
    def steps(segments):
        return [(s["from_step"], s["to_step"], s.get("torch_threads")) for s in segments]

    run, threads = tmp_path / "run", torch.get_num_threads()
    first = train(tiny_train_config(tiny_data, run, steps=3))
    (tmp_path / "old").mkdir()
    shutil.copy(run / "last.safetensors", tmp_path / "at3.safetensors")
    torch.set_num_threads(threads + 1)  # the run goes on with another thread count, as a --jobs change does
    try:
        summary = train(tiny_train_config(tiny_data, run, steps=6, resume=True))
    finally:
        torch.set_num_threads(threads)
    segments = load_checkpoint(run / "last.safetensors")["train_segments"]
    assert steps(segments) == steps(summary["train_segments"]) == [(0, 3, threads), (3, 6, threads + 1)]
    assert steps(first["train_segments"]) == steps(segments[:1])
    assert {s["device"] for s in segments} == {"cpu"} and {s["world"] for s in segments} == {1}
    assert {s["cpu_capability"] for s in segments} == {torch.backends.cpu.get_cpu_capability()}
    assert {s["bf16"] for s in segments} == {False}
    # the segments add up to the run's seconds, in the checkpoint and in the summary
    ckpt_seconds = load_checkpoint(run / "last.safetensors")["train_seconds"]
    assert sum(s["seconds"] for s in segments) == pytest.approx(ckpt_seconds, abs=1e-6)
    assert sum(s["seconds"] for s in summary["train_segments"]) == pytest.approx(summary["train_seconds"], abs=1e-6)
    train(tiny_train_config(tiny_data, run, steps=6, resume=True))  # nothing left to train: no empty segment
    assert steps(load_checkpoint(run / "last.safetensors")["train_segments"]) == steps(segments)

    # a checkpoint written before segments were recorded: its steps are one segment that says no more
    at3 = tmp_path / "at3.safetensors"
    with safe_open(str(at3), framework="pt") as f:
        state = json.loads(f.metadata()["state"])
    state["__dict__"] = [kv for kv in state["__dict__"] if kv[0] != "train_segments"]
    old = rewrite_checkpoint(at3, tmp_path / "old" / "last.safetensors", state=state)
    assert "train_segments" not in load_checkpoint(old)
    train(tiny_train_config(tiny_data, old.parent, steps=5, resume=True))
    before, after = load_checkpoint(old)["train_segments"]
    assert before == {"from_step": 0, "to_step": 3, "seconds": load_checkpoint(at3)["train_seconds"]}
    assert (after["from_step"], after["to_step"], after["torch_threads"]) == (3, 5, threads)


def test_a_run_stopped_early_in_a_longer_schedule_is_that_runs_checkpoint(tiny_data, tmp_path):
    # the quickstart trains as many steps of the recipe's schedule as its budget allows
    cosine = dict(TINY, dropout=0.1, lr_schedule="cosine", lr_warmup_steps=1)
    train(tiny_train_config(tiny_data, tmp_path / "full", keep_every=3, overrides=cosine))
    train(tiny_train_config(tiny_data, tmp_path / "short", steps=3, schedule_steps=6, overrides=cosine))
    train(tiny_train_config(tiny_data, tmp_path / "annealed", steps=3, overrides=cosine))

    def lrs(run):
        with open(run / "metrics.csv") as f:
            return [float(r["train/lr"]) for r in csv.DictReader(f) if r.get("train/lr")]

    lr = TrainConfig(data=str(tiny_data), scale="full", overrides=cosine).policy_config().lr
    assert lrs(tmp_path / "short") == lrs(tmp_path / "full")[:3]
    # the third step (0-based 2) is 1 step past the 1-step warm-up: 1/5 of a 6-step cosine, 1/2 of a 3-step one
    assert lrs(tmp_path / "short")[-1] == pytest.approx(lr * 0.5 * (1 + math.cos(math.pi / 5)))
    assert lrs(tmp_path / "annealed")[-1] == pytest.approx(lr * 0.5 * (1 + math.cos(math.pi / 2)))
    a = load_checkpoint(tmp_path / "full" / "step_000003.safetensors")["model"]
    b = load_checkpoint(tmp_path / "short" / "last.safetensors")["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    with pytest.raises(ValueError, match=r"schedule_steps must be an int >= steps \(6\); got 3"):
        tiny_train_config(tiny_data, tmp_path, schedule_steps=3)


def test_a_run_cut_by_its_time_limit_is_that_runs_checkpoint_and_stays_cut_on_resume(tiny_data, tmp_path):
    # the quickstart's deadline: any positive limit is reached by the first step, so the run stops at step 1
    cut = train(tiny_train_config(tiny_data, tmp_path / "cut", steps=6, max_train_seconds=1e-9))
    assert cut["stopped_by_time"] and cut["step"] == 1
    assert load_checkpoint(tmp_path / "cut" / "last.safetensors")["step"] == 1
    short = train(tiny_train_config(tiny_data, tmp_path / "short", steps=1, schedule_steps=6))
    assert not short["stopped_by_time"]
    a = load_checkpoint(tmp_path / "cut" / "last.safetensors")["model"]
    b = load_checkpoint(tmp_path / "short" / "last.safetensors")["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    # resumed, a run past its limit trains no further; a larger limit lets it go on to its steps
    again = train(tiny_train_config(tiny_data, tmp_path / "cut", steps=6, max_train_seconds=1e-9, resume=True))
    assert again["stopped_by_time"] and again["step"] == 1
    done = train(tiny_train_config(tiny_data, tmp_path / "cut", steps=6, max_train_seconds=1e6, resume=True))
    assert not done["stopped_by_time"] and done["step"] == 6
    for bad in (0, -1.0, "30", True):
        with pytest.raises(ValueError, match=rf"max_train_seconds must be a positive number .*got {bad!r}"):
            tiny_train_config(tiny_data, tmp_path, max_train_seconds=bad)


def test_seeded_runs_repeat_and_checkpoint_round_trip(tiny_data, tmp_path):
    train(tiny_train_config(tiny_data, tmp_path / "a", steps=3))
    train(tiny_train_config(tiny_data, tmp_path / "b", steps=3))
    assert losses(tmp_path / "a") == losses(tmp_path / "b")
    for name in ("last.safetensors", "best.safetensors"):
        ckpt = load_checkpoint(tmp_path / "a" / name)
        assert {"model", "optimizer", "rng", "step", "config", "version", "format"} <= set(ckpt)
        peek = peek_checkpoint(tmp_path / "a" / name)  # the header only: config and plain state, no tensors
        assert peek["step"] == ckpt["step"] and peek["config"] == ckpt["config"]
        assert peek["train_seconds"] == ckpt["train_seconds"] and peek["format"] == ckpt["format"]
        assert not {"model", "optimizer", "rng"} & set(peek)
    policy = load_policy(tmp_path / "a" / "best.safetensors")
    assert policy.actions_std.ne(1).any()  # normalisation stats travel inside
    obs = {"qpos": torch.zeros(1, 14), "images": torch.rand(1, 1, 3, 64, 64)}
    again = load_policy(tmp_path / "a" / "best.safetensors")
    torch.testing.assert_close(policy.predict_action_chunk(obs), again.predict_action_chunk(obs))



def test_fe_ema_alpha_is_logged(tiny_data, tmp_path):
    train(tiny_train_config(tiny_data, tmp_path / "f", preset="fewt", steps=3))
    with open(tmp_path / "f" / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("train/loss")]
    alphas = [float(r["alpha/model.backbone.layer4.feema"]) for r in rows]
    # one value per logged step, a sigmoid gate's (0, 1), and each step's own: alpha depends on the batch
    assert [int(r["step"]) for r in rows] == [1, 2, 3] and all(0.0 < a < 1.0 for a in alphas)
    assert len(set(alphas)) == 3, alphas
    # the act preset has no FE-EMA, so it logs no alpha column
    train(tiny_train_config(tiny_data, tmp_path / "a", steps=1))
    with open(tmp_path / "a" / "metrics.csv") as f:
        assert not [k for k in next(csv.reader(f)) if k.startswith("alpha/")]



@pytest.mark.slow
def test_ddp_on_cpu_with_gloo(tiny_data, tmp_path):
    out = tmp_path / "ddp"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
           "-m", "fewt_policy.cli", "train", "--preset", "act", "--scale", "full", "--data", str(tiny_data),
           "--steps", "3",
           "--out", str(out), "--batch-size", "2", "--device", "cpu", "--save-every", "3",
           "--val-every", "3", "--log-every", "1"]
    for k, v in TINY.items():
        cmd += ["--set", f"{k}={json.dumps(list(v) if isinstance(v, tuple) else v)}"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert [s for s, _ in losses(out)] == [1, 2, 3]
    assert load_checkpoint(out / "last.safetensors")["step"] == 3



def test_bf16_autocast_training_runs(tiny_data, tmp_path):
    train(tiny_train_config(tiny_data, tmp_path / "bf16", steps=2, bf16=True))
    train(tiny_train_config(tiny_data, tmp_path / "fp32", steps=2, bf16=False))
    bf16, fp32 = losses(tmp_path / "bf16"), losses(tmp_path / "fp32")
    assert len(bf16) == 2 and all(np.isfinite(v) for _, v in bf16)
    # the same samples and noise: the first loss agrees with fp32's to bf16's precision, and differs from it,
    # which an autocast that did not run would not
    assert bf16[0][1] == pytest.approx(fp32[0][1], rel=0.05) and bf16[0][1] != fp32[0][1]
    assert json.loads((tmp_path / "bf16" / "config.json").read_text())["train"]["bf16"] is True
    weights = load_checkpoint(tmp_path / "bf16" / "last.safetensors")["model"]
    assert {v.dtype for v in weights.values() if v.is_floating_point()} == {torch.float32}  # fp32 master weights


@pytest.mark.parametrize("amx, avx512_bf16", [(False, False), (True, False), (False, True)])
def test_the_recipe_uses_bf16_only_where_the_cpu_computes_it_natively(tiny_data, tmp_path, monkeypatch, caplog,
                                                                       amx, avx512_bf16):
    # Emulated bf16 (an AVX2-only CPU) made the cpu recipe's step 14x slower than fp32: 12k steps
    # would take 16 h. The recipe's bf16 holds where AMX or AVX-512 bf16 is there, fp32 elsewhere;
    # an explicit bf16=True is kept (with a warning); the run records what it used.
    from fewt_policy import RECIPES
    from fewt_policy.train import native_bf16

    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    native = amx or avx512_bf16
    assert native_bf16("cpu") is native
    assert RECIPES["cpu"].bf16 and not RECIPES["full"].bf16
    for scale, asked, expected, warns in [("cpu", None, native, not native), ("full", None, False, False),
                                          ("cpu", True, True, not native), ("cpu", False, False, False)]:
        out = tmp_path / f"{scale}_{asked}"
        caplog.clear()
        with caplog.at_level("WARNING", logger="fewt_policy.train"):
            train(tiny_train_config(tiny_data, out, steps=1, scale=scale, bf16=asked, device="cpu", val_every=1,
                             save_every=1))
        recorded = json.loads((out / "config.json").read_text())["train"]["bf16"]
        assert recorded is expected, (scale, asked)
        assert any("bf16" in r.getMessage() for r in caplog.records) is warns, (scale, asked, caplog.text)


@pytest.mark.slow
def test_torch_compile_training_matches_eager_and_checkpoints_load(tiny_data, tmp_path):
    # No randomness inside the model (compiled code draws random numbers from its own generator). No
    # validation: in no-grad mode the model compiles a second time, 26 of the test's
    # 98 kernels, which a clean machine builds with g++ one by one (CI's cache is cold).
    exact = dict(TINY, dropout=0.0, use_vae=False)
    run = dict(steps=2, overrides=exact, val_fraction=0.0)
    train(tiny_train_config(tiny_data, tmp_path / "eager", **run))
    train(tiny_train_config(tiny_data, tmp_path / "compiled", compile=True, **run))
    eager, compiled = losses(tmp_path / "eager"), losses(tmp_path / "compiled")
    np.testing.assert_allclose([v for _, v in compiled], [v for _, v in eager], rtol=1e-4)
    assert isinstance(load_policy(tmp_path / "compiled" / "last.safetensors"), torch.nn.Module)


def test_a_fresh_start_in_a_folder_that_holds_a_run_is_refused(tiny_data, tmp_path):
    out = tmp_path / "run"
    cfg = dict(data=str(tiny_data), preset="act", steps=2, out=str(out), save_every=1, val_every=2,
               overrides=dict(TINY), progress=False, tensorboard=False)
    train(TrainConfig(**cfg))
    before = (out / "last.safetensors").read_bytes()
    with pytest.raises(ValueError, match=r"holds a training run \(last\.safetensors at step 2\); pass --resume"):
        train(TrainConfig(**{**cfg, "steps": 3}))  # forgot resume: the run is left alone
    assert (out / "last.safetensors").read_bytes() == before
    assert train(TrainConfig(**{**cfg, "steps": 3, "resume": True}))["step"] == 3
    train(TrainConfig(**{**cfg, "steps": 4, "resume": True, "keep_every": 4}))
    assert (out / "step_000004.safetensors").exists()
    assert train(TrainConfig(**{**cfg, "overwrite": True}))["step"] == 2  # asked for: started again
    assert peek_checkpoint(out / "last.safetensors")["step"] == 2
    assert not (out / "step_000004.safetensors").exists()  # nothing of the old run is left beside the new one
    with open(out / "metrics.csv") as f:
        assert [int(r["step"]) for r in csv.DictReader(f)][-1] == 2
    with pytest.raises(ValueError, match="resume and TrainConfig.overwrite contradict"):
        TrainConfig(**{**cfg, "resume": True, "overwrite": True})
