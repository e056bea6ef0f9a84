#!/bin/bash
# The analyzer's cost beside a live simulator: its CPU time per frame against the simulator's wall
# time per frame, for the simple-shear presets' scenes (2D and 3D) at a frame every 100 and 200 steps.
# The simulator runs on one thread and publishes; the analyzer attaches (`live`, every frame analysed,
# outputs refreshed and the dashboard line drawn as under `grainflow launch`). Each figure is the
# difference of two run lengths, so that start-up (attaching, the first grid, the last report) cancels.
#
# usage: analyzer/benches/live_cost.sh [GRAINFLOW]   (default target/release/grainflow; build it first:
#        cargo build --release). Prints one line per scene and cadence. Run it on idle cores.
set -eu
G=${1:-target/release/grainflow}
top=$(cd "$(dirname "$0")/../.." && pwd)
work=$(mktemp -d /tmp/grainflow-live-cost-XXXXXX)
trap 'rm -rf "$work"' EXIT
for spec in "simple-shear-2d 60000 240000" "simple-shear-3d 30000 120000"; do
  set -- $spec; scene=$1; n1=$2; n2=$3
  for every in 100 200; do
    declare -A A S
    for n in $n1 $n2; do
      run=cost-${scene##*-}-$every-$n-$$; d=$work/$run; mkdir -p "$d"
      /usr/bin/time -f "%U %S" -o "$d/analyzer.time" "$G" analyze live --run-id "$run" --start step:0 \
        --out "$d" > /dev/null 2> "$d/analyzer.err" &
      sleep 0.5
      /usr/bin/time -f "%e" -o "$d/sim.time" "$G" sim run "$top/launch/scenes/$scene.toml" --steps "$n" \
        --threads 1 --publish --run-id "$run" --frames-every "$every" > /dev/null 2> "$d/sim.err"
      wait
      A[$n]=$(awk '{print $1 + $2}' "$d/analyzer.time"); S[$n]=$(cat "$d/sim.time")
    done
    python3 -c "
a1, a2, s1, s2 = ${A[$n1]}, ${A[$n2]}, ${S[$n1]}, ${S[$n2]}
frames = ($n2 - $n1) / $every
print('$scene, a frame every $every steps: analyzer %.3f ms CPU a frame, simulator %.2f ms wall a frame: %.2f %%'
      % ((a2 - a1) / frames * 1e3, (s2 - s1) / frames * 1e3, 100 * (a2 - a1) / (s2 - s1)))"
  done
done
