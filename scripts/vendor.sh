#!/usr/bin/env bash
# The `mcap` crate in vendor/mcap is the one published on crates.io (its version and checksum
# below) with vendor/mcap.patch applied, and nothing else (vendor/README.md says why).
#
#   scripts/vendor.sh check    that vendor/mcap is exactly that (the test command runs this)
#   scripts/vendor.sh diff     writes vendor/mcap.patch anew from vendor/mcap, after an edit
#
# It takes the published crate from Cargo's download cache, or else from crates.io, and checks
# its SHA-256 before it uses it.
set -euo pipefail
cd "$(dirname "$0")/.."
name=mcap
version=0.26.0
sha256=25b1b2f270daee3b73d6b723a62a3121f228387114fbd831e3727542927232b6
mode="${1:-check}"

for tool in curl patch git sha256sum tar; do
    command -v "$tool" >/dev/null 2>&1 || { echo "vendor.sh: needs $tool" >&2; exit 1; }
done
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# Cargo's cache has it only from before the [patch] (Cargo never downloads it now).
crate="$(ls "${CARGO_HOME:-$HOME/.cargo}"/registry/cache/*/"$name-$version.crate" 2>/dev/null | head -n 1 || true)"
if [ -z "$crate" ] || ! echo "$sha256  $crate" | sha256sum --check --quiet --status; then
    crate="$work/$name-$version.crate"
    curl --silent --show-error --fail --location --retry 3 --connect-timeout 20 --max-time 300 \
        --output "$crate" "https://static.crates.io/crates/$name/$name-$version.crate"
    echo "$sha256  $crate" | sha256sum --check --quiet
fi
mkdir "$work/published"
tar --extract --gzip --file "$crate" --directory "$work/published"
published="$work/published/$name-$version"

case "$mode" in
    check)
        patch --directory "$published" --strip 1 --quiet --forward < vendor/$name.patch
        if ! diff --recursive --brief --exclude .cargo-ok --exclude target "$published" vendor/$name; then
            echo "vendor.sh: vendor/$name is not $name $version with vendor/$name.patch;" \
                "after an edit there, run: scripts/vendor.sh diff" >&2
            exit 1
        fi
        ;;
    diff)
        # Both trees side by side as a/ and b/, so that the patch applies with --strip 1.
        mv "$published" "$work/a"
        mkdir "$work/b"
        tar --create --exclude ./target --exclude ./.cargo-ok --directory vendor/$name . \
            | tar --extract --directory "$work/b"
        rm -f "$work/a/.cargo-ok"
        # git diff exits 1 when the trees differ, which they do.
        (cd "$work" && git -c color.ui=never -c core.quotePath=false diff --no-index --no-prefix \
            --no-ext-diff --no-color --no-textconv a b || [ $? -eq 1 ]) > vendor/$name.patch
        echo "vendor.sh: wrote vendor/$name.patch ($(grep -c '^+++ ' vendor/$name.patch) files)"
        ;;
    *)
        echo "usage: scripts/vendor.sh check|diff" >&2
        exit 2
        ;;
esac
