#!/usr/bin/env bash
# Seer learns the MJX playtable, end to end, with the paper's ablations in miniature (issue: end to end).
#
#   OUT=dir [sizes...] bash experiments/gpu/playtable_e2e.sh [run ...]
#
# 1. data: expert demonstrations on variants A-C and language-free play (`seer-jax data build-sim`)
# 2. `pretrain`: preset `small_pretrain` on the play data (goal image and state, [INV] sees observations)
# 3. fine-tunes of preset `small` on the demonstrations, each evaluated on chained 5-task evaluation on the
#    unseen variant D (`seer-jax eval sim`):
#      full          full Seer, from scratch
#      bc            (a) no foresight objective (train.loss_image=false)
#      noinvfrs      (b) foresight objective, [INV] does not attend [FRS] (model.inv_sees_frs=false)
#      full_pt       full Seer from the play pretraining ([INV]/[FRS] reset, timestep embedding 8 -> 6)
#      full_10       full Seer, 10 % of the demonstrations (of each variant), from scratch
#      full_pt_10    full Seer, 10 % of the demonstrations, pretrained
#    Runs given as arguments replace this list. `pretrain` runs first when a *_pt run needs it.
# Out: $OUT/e2e_summary.json, and $OUT/e2e_results.tar.gz (build_sim.json, each run's config.json and
# metrics.jsonl, eval_<run>.json with its chains plot and a GIF), both rewritten after every evaluation so
# that a cut-short call keeps what finished. Finished stages are kept under $WORK and skipped: a later call
# on the same machine goes on where an earlier one stopped, and its summary holds every run so far.
# The vision encoder is the preset's small MAE-shaped ViT trained with everything else (no pretrained MAE
# weights can be fetched).
# Sizes (environment): EPISODES per task and variant, PLAY_EPISODES, IMAGE_SIZE, STEPS, PRETRAIN_STEPS,
# BATCH, CHAINS, NUM_ENVS, TASKS (comma-separated or all), SEED (data, chains; and training unless
# TRAIN_SEED), TRAIN_SEED, JOBS (runs at a time).
# On the GPU machine: TensorFlow (RLDS), mujoco and warp-lang travel in the bundle, and the CLIP BPE file
# ($SEER_JAX_CLIP_VOCAB) beside them; see experiments/gpu/README.md.
set -u
: "${OUT:?set OUT}"
WORK=${WORK:-/tmp/playtable_e2e}
export EPISODES=${EPISODES:-20} PLAY_EPISODES=${PLAY_EPISODES:-96} IMAGE_SIZE=${IMAGE_SIZE:-64}
export STEPS=${STEPS:-3000} PRETRAIN_STEPS=${PRETRAIN_STEPS:-3000} BATCH=${BATCH:-64}
export CHAINS=${CHAINS:-1000} NUM_ENVS=${NUM_ENVS:-256} TASKS=${TASKS:-all} SEED=${SEED:-0} JOBS=${JOBS:-1}
export TRAIN_SEED=${TRAIN_SEED:-$SEED}
RUNS=("$@"); [ ${#RUNS[@]} -gt 0 ] || RUNS=(full bc noinvfrs full_pt full_10 full_pt_10)
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
cli() { python -m seer_jax.cli "$@"; }
mkdir -p "$OUT" "$WORK"
task_args=(); [ "$TASKS" = all ] || task_args=(--tasks "$TASKS")

# What training and evaluation need, checked before the data build (7 minutes at the GPU sizes) starts.
python -c "import tensorflow_datasets, mujoco.mjx; from seer_jax.model.tokenizer import find_vocab; find_vocab()" \
  || { echo "missing: tensorflow-datasets, mujoco-mjx, or the CLIP BPE file (\$SEER_JAX_CLIP_VOCAB)"; exit 1; }

if [ ! -f "$WORK/data/build_sim.json" ]; then
  cli data build-sim --variants A,B,C --episodes-per-task "$EPISODES" --play-episodes "$PLAY_EPISODES" \
    --image-size "$IMAGE_SIZE" --num-envs "$NUM_ENVS" --seed "$SEED" "${task_args[@]}" --out "$WORK/data" \
    --overwrite || exit 1
fi
field() { python -c "import json,sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])" "$WORK/data/build_sim.json" "$1"; }
DEMOS=$(field demos_dir) PLAY=$(field play_dir)
# 10 % of the demonstrations from each variant: the episodes are written variant by variant (A, B, C), so
# the first tenth of each third of the split (boundaries off by the rare failed demonstration).
tenth() { python -c "import json,sys; n=json.load(open(sys.argv[1]))['demos']['succeeded']; t=n//3; k=max(1,round(t/10))
print('+'.join(f'train[{i*t}:{i*t+k}]' for i in range(3)))" "$WORK/data/build_sim.json"; }
common=(model.image_size="$IMAGE_SIZE" train.batch_size="$BATCH" train.seed="$TRAIN_SEED"
        train.checkpoint_every=100000)

train_run() { # name config data steps split [overrides...]
  local name=$1 config=$2 data=$3 steps=$4 split=$5; shift 5
  [ -f "$WORK/$name/.done" ] && return 0
  rm -rf "$WORK/$name"
  cli train --config "$config" --out "$WORK/$name" --train-split "$split" --no-progress --no-tensorboard \
    data.datasets="$data" train.total_steps="$steps" train.warmup_steps=$((steps / 20 + 1)) "${common[@]}" "$@" \
    || return 1
  touch "$WORK/$name/.done"
}

summary() {
  # $OUT takes at most 8 files: the summary, and one archive of the rest.
  (cd "$WORK" && tar czf "$OUT/e2e_results.tar.gz" data/build_sim.json eval_*.json eval_*/*.png eval_*/*.gif \
    */metrics.jsonl */config.json ./*.log 2>/dev/null)
  python - "$WORK" "$OUT" <<'EOF'
import json, os, pathlib, sys
from seer_jax.provenance import environment
work, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
rows = {}
for f in sorted(work.glob("eval_*.json")):
    m = json.loads(f.read_text())
    rows[f.stem[5:]] = {k: m.get(k) for k in ("avg_len", "avg_len_ci95", "success_at_length", "num_chains",
                                              "variant", "seed", "max_steps", "tasks", "image_size",
                                              "render_backend", "wall_s", "per_task", "completed")}
sizes = {k: os.environ.get(k) for k in ("EPISODES", "PLAY_EPISODES", "IMAGE_SIZE", "STEPS", "PRETRAIN_STEPS",
                                        "BATCH", "CHAINS", "NUM_ENVS", "TASKS", "SEED", "TRAIN_SEED", "JOBS")}
(out / "e2e_summary.json").write_text(json.dumps({**environment(), "sizes": sizes, "runs": rows}, indent=1))
print(json.dumps({k: (v['avg_len'], v['avg_len_ci95']) for k, v in rows.items()}))
EOF
}

run_one() { # run: train it, evaluate it on D, rewrite the summary
  local run=$1; set --
  case $run in
    full) set -- small "" ;;
    bc) set -- small "" train.loss_image=false ;;
    noinvfrs) set -- small "" model.inv_sees_frs=false ;;
    full_10) set -- small 10 ;;
    full_pt) set -- small pt ;;
    full_pt_10) set -- small pt10 ;;
    *) echo "unknown run $run"; return 2 ;;
  esac
  local config=$1 mode=$2; shift 2
  local split="train" init=()
  case $mode in 10|pt10) split=$(tenth) ;; esac
  case $mode in
    pt|pt10) init=(train.init_from="$WORK/pretrain/checkpoints" train.reset_action_token=true
                   train.reset_obs_token=true) ;;
  esac
  train_run "$run" "$config" "$DEMOS" "$STEPS" "$split" "${init[@]}" "$@" || { echo "$run: training failed"; return 1; }
  if [ ! -f "$WORK/eval_$run.json" ]; then
    cli eval sim --checkpoint "$WORK/$run/checkpoints" --variant D --chains "$CHAINS" --num-envs "$NUM_ENVS" \
      --image-size "$IMAGE_SIZE" --seed "$SEED" "${task_args[@]}" --json "$WORK/eval_$run.json" \
      --out "$WORK/eval_$run" --gifs 1 || { echo "$run: eval failed"; return 1; }
  fi
  { flock 9; summary; } 9>"$WORK/.summary.lock"
}

# JOBS runs at a time (one GPU holds several of these small models; each log goes to $WORK/<run>.log).
# The runs from the play pretraining start once it has finished.
launch() { # run
  while [ "$(jobs -rp | wc -l)" -ge "$JOBS" ]; do wait -n; done
  { run_one "$1" >"$WORK/$1.log" 2>&1; echo "$1: exit $? ($(date +%T))"; tail -3 "$WORK/$1.log"; } &
}
pt_runs=() other_runs=()
for run in "${RUNS[@]}"; do case $run in *_pt*) pt_runs+=("$run") ;; *) other_runs+=("$run") ;; esac; done
if [ ${#pt_runs[@]} -gt 0 ]; then
  { train_run pretrain small_pretrain "$PLAY" "$PRETRAIN_STEPS" train >"$WORK/pretrain.log" 2>&1
    echo "pretrain: exit $? ($(date +%T))"; tail -3 "$WORK/pretrain.log"; } &
  pretrain_pid=$!
fi
for run in "${other_runs[@]}"; do launch "$run"; done
if [ ${#pt_runs[@]} -gt 0 ]; then
  wait "$pretrain_pid"
  [ -f "$WORK/pretrain/.done" ] || { echo "pretraining failed: no fine-tunes from it"; pt_runs=(); }
fi
for run in "${pt_runs[@]}"; do launch "$run"; done
wait
summary
