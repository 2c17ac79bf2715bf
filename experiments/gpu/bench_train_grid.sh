#!/usr/bin/env bash
# Train-step throughput grid on one GPU (issue: training and inference throughput). Usage: OUT=dir bash $0 [set]
set -u
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} XLA_PYTHON_CLIENT_MEM_FRACTION=0.95
set_name=${1:-seer}
run() { # name preset batch [args...]
  local name=$1; shift
  timeout 450 python -m seer_jax.cli bench train --preset "$@" --out "$OUT/$name.json" 2>"$OUT/$name.err" \
    || { echo "$name failed"; tail -5 "$OUT/$name.err"
         python -c "import json,sys; json.dump({'name': sys.argv[1], 'failed': True, 'error': open(sys.argv[2]).read()[-2000:]}, open(sys.argv[3], 'w'))" "$name" "$OUT/$name.err" "$OUT/$name.json"; }
}
case $set_name in
  seer)
    run seer_b16_ref seer --batch-size 16
    run seer_b64_ref seer --batch-size 64
    run seer_b64_noattndrop seer --batch-size 64 model.attn_dropout=0
    run seer_b64_cudnn seer --batch-size 64 --attention cudnn model.attn_dropout=0
    run seer_b64_frozen seer --batch-size 64 --attention cudnn --frozen-features model.attn_dropout=0 ;;
  goals)  # the goals' configs, most important first: cuDNN (and FP8 MAE) against the XLA baseline, all dropout-free; seer_large B=64 with remat
    run seer_b64_cudnn seer --batch-size 64 --attention cudnn model.attn_dropout=0
    run seer_b64_cudnn_fp8 seer --batch-size 64 --attention cudnn model.attn_dropout=0 model.vision_fp8=true
    run seer_b64_noattndrop seer --batch-size 64 model.attn_dropout=0
    run large_b64_cudnn_remat seer_large --batch-size 64 --attention cudnn model.attn_dropout=0 model.remat=true
    run seer_b64_frozen_cudnn seer --batch-size 64 --attention cudnn --frozen-features model.attn_dropout=0
    run seer_b64_ref seer --batch-size 64 ;;  # the reference's settings, on the same card
  clips)  # issue 25 item 1: each frame encoded once per clip of G windows, against the window batch, on one card
    run seer_b64_cudnn seer --batch-size 64 --attention cudnn model.attn_dropout=0
    run seer_b64_cudnn_g8 seer --batch-size 64 --attention cudnn model.attn_dropout=0 data.windows_per_clip=8
    run seer_b64_cudnn_g4 seer --batch-size 64 --attention cudnn model.attn_dropout=0 data.windows_per_clip=4
    run small_b1024 small --batch-size 1024
    run small_b1024_g8 small --batch-size 1024 data.windows_per_clip=8 ;;
  large)
    run large_b16_cudnn seer_large --batch-size 16 --attention cudnn model.attn_dropout=0
    run large_b64_cudnn seer_large --batch-size 64 --attention cudnn model.attn_dropout=0 ;;
esac
