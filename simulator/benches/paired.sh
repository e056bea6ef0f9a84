#!/usr/bin/env bash
# Paired speed comparison of two grainflow-sim binaries on one scene, for a
# VM whose single timings vary by tens of percent: each round runs A then B
# back to back on one thread and takes the ratio of their grain-steps per
# second; prints the median ratio B/A over the rounds.
#   simulator/benches/paired.sh A B [SCENE] [STEPS] [ROUNDS]
# (default scene: simulator/benches/scenes/sheared_8000_3d.toml, 800 steps,
# 6 rounds). Build A from an older commit with
#   git worktree add /tmp/old REV && cargo build --release -p grainflow-sim \
#       --manifest-path /tmp/old/Cargo.toml --target-dir /tmp/old-target
set -euo pipefail
a=$1; b=$2
scene=${3:-$(dirname "$0")/scenes/sheared_8000_3d.toml}
steps=${4:-800}; rounds=${5:-6}
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
rate() { "$1" run "$scene" --threads 1 --quiet --steps "$steps" --summary "$tmp/s.json" >/dev/null 2>&1
         python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['grain_steps_per_second'])" "$tmp/s.json"; }
for _ in $(seq "$rounds"); do
  ra=$(rate "$a"); rb=$(rate "$b")
  echo "$ra $rb"
done | python3 -c "
import sys, statistics
r = [tuple(map(float, l.split())) for l in sys.stdin]
q = [b / a for a, b in r]
print(f'B/A median {statistics.median(q):.3f} (min {min(q):.3f}, max {max(q):.3f}) over {len(q)} rounds; '
      f'best A {max(a for a, _ in r)/1e6:.2f} M, best B {max(b for _, b in r)/1e6:.2f} M grain-steps/s')"
