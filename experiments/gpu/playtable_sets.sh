#!/usr/bin/env bash
# The playtable training sets of `experiments/results/playtable.md`, rebuilt here from their `data build-sim`
# commands (8 articulated tasks, 64 px) and prepared for the GPU in the order the rows were trained on.
#
#   bash experiments/gpu/playtable_sets.sh build SET DIR     # the builders of SET under DIR (two queues at once:
#                                                            # demos, chained play), each skipped once built
#   bash experiments/gpu/playtable_sets.sh prepare SET DIR   # playtable_resident.sh prepare of them, in order
#   bash experiments/gpu/playtable_sets.sh order SET DIR     # the builder directories, in that order
#
# SET: 147 (A-C demos 12 per task, R0-R143 demos 2 per task, chained play on A-C and R0-R71: the rows bl, ...),
# 547 (147 plus demos on R144-R543, 1 per task: n547, n547L, n547XL) or far (547 plus demos on 192 unseen layouts
# whose switch stands at y >= 0.048 m, 1 per task). Run from the project root; logs go to DIR/logs.
set -eu
tasks=open_drawer,close_drawer,move_slider_left,move_slider_right,turn_on_lightbulb,turn_off_lightbulb,turn_on_led,turn_off_led
cmd=${1:-} set=${2:-} dir=${3:-}
case $set in 147|547|far) ;; *) echo "SET must be 147, 547 or far" >&2; exit 2 ;; esac
[ -n "$dir" ] || { echo "usage: $0 build|prepare|order SET DIR" >&2; exit 2; }

far_variants() {  # the first 192 layouts from R2000 up whose switch stands at y >= 0.048 m
  python -c "from seer_jax.envs import scene
print(','.join([f'R{s}' for s in range(2000, 4000) if scene.random_variant(s).switch_xy[1] >= 0.048][:192]))"
}

# name|builder (under DIR/name)|build-sim arguments; the order is the prepare order
demos="abc|playtable_demos|--variants A,B,C --episodes-per-task 12 --num-envs 32 --seed 0
r0|playtable_demos|--variants R0-R11 --episodes-per-task 2 --num-envs 16 --seed 11
r12|playtable_demos|--variants R12-R23 --episodes-per-task 2 --num-envs 16 --seed 12
r24|playtable_demos|--variants R24-R35 --episodes-per-task 2 --num-envs 16 --seed 13
r36|playtable_demos|--variants R36-R47 --episodes-per-task 2 --num-envs 16 --seed 14"
chained="abcc|playtable_chained|--variants A,B,C --mode chained --chain-episodes 32 --chain-length 5 --seed 3
r0c|playtable_chained|--variants R0-R23 --mode chained --chain-episodes 8 --chain-length 5 --num-envs 8 --seed 21"
late_demos="r48|playtable_demos|--variants R48-R143 --episodes-per-task 2 --num-envs 16 --seed 48"
late_chained="r24c|playtable_chained|--variants R24-R71 --mode chained --chain-episodes 8 --chain-length 5 --num-envs 8 --seed 22"
extra=""
[ "$set" = 147 ] || extra="r144|playtable_demos|--variants R144-R543 --episodes-per-task 1 --num-envs 16 --seed 144"
[ "$set" = far ] && extra="$extra
far|playtable_demos|--variants @far --episodes-per-task 1 --num-envs 16 --seed 146"
ordered="$demos
$chained
$late_demos
$late_chained${extra:+
$extra}"

order() {
  while IFS='|' read -r name builder _; do echo "$dir/$name/$builder"; done <<< "$ordered"
}

run_queue() {  # one builder after another; a builder whose dataset_info.json exists is skipped
  while IFS='|' read -r name builder args; do
    [ -n "$name" ] || continue
    [ -e "$dir/$name/$builder/1.0.0/dataset_info.json" ] && { echo "$name: built"; continue; }
    case $args in *@far*) args=${args/@far/$(far_variants)} ;; esac
    echo "$name: building ($(date -u +%H:%M:%S))"
    nice seer-jax data build-sim --image-size 64 --tasks "$tasks" $args --out "$dir/$name" --overwrite \
      > "$dir/logs/$name.log" 2>&1 || { echo "$name failed: see $dir/logs/$name.log" >&2; return 1; }
    echo "$name: done ($(date -u +%H:%M:%S))"
  done <<< "$1"
}

case $cmd in
  build)
    mkdir -p "$dir/logs"
    run_queue "$demos
$late_demos
$extra" & a=$!
    run_queue "$chained
$late_chained" & b=$!
    wait $a && wait $b ;;
  order) order ;;
  prepare)
    # shellcheck disable=SC2046
    bash experiments/gpu/playtable_resident.sh prepare $(order) ;;
  *) echo "usage: $0 build|prepare|order SET DIR" >&2; exit 2 ;;
esac
