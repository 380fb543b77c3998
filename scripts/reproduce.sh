#!/usr/bin/env bash
# Reproduces the figures and tables of docs/paper-reproduction.md with the simulator.
#   scripts/reproduce.sh            runs everything into out/reproduction/
#   scripts/reproduce.sh --docs     also copies the figures into docs/figures/ and prints the tables
set -euo pipefail
cd "$(dirname "$0")/.."
out=out/reproduction
# PROFILE=dev reuses a debug build (the numbers are the same; only wall_seconds differ).
profile=${PROFILE:-release}
if [[ $profile == release ]]; then
  cargo build --release -p robot-agent --quiet
  sim=target/release/robot-agent
else
  cargo build -p robot-agent --quiet
  sim=target/debug/robot-agent
fi
mkdir -p "$out"

run() { # name, then sim flags
  local name=$1; shift
  "$sim" sim --out "$out/$name" "$@" >/dev/null
}

for plant in dynamic kinematic trailer; do
  for speed in 0.08 0.20; do
    tag="${plant}-$(printf '%03d' "$(python3 -c "print(round($speed*100))")")"
    # The paper's setup: Eq. 10, Eq. 11-15, simulation gains, the turn as a step.
    run "paper-$tag" --plant "$plant" --speed "$speed" --shaping off
    # The experimental gains (nearly pure P).
    run "experimental-$tag" --plant "$plant" --speed "$speed" --shaping off --gains 0.35,5e-5,0
    # ...and with the IMU tracking anti-windup the better laws use (not the paper's).
    run "experimental-tracking-$tag" --plant "$plant" --speed "$speed" --shaping off \
      --gains 0.35,5e-5,0 --anti-windup tracking
    # Our improvements, one at a time, then all together, with shaping on.
    run "shaped-$tag" --plant "$plant" --speed "$speed"
    run "tracking-$tag" --plant "$plant" --speed "$speed" --anti-windup tracking
    run "exact-$tag" --plant "$plant" --speed "$speed" --desired exact
    run "feedforward-$tag" --plant "$plant" --speed "$speed" --desired exact --law feedforward
    run "path-$tag" --plant "$plant" --speed "$speed" --law path
  done
done
# Longer chains with the path law.
run "path-kinematic-4modules" --plant kinematic --speed 0.1 --law path --modules 4
run "paper-kinematic-4modules" --plant kinematic --speed 0.1 --modules 4

if [[ "${1:-}" == "--docs" ]]; then
  mkdir -p docs/figures
  for name in paper-dynamic-008 paper-dynamic-020 experimental-dynamic-008 path-dynamic-008 \
              paper-kinematic-008 paper-kinematic-020 path-kinematic-008 path-kinematic-020 \
              experimental-kinematic-008 experimental-tracking-dynamic-008 \
              path-kinematic-4modules paper-kinematic-4modules; do
    cp "$out/$name/path.svg" "docs/figures/$name.svg"
  done
  python3 scripts/metrics_table.py "$out"
fi
