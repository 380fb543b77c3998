#!/usr/bin/env bash
# Runs every benchmark of docs/benchmarks.md, one after another (never two at once: they
# measure the machine), and keeps their output in out/bench/<time>.log with the machine's
# description. BENCH_REPEAT=N runs each N times, for the spread; BENCH_ONLY=a,b runs only the
# named ones; BENCH_BUILD_TIME=1 adds the fresh-clone build of the README's main command
# (about 7 minutes).
set -euo pipefail
cd "$(dirname "$0")/.."
repeat="${BENCH_REPEAT:-1}"
only="${BENCH_ONLY:-}"
mkdir -p out/bench
log="out/bench/$(date -u +%Y%m%dT%H%M%SZ).log"
{
    echo "# $(date -u) on $(uname -srm), $(nproc) cores, $(free -g | awk '/Mem/ {print $2}') GiB"
    echo "# commit $(git rev-parse --short HEAD)$(git diff --quiet || echo ' (with local changes)')"
    echo "# load average $(cut -d' ' -f1-3 /proc/loadavg)"
} | tee "$log"

# The benchmarks that run processes use the release binaries beside them.
cargo build --release --workspace --bins 2>&1 | tail -1

run() {
    local name="$1"
    shift
    if [ -n "$only" ] && [[ ",$only," != *",$name,"* ]]; then
        return
    fi
    for i in $(seq 1 "$repeat"); do
        echo "## $name (run $i of $repeat; load average $(cut -d' ' -f1-3 /proc/loadavg))" | tee -a "$log"
        "$@" 2>&1 | grep -vE '^\s*(Compiling|Finished|Running|Warming|Analyzing|Benchmarking)' | tee -a "$log"
    done
}

run control cargo bench -p robot-agent --bench control
run plants cargo bench -p robot-agent --bench plants
run loop_jitter cargo bench -p robot-agent --bench loop_jitter
run sweep cargo bench -p robot-agent --bench sweep
run sim bash -c 'for p in kinematic dynamic; do for o in metrics metrics,track,svg,mcap; do
    /usr/bin/time -f "sim --plant $p --outputs $o: %e s" target/release/robot-agent sim \
        --plant "$p" --duration 1200 --outputs "$o" --out "$(mktemp -d)" >/dev/null; done; done'
run session_writer cargo bench -p proto --bench session_writer
run mcap_writers cargo bench -p msmr-tests --bench mcap_writers
run command_latency cargo bench -p msmr-tests --bench command_latency
run teleop_latency cargo bench -p msmr-tests --bench teleop_latency
run fanout cargo bench -p msmr-tests --bench fanout
run http_api cargo bench -p msmr-tests --bench http_api
run review cargo bench -p msmr-tests --bench review
run kill_stop cargo bench -p msmr-tests --bench kill_stop
run fleet_load cargo bench -p msmr-tests --bench fleet_load
run page bash -c 'cd web-ui && npm run bench'
if [ "${BENCH_BUILD_TIME:-0}" = 1 ]; then
    run build_time scripts/build_time.sh
fi
echo "# written to $log"
