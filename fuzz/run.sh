#!/usr/bin/env bash
# Runs every fuzz target for a bounded time each: bash fuzz/run.sh [SECONDS]
# (default 60). Installs cargo-fuzz if missing; fails on any crash.
# Honours CARGO_TARGET_DIR (the fuzz build then goes to $CARGO_TARGET_DIR/fuzz).
set -euo pipefail

SECONDS_PER_TARGET="${1:-60}"
TARGETS=(tank controller)

cd "$(dirname "$0")"

# cargo-fuzz needs a nightly compiler (sanitizer flags).
if ! cargo +nightly --version >/dev/null 2>&1; then
    rustup toolchain install nightly --profile minimal
fi
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked
fi

target_dir=()
if [[ -n "${CARGO_TARGET_DIR:-}" ]]; then
    target_dir=(--target-dir "$CARGO_TARGET_DIR/fuzz")
fi
# Set FUZZ_SANITIZER=none where AddressSanitizer is unavailable.
sanitizer=(--sanitizer "${FUZZ_SANITIZER:-address}")

for t in "${TARGETS[@]}"; do
    # Work on a scratch copy so the committed seed corpus stays small.
    work="$(mktemp -d)"
    trap 'rm -rf "$work"' EXIT
    if [[ -d "corpus/$t" ]]; then
        cp -r "corpus/$t/." "$work/"
    fi
    echo "== fuzz target $t for ${SECONDS_PER_TARGET}s"
    cargo +nightly fuzz run "${target_dir[@]}" "${sanitizer[@]}" "$t" "$work" -- \
        -max_total_time="$SECONDS_PER_TARGET" -max_len=4096
    rm -rf "$work"
    trap - EXIT
done
echo "== all fuzz targets passed"
