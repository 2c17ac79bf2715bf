#!/usr/bin/env bash
# Split FILE into parts that each travel to the GPU machine in one device call (64 MiB carried in all: the
# checkout's tracked files, the EXTRA paths carried beside the part, and the part, with 1 MiB to spare), as
# PREFIX1/part_aa, PREFIX2/part_ab, ... in the project root, each folder ignored by git. FILE is moved, not copied.
#   bash experiments/gpu/carry_parts.sh FILE PREFIX [EXTRA ...]
set -eu
file=$1 prefix=$2; shift 2
cd "$(git rev-parse --show-toplevel)"
rm -rf "$prefix"[0-9]*
size=$(stat -c %s "$file")
tree=$(git ls-files -z | xargs -0 du -cb | tail -1 | cut -f1)
extra=$( [ $# -gt 0 ] && du -cb "$@" | tail -1 | cut -f1 || echo 0)
part=$(( 64 * 1048576 - tree - extra - 1048576 ))
dir=$(mktemp -d)
(cd "$dir" && split -n $(( (size + part - 1) / part )) "$file" part_) && rm "$file"
exclude=$(git rev-parse --git-path info/exclude)  # also inside a worktree, whose .git is a file
mkdir -p "$(dirname "$exclude")" && touch "$exclude"
i=0
for p in "$dir"/part_*; do
  i=$((i + 1)); mkdir -p "$prefix$i"; mv "$p" "$prefix$i/"
  grep -qx "/$prefix$i/" "$exclude" || echo "/$prefix$i/" >> "$exclude"
done
rmdir "$dir"
echo "$i parts of $size bytes in all: $(ls -d "$prefix"[0-9]* | tr '\n' ' ')"
