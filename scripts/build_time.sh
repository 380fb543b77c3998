#!/usr/bin/env bash
# Times the README's main command from a fresh clone: a clean clone of this repository's HEAD
# and an empty target directory, then the release build of the server (what `cargo run
# --release -p server --bin msmr-server` builds first). Prints the wall, user and system time.
# The cargo registry and npm cache are used as they are (download time is not counted).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
git clone -q "$root" "$work/clone"
cd "$work/clone"
CARGO_TARGET_DIR="$work/target" /usr/bin/time -f "fresh clone, release msmr-server: %e s wall, %U s user, %S s system, %M KB peak" \
    cargo build --release -p server --bin msmr-server 2>&1 | grep -v '^\s*Compiling'
