#!/usr/bin/env bash
# Playtable training runs on the GPU machine from decoded sets made here (no TensorFlow or MuJoCo there), in as
# few device calls as the 64 MiB a call carries allow. Run from the project root.
#
# Here (TensorFlow, after `seer-jax data build-sim`):
#   bash experiments/gpu/playtable_resident.sh prepare BUILDER_DIR [BUILDER_DIR ...]
#     decodes 'train[:95%]' and 'train[95%:]' of the builders together (`resident_throughput.py
#     --save-decoded`, preset small at 64 px), adds CLIP's BPE file, compresses the lot with xz (fewer parts
#     than the arrays deflated) and splits it into parts under the ignored folders .set1/ .set2/ ...,
#     each small enough to travel with the checkout in one call.
#     IMAGE_SIZE=96 decodes at another size (default 64); give `launch` the same. XZ_LEVEL (default 6): xz's
#     preset (1: faster, more parts).
# There, one call per part, back to back (files outside the checkout survive only while the machine is warm):
#   bash experiments/gpu/playtable_resident.sh stash I
# then
#   SEER_JAX_COMMIT=<sha> bash experiments/gpu/playtable_resident.sh launch NAME "SEEDS" [section.field=value ...]
#     joins the parts and starts one `resident_train.py` run per seed, all at once in the background
#     (setsid), each packing its checkpoint for the trip back (XLA_PYTHON_CLIENT_MEM_FRACTION=0.9/SLOTS each;
#     SLOTS: the runs sharing the card, default the seeds; set it when two launches share one card).
#     WEIGHTS=1,1,0 re-weights the decoded mixture (`resident_train.py --weights`; 0 leaves a data set out).
#   bash experiments/gpu/playtable_resident.sh poll SECONDS     (waits on the runs; keep one in flight)
#   bash experiments/gpu/playtable_resident.sh fetch NAME       (pieces, metrics and logs into $OUT)
# Here again, with the fetched files:
#   bash experiments/gpu/playtable_resident.sh evaluate FILES_DIR NAME RUNS_DIR [CHAINS]
#     rebuilds each seed's checkpoint under RUNS_DIR/NAME_sSEED and runs `eval sim` on D and A (8 tasks, 180 steps
#     a subtask, CHAINS chains each, default 32), writing RUNS_DIR/NAME_sSEED.eval.json.
set -eu
stage=/tmp/rstage${SET_TAG:-} set=/tmp/rset${SET_TAG:-} runs=/tmp/rruns  # SET_TAG=96 keeps a second set beside the first
tasks=open_drawer,close_drawer,move_slider_left,move_slider_right,turn_on_lightbulb,turn_off_lightbulb,turn_on_led,turn_off_led
case ${1:-} in
  prepare)
    shift
    [ $# -ge 1 ] || { echo "prepare needs at least one builder directory" >&2; exit 2; }
    top=$(git rev-parse --show-toplevel); cd "$top"
    tmp=$(mktemp -d)
    datasets=$(IFS=,; echo "$*")
    for pair in 'train[:95%] train' 'train[95%:] val'; do
      set -- $pair
      python experiments/gpu/resident_throughput.py --data "${datasets%%,*}" --split "$1" --modes none \
        --image-size "${IMAGE_SIZE:-64}" \
        --save-decoded "$tmp/$2.npz" --save-uncompressed "data.datasets=$datasets"
    done
    cp "$(python -c "from seer_jax.model.tokenizer import find_vocab; print(find_vocab())")" "$tmp/"
    tar cf - -C "$tmp" train.npz val.npz bpe_simple_vocab_16e6.txt.gz | xz -T0 "-${XZ_LEVEL:-6}" > "$tmp/set.tar.xz"
    bash experiments/gpu/carry_parts.sh "$tmp/set.tar.xz" .set
    rm -rf "$tmp" ;;
  stash)
    mkdir -p "$stage" && cp ".set$2"/part_* "$stage/" && ls -l "$stage" ;;
  launch)
    name=$2 seeds=$3; shift 3
    mkdir -p "$set" "$runs"
    # `prepare` writes an xz stream; a plain tar (sets of deflated arrays, as it wrote before) unpacks too.
    unpack=cat
    if [ "$(head -c 5 "$(ls "$stage"/part_* | head -1)" | od -An -tx1 | tr -d ' ')" = fd377a585a ]; then
      unpack="xz -dc -T0"
      command -v xz > /dev/null ||
        unpack="python3 -c 'import lzma, shutil, sys; shutil.copyfileobj(lzma.open(sys.stdin.buffer), sys.stdout.buffer)'"
    fi
    [ -f "$set/train.npz" ] || { cat "$stage"/part_* | eval "$unpack" | tar xf - -C "$set"; }
    n=${SLOTS:-$(echo $seeds | wc -w)}
    for s in $seeds; do
      d="$runs/${name}_s$s"
      SEER_JAX_CLIP_VOCAB=$set/bpe_simple_vocab_16e6.txt.gz PYTHONPATH=$PWD \
        XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(0.9 / $n)") setsid nohup python3 \
        experiments/gpu/resident_train.py --train "$set/train.npz" --val "$set/val.npz" --out "$d" \
        --pack "$runs/${name}_s${s}_ckpt" --image-size "${IMAGE_SIZE:-64}" ${WEIGHTS:+--weights "$WEIGHTS"} "train.seed=$s" "$@" > "$d.log" 2>&1 &
      echo $! > "$d.pid"
      echo "started $d (pid $(cat "$d.pid"))"
    done
    # A call that ends before a run has left the call's process group (setsid) takes the run with it.
    for s in $seeds; do
      pid=$(cat "$runs/${name}_s$s.pid") t=0
      until [ "$(ps -o sid= -p "$pid" | tr -d ' ')" = "$pid" ] || [ $t -ge 100 ]; do sleep 0.1; t=$((t + 1)); done
    done ;;
  poll)
    end=$(( $(date +%s) + $2 )) alive=0
    while [ "$(date +%s)" -lt "$end" ]; do
      alive=0
      for p in "$runs"/*.pid; do [ -e "$p" ] && kill -0 "$(cat "$p")" 2>/dev/null && alive=$((alive + 1)); done
      [ "$alive" -eq 0 ] && break
      sleep 5
    done
    for d in "$runs"/*.log; do [ -e "$d" ] || continue; echo "== $d: $(tail -c 300 "$d" | tr '\r' '\n' | tail -1)"; done
    echo "runs still going: $alive" ;;
  fetch)
    name=$2
    cp "$runs/${name}"_s*_ckpt.tar.* "$OUT/"
    tar czf "$OUT/logs_$name.tgz" -C "$runs" $(cd "$runs" && ls -d ${name}_s*.log ${name}_s*/metrics.jsonl \
      ${name}_s*/resident_train.json 2>/dev/null)
    ls -l "$OUT" ;;
  evaluate)
    files=$2 name=$3 dir=$4 chains=${5:-32}
    mkdir -p "$dir"
    tar xzf "$files/logs_$name.tgz" -C "$dir"
    for first in "$files/${name}"_s*_ckpt.tar.00; do
      run=$(basename "${first%_ckpt.tar.00}")
      mkdir -p "$dir/$run"
      cat "$files/${run}"_ckpt.tar.* | tar xf - -C "$dir/$run"
      step=$(ls "$dir/$run/checkpoints" | sort -n | tail -1)
      seer-jax eval sim --checkpoint "$dir/$run/checkpoints/$step" --variants D,A --chains "$chains" \
        --num-envs "$chains" --max-steps 180 --tasks "$tasks" --json "$dir/$run.eval.json" --out "$dir/$run/eval"
    done ;;
  *) echo "usage: $0 prepare BUILDER_DIR... | stash I | launch NAME SEEDS [overrides] | poll SECONDS | fetch NAME" \
          "| evaluate FILES_DIR NAME RUNS_DIR [CHAINS]" >&2; exit 2 ;;
esac
