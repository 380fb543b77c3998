#!/usr/bin/env bash
# Runs every test of the workspace (unit, integration, end-to-end, doc tests).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo nextest run --workspace --no-fail-fast
cargo test --workspace --doc
