#!/usr/bin/env bash
# The bench's formation section on the envs of an earlier commit, with today's bench
# code (same interleaved timing), for the "before" column of docs/benchmarks.md:
#
#   benchmarks/bench_before.sh d2ec928 runs/bench-before-formation
#   python benchmarks/write_doc.py runs/bench-full --before-run runs/bench-before-formation \
#       --before-label "..." > docs/benchmarks.md
#
# It unpacks envs/ and agents/ of COMMIT into a temporary folder and puts a package
# `mjrescue` in front of the installed one whose envs/ and agents/ are those, and whose
# models/ and train/ are this checkout's (the scene code did not change; the bench and
# its helpers are today's). Nothing in the checkout changes.
set -euo pipefail
commit=${1:?usage: bench_before.sh COMMIT OUT}
out=${2:?usage: bench_before.sh COMMIT OUT}
root=$(cd "$(dirname "$0")/.." && pwd)
py=${PYTHON:-$root/.venv/bin/python}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$tmp/src" "$tmp/pkg/mjrescue"
git -C "$root" archive "$commit" envs agents mjrescue_pkg | tar -x -C "$tmp/src"
cp "$tmp/src/mjrescue_pkg/"*.py "$tmp/pkg/mjrescue/"
ln -s "$tmp/src/envs" "$tmp/pkg/mjrescue/envs"
ln -s "$tmp/src/agents" "$tmp/pkg/mjrescue/agents"
ln -s "$root/models" "$tmp/pkg/mjrescue/models"
ln -s "$root/train" "$tmp/pkg/mjrescue/train"
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$tmp"
PYTHONPATH="$tmp/pkg" "$py" -c "import mjrescue.envs.formation.env as f; print('envs from', f.__file__)"
PYTHONPATH="$tmp/pkg" "$py" -m mjrescue.train.bench --sections formation --out "$out"
echo "$commit" > "$out/envs_commit.txt"
