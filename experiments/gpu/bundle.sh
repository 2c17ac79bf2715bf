#!/usr/bin/env bash
# Get the GPU machine's missing packages there in as few device calls as possible (one carries 64 MiB).
#
# Here, once per session (in the project root):
#   bash experiments/gpu/bundle.sh pack TF_WHEEL WARP_WHEEL
#     .whl/ (mujoco, mujoco-mjx, tfds and the TensorFlow dependencies the GPU image lacks, websockets) and
#     the two big wheels, trimmed and xz-compressed: TensorFlow without its C++ headers (259 -> 131 MB),
#     warp-lang without its CPU compiler (warp-clang.so) and examples (149 -> 80 MB). One tar (259 MB),
#     split into equal parts under the ignored folders .carry1/ .carry2/ ..., each small enough to travel
#     with the checkout and `.gl` in one call (5 parts of 52 MB with a 2.3 MB checkout)
# There, one call per part, carrying .carryI (files outside the checkout survive while the machine is warm):
#   bash experiments/gpu/bundle.sh stash I        (copies the part into /tmp/stage)
# and, in the call after the last part:
#   bash experiments/gpu/bundle.sh install        (joins the parts, installs everything into /tmp/site)
# then `export PYTHONPATH=$PWD:/tmp/site`.
set -eu
stage=/tmp/stage site=/tmp/site
case ${1:-} in
  pack)
    tf=$2 warp=$3
    top=$(git rev-parse --show-toplevel); cd "$top"
    tmp=$(mktemp -d)
    mkdir "$tmp/tf" "$tmp/warp" "$tmp/bundle"
    unzip -q "$tf" -d "$tmp/tf" && rm -rf "$tmp/tf/tensorflow/include"
    unzip -q "$warp" -d "$tmp/warp" && rm -rf "$tmp/warp/warp/bin/warp-clang.so" "$tmp/warp/warp/examples"
    tar cf - -C "$tmp/tf" . | xz -9 -T0 > "$tmp/bundle/tf.tar.xz"
    tar cf - -C "$tmp/warp" . | xz -9 -T0 > "$tmp/bundle/warp.tar.xz"
    cp -r .whl "$tmp/bundle/whl"
    tar cf "$tmp/bundle.tar" -C "$tmp/bundle" .
    bash experiments/gpu/carry_parts.sh "$tmp/bundle.tar" .carry .gl  # each part travels beside `.gl`
    rm -rf "$tmp" ;;
  stash)
    mkdir -p "$stage" && cp ".carry$2"/part_* "$stage/" && ls -l "$stage" ;;
  install)
    mkdir -p "$site" /tmp/bundle
    cat "$stage"/part_* | tar xf - -C /tmp/bundle
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$site" \
      /tmp/bundle/whl/*.whl
    tar xJf /tmp/bundle/tf.tar.xz -C "$site"
    tar xJf /tmp/bundle/warp.tar.xz -C "$site"
    rm -rf /tmp/bundle "$stage"
    PYTHONPATH=$site python3 -c "import tensorflow as tf, tensorflow_datasets, mujoco, warp; print('tf', tf.__version__, 'mujoco', mujoco.__version__, 'warp', warp.__version__)" ;;
  *) echo "usage: $0 pack TF_WHEEL WARP_WHEEL | stash I | install" >&2; exit 2 ;;
esac
