#!/bin/bash
# Table 1 and Figures 5-6 (tools/diversity_table.py) of runs made by an older commit, whose configs and checkpoints
# today's package no longer reads: runs the script with that commit's package, in a temporary git worktree, and this
# checkout's compare/diversity.py (eav.csv, bootstrap intervals) copied into it. The worktree is removed at the end.
# The interpreter: $PYTHON, default python.
#
#   tools/table1_at.sh 1389ffd runs/b26_cim_c3 runs/b26_base_cim_c3 --methods daim,merl_shaped,im_shaped,mrl_shaped \
#       --problems cim_c3 --seeds 10-14 --budget 3M --out runs/b26_div_cim_c3
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: tools/table1_at.sh COMMIT DIR... --methods M,... --problems P,... --seeds S --out OUT" >&2
  exit 2
fi
commit=$1; shift
here=$(cd "$(dirname "$0")/.." && pwd)
git -C "$here" rev-parse --verify --quiet "$commit^{commit}" >/dev/null || { echo "error: COMMIT: no commit $commit in $here" >&2; exit 2; }
tree=$(mktemp -d)/daim-torchrl-$commit
git -C "$here" worktree add --quiet --detach "$tree" "$commit"
trap 'git -C "$here" worktree remove --force "$tree"; rmdir "$(dirname "$tree")"' EXIT
cp "$here/daim_torchrl/compare/diversity.py" "$tree/daim_torchrl/compare/diversity.py"
PYTHONPATH="$tree" "${PYTHON:-python}" "$here/tools/diversity_table.py" "$@"
