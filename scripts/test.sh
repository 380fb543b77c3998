#!/usr/bin/env bash
# Runs every test of the workspace: unit, integration, end-to-end (real processes) and doc tests,
# then the operator page's tests: its logic (vitest) and the page in headless Chromium against a
# real msmr-server, which serves the page it embeds.
# Installs what the tests need first: the official Python MCAP reader and schemathesis (pip),
# Chromium (apt), a Zenoh router (`cargo install zenohd`, of the workspace's Zenoh version, once:
# about 6 minutes) and the page's npm packages (npm ci, which the server's build script also
# runs when needed).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -r tests/requirements.txt
if [ -z "${CHROMIUM_BIN:-}" ] && ! command -v chromium >/dev/null 2>&1; then
    echo "test.sh: installing Chromium for the browser tests (apt-get install -y chromium)"
    apt-get update -qq && apt-get install -y -qq chromium >/dev/null
fi
zenoh_version="$(grep -A1 '^name = "zenoh"$' Cargo.lock | sed -n 's/^version = "\(.*\)"$/\1/p')"
zenohd_bin="${CARGO_HOME:-$HOME/.cargo}/bin/zenohd"
if [ -z "${MSMR_ZENOHD:-}" ] && ! "$zenohd_bin" --version 2>/dev/null | grep -q "v$zenoh_version"; then
    echo "test.sh: installing zenohd $zenoh_version for the router-mesh test (cargo install, once)"
    cargo install zenohd --version "$zenoh_version" --locked --quiet
fi
command -v npm >/dev/null 2>&1 || { echo "test.sh: the page's tests need Node.js 20 and npm" >&2; exit 1; }
if [ ! -f web-ui/node_modules/.package-lock.json ] \
    || [ web-ui/package-lock.json -nt web-ui/node_modules/.package-lock.json ]; then
    (cd web-ui && npm ci --no-audit --no-fund)
fi
target="${CARGO_TARGET_DIR:-$(pwd)/target}"
case "$target" in /*) ;; *) target="$(pwd)/$target" ;; esac
# The vendored `mcap` crate is the published one with our patch, nothing else, and passes its
# own unit tests (its integration tests need files of its repository that it does not ship).
./scripts/vendor.sh check
cargo test --manifest-path vendor/mcap/Cargo.toml --target-dir "$target" --locked --lib --quiet
cargo build --workspace --bins
# The crate edges hold: the control core and the serial protocol build without tokio or Zenoh,
# and a fleet server (no demo robots) builds without the agent.
for pure in control motor-protocol; do
    if cargo tree -p "$pure" -e normal --prefix none | grep -qE '^(tokio|zenoh) '; then
        echo "test.sh: the $pure crate depends on tokio or zenoh" >&2
        exit 1
    fi
done
if cargo tree -p server --no-default-features -e normal --prefix none | grep -q '^robot-agent '; then
    echo "test.sh: the server without its sim feature still depends on robot-agent" >&2
    exit 1
fi
cargo check -p server --no-default-features --lib --bins
cargo nextest run --workspace --no-fail-fast
cargo test --workspace --doc
(
    cd web-ui
    npm test
    MSMR_E2E_PAGE=server MSMR_SERVER_BIN="$target/debug/msmr-server" npm run test:e2e
)
