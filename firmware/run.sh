#!/usr/bin/env bash
# Proves that phic runs on a Cortex-M4F: regenerates the host reference data
# (and checks it equals the committed data/*.bin), builds the firmware in
# release, prints its flash/static RAM and runs it under QEMU (mps2-an386).
# Exit status 0 only if the data is reproducible, the firmware ran to its end
# and every cross-check and budget passed (the firmware exits through
# semihosting with a failing status otherwise).
set -euo pipefail
start=$SECONDS
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$here/target}"

if ! command -v qemu-system-arm >/dev/null; then
    echo "run.sh: installing qemu-system-arm"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq qemu-system-arm >/dev/null
fi
if ! rustup target list --installed | grep -qx thumbv7em-none-eabihf; then
    rustup target add thumbv7em-none-eabihf
fi

echo "== refgen (host, f64 closed loop; f32/f64 replays)"
gen="$(mktemp -d)"
trap 'rm -rf "$gen"' EXIT
(cd "$here/refgen" && cargo run --release --quiet -- "$gen")
for f in planar.bin planar_fade.bin justin.bin panda.bin; do
    if ! cmp -s "$gen/$f" "$here/data/$f"; then
        echo "run.sh: FAIL: regenerated $f differs from firmware/data/$f" \
             "(regenerate: cd firmware/refgen && cargo run --release -- ../data)"
        exit 1
    fi
done
echo "refgen: regenerated data equals the committed data/*.bin"

echo "== firmware build (thumbv7em-none-eabihf, release)"
(cd "$here" && cargo build --release --quiet)
elf="$CARGO_TARGET_DIR/thumbv7em-none-eabihf/release/phic-firmware"
fw="$gen/phic-firmware.elf"   # a copy: the optional defmt build below replaces $elf
cp "$elf" "$fw"
python3 "$here/elfsize.py" "$fw"
echo "size: of which reference data (rodata): $(( $(stat -c %s "$here/data/planar.bin") + $(stat -c %s "$here/data/planar_fade.bin") + $(stat -c %s "$here/data/justin.bin") + $(stat -c %s "$here/data/panda.bin") )) B"

echo "== type-check with phic's defmt feature (defmt::Format derives on the target)"
(cd "$here" && cargo check --release --quiet --features defmt)

echo "== QEMU mps2-an386 (Cortex-M4F), -icount shift=0"
status=0
timeout 300 qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic \
    -monitor none -serial none -semihosting-config enable=on,target=native \
    -icount shift=0 -kernel "$fw" || status=$?
echo "run.sh: firmware exit status $status"

if [ "${PHIC_FW_DEFMT:-1}" = 1 ]; then
    # The same firmware built with the `defmt` feature: the controller
    # diagnostics (phic's `defmt::Format` impls) go out as defmt frames on
    # semihosting stdout and are decoded on the host by defmt-print; the text
    # report goes to stderr in that build. Skip with PHIC_FW_DEFMT=0.
    echo "== defmt log (feature defmt, decoded by defmt-print)"
    if ! command -v defmt-print >/dev/null; then
        echo "run.sh: installing defmt-print"
        cargo install defmt-print --locked --quiet
    fi
    (cd "$here" && cargo build --release --quiet --features defmt)
    cp "$elf" "$gen/phic-firmware.defmt"
    dstatus=0
    timeout 300 qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic \
        -monitor none -serial none -semihosting-config enable=on,target=native \
        -icount shift=0 -kernel "$gen/phic-firmware.defmt" \
        >"$gen/defmt.frames" 2>"$gen/defmt-text.log" || dstatus=$?
    defmt-print -e "$gen/phic-firmware.defmt" <"$gen/defmt.frames" >"$gen/defmt.log"
    frames=$(grep -c "^INFO" "$gen/defmt.log" || true)
    head -n 2 "$gen/defmt.log" | cut -c1-300
    echo "defmt: $frames log frames decoded; the defmt build exited with $dstatus (text report: $(grep -c . "$gen/defmt-text.log") lines on stderr)"
    if [ "$frames" -lt 1 ] || [ "$dstatus" != "$status" ]; then
        echo "run.sh: FAIL: defmt log not decoded, or the defmt build disagrees with the text build"
        status=1
    fi
fi
echo "run.sh: exit status $status, $(( SECONDS - start )) s in all"
exit $status
