#!/usr/bin/env bash
# Runs every test of the workspace: unit, integration, end-to-end (real processes) and doc tests.
# Installs what the end-to-end tests need first (the official Python MCAP reader).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -r tests/requirements.txt
cargo build --workspace --bins
cargo nextest run --workspace --no-fail-fast
cargo test --workspace --doc
