#!/usr/bin/env bash
# Runs the Rust tests again and again on a machine made busy on purpose, to find the tests
# that depend on timing (CI runs on a loaded machine). SHAKE_LOAD busy loops (default: one
# per core plus one) spin beside SHAKE_RUNS runs (default 4) of `cargo nextest run
# --workspace`; each run's log is kept in out/shake/, and the failures are listed at the end.
# Run ./scripts/test.sh once first: it installs what the tests need.
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${SHAKE_RUNS:-4}"
load="${SHAKE_LOAD:-$(( $(nproc) + 1 ))}"
logs="out/shake/$(date -u +%Y%m%dT%H%M%SZ)"
mkdir -p "$logs"
cargo build --workspace --bins --quiet
cargo nextest run --workspace --no-run
loaders=()
stop_load() { [ ${#loaders[@]} -eq 0 ] || kill "${loaders[@]}" 2>/dev/null || true; }
trap stop_load EXIT
for _ in $(seq "$load"); do
    (while :; do :; done) &
    loaders+=("$!")
done
echo "shake.sh: $runs runs beside $load busy loops; logs in $logs"
failed=0
for run in $(seq "$runs"); do
    log="$logs/run-$run.log"
    if cargo nextest run --workspace --no-fail-fast >"$log" 2>&1; then
        echo "run $run: $(grep -E 'Summary \[' "$log" | tail -1 | sed 's/^ *//')"
    else
        failed=$((failed + 1))
        echo "run $run FAILED ($log):"
        grep -E '^\s+FAIL ' "$log" | sort -u | sed 's/^ */  /'
    fi
done
echo "shake.sh: $failed of $runs runs failed"
[ "$failed" -eq 0 ]
