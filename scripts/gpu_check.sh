#!/usr/bin/env bash
# Full-resolution slice of the pipeline on one GPU (H100), in under 8 minutes; numbers go to
# ${OUT:-gpu_check}/results.txt. Run from the repository root after `make .venv/.installed`:
#   bash scripts/gpu_check.sh
set -euo pipefail
export MUJOCO_GL=egl
OUT=${OUT:-gpu_check}
BIN=.venv/bin
mkdir -p "$OUT"
RES="$OUT/results.txt"
: > "$RES"
log() { echo "$*" | tee -a "$RES"; }
t0=$(date +%s)

log "# gpu_check $(date -u +%FT%TZ)"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a "$RES" || true

# 1. record a few episodes at 480x640
$BIN/fewt record --task transfer_cube --episodes 4 --out "$OUT/data" --size 480x640 --workers 8 | tail -1 | tee -a "$RES"

# 2. some hundreds of training steps per preset at full scale (bf16), then a short evaluation
for p in act fe_ema_act ts_dwt_act fewt; do
  s=$(date +%s)
  $BIN/fewt train --preset $p --data "$OUT/data" --steps 300 --out "$OUT/$p" --bf16 --device cuda \
      --val-every 150 --save-every 300 --log-every 50 > "$OUT/train_$p.log" 2>&1
  log "train $p: 300 steps in $(( $(date +%s) - s )) s; $(tail -1 "$OUT/$p/metrics.csv")"
  $BIN/fewt eval --ckpt "$OUT/$p/best.safetensors" --task transfer_cube --episodes 4 --workers 4 | head -3 | tee -a "$RES"
done

# 3. GPU step and inference timings per preset (batch 8, 480x640, bf16 autocast)
$BIN/python - <<'PY' | tee -a "$RES"
import time, torch
from fewt_policy import make_policy
dev = "cuda"
for preset in ("act", "ema_act", "fe_ema_act", "ts_dwt_act", "fewt"):
    pol = make_policy(preset).to(dev)
    c = pol.config
    b = {"qpos": torch.randn(8, 14, device=dev), "images": torch.rand(8, 1, 3, 480, 640, device=dev),
         "actions": torch.randn(8, 100, 14, device=dev), "is_pad": torch.zeros(8, 100, dtype=torch.bool, device=dev)}
    opt = torch.optim.AdamW(pol.parameters(), lr=1e-5)
    def step():
        with torch.autocast("cuda", dtype=torch.bfloat16):
            loss, _ = pol(b)
        opt.zero_grad(); loss.backward(); opt.step()
    for _ in range(5): step()
    torch.cuda.synchronize(); t = time.perf_counter()
    for _ in range(20): step()
    torch.cuda.synchronize(); ms = (time.perf_counter() - t) / 20 * 1e3
    pol.eval(); o = {"qpos": b["qpos"][:1], "images": b["images"][:1]}
    for _ in range(5): pol.predict_action_chunk(o)
    torch.cuda.synchronize(); t = time.perf_counter()
    for _ in range(20): pol.predict_action_chunk(o)
    torch.cuda.synchronize(); inf = (time.perf_counter() - t) / 20 * 1e3
    print(f"{preset}: train step {ms:.1f} ms ({8 / ms * 1e3:.0f} samples/s), chunk inference {inf:.1f} ms")
PY

# 4. the block and policy benchmarks (CPU side of the machine)
$BIN/python benchmarks/bench_blocks.py --sizes 480x640 --repeats 3 | tee -a "$RES"
log "total $(( $(date +%s) - t0 )) s"
