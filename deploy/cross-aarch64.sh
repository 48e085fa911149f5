#!/usr/bin/env bash
# Cross-compiles the robot agent for an ARM64 robot computer
# (aarch64-unknown-linux-gnu, Debian 12 / glibc 2.36) on a Debian 12 amd64 host.
#
# Usage: deploy/cross-aarch64.sh [--sysroot DIR] [--debug]
#   --sysroot DIR  where the arm64 libraries go (default .cache/sysroot-arm64)
#   --debug        a debug build instead of --release
# Output: target/aarch64-unknown-linux-gnu/release/robot-agent
#
# Debian's multiarch `apt-get install libopencv-dev:arm64` cannot be used on
# a host that builds the amd64 workspace: it removes the host's libopencv-dev
# (the -dev packages are not co-installable across architectures). So the
# arm64 OpenCV and libudev are unpacked into a sysroot instead, without
# installing them: `apt-get download` of the runtime libraries' dependency
# closure plus the -dev packages (headers, .so links, cvconfig.h, .pc files),
# each `dpkg -x`'d into the sysroot. The host only gets the cross compilers
# and the arm64 package lists (`dpkg --add-architecture arm64`).
# docs/deploy.md has the measured run and what the robot needs at run time.
set -Eeuo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
TARGET=aarch64-unknown-linux-gnu
TRIPLET=aarch64-linux-gnu
SYSROOT="$ROOT/.cache/sysroot-arm64"
PROFILE=release
while [[ $# -gt 0 ]]; do
    case $1 in
        --sysroot) [[ $# -ge 2 ]] || { echo "cross: --sysroot needs a dir" >&2; exit 2; }; SYSROOT=$2; shift 2 ;;
        --debug) PROFILE=debug; shift ;;
        *) echo "cross: unknown argument $1" >&2; exit 2 ;;
    esac
done
say() { echo "cross: $*"; }
fail() { echo "cross: FAILED: $*" >&2; exit 1; }
SUDO=()
[[ $(id -u) -eq 0 ]] || SUDO=(sudo)

# OpenCV modules the agent links (the workspace's opencv features) and libudev (serialport).
OPENCV_MODULES=(core imgproc imgcodecs videoio calib3d features2d flann)
RUNTIME_PACKAGES=(libudev1 libstdc++6)
DEV_PACKAGES=(libudev-dev)
for m in "${OPENCV_MODULES[@]}"; do
    RUNTIME_PACKAGES+=("libopencv-$m""406")
    DEV_PACKAGES+=("libopencv-$m-dev")
done

# --- 1. host tools ------------------------------------------------------------
if ! command -v $TRIPLET-gcc >/dev/null || ! command -v $TRIPLET-g++ >/dev/null; then
    say "installing the cross compilers"
    "${SUDO[@]}" apt-get install -y -q gcc-$TRIPLET g++-$TRIPLET
fi
if ! rustup target list --installed | grep -qx $TARGET; then
    rustup target add $TARGET
fi
if ! dpkg --print-foreign-architectures | grep -qx arm64; then
    say "adding the arm64 package lists (nothing arm64 gets installed)"
    "${SUDO[@]}" dpkg --add-architecture arm64
    "${SUDO[@]}" apt-get update -q
fi

# --- 2. arm64 sysroot -----------------------------------------------------------
stamp="$SYSROOT/.stereo-follow-sysroot"
want="v2 ${RUNTIME_PACKAGES[*]} | ${DEV_PACKAGES[*]}"
if [[ -f $stamp && "$(cat "$stamp")" == "$want" ]]; then
    say "sysroot $SYSROOT is complete, skipping"
else
    t0=$SECONDS
    debs="$SYSROOT.debs"
    mkdir -p "$debs"
    arm=()
    for p in "${RUNTIME_PACKAGES[@]}"; do arm+=("$p:arm64"); done
    # The runtime libraries' dependency closure, arm64 packages only (the
    # others are arch-independent data a linker never reads).
    mapfile -t closure < <(apt-cache depends --recurse --no-recommends --no-suggests \
        --no-conflicts --no-breaks --no-replaces --no-enhances --no-pre-depends "${arm[@]}" |
        grep -v '^ ' | grep -v '^<' | grep ':arm64$' | sort -u)
    for p in "${DEV_PACKAGES[@]}"; do closure+=("$p:arm64"); done
    say "downloading ${#closure[@]} arm64 packages into $debs"
    (cd "$debs" && apt-get download -q "${closure[@]}" >/dev/null)
    rm -rf "$SYSROOT"
    mkdir -p "$SYSROOT"
    for deb in "$debs"/*.deb; do dpkg -x "$deb" "$SYSROOT"; done
    # What maintainer scripts would have done: update-alternatives links
    # libblas.so.3 / liblapack.so.3 (libopencv_core needs them), and a few
    # libraries libgdal needs (armadillo, ogdi, hdf4-alt) sit in /usr/lib
    # instead of the multiarch dir. Without these links the final link fails
    # with "undefined reference" inside libgdal.so.32 / libopencv_core.so.
    lib="$SYSROOT/usr/lib/$TRIPLET"
    ln -sfn blas/libblas.so.3 "$lib/libblas.so.3"
    ln -sfn lapack/liblapack.so.3 "$lib/liblapack.so.3"
    for so in "$SYSROOT"/usr/lib/lib*.so.*; do
        [[ -e $lib/$(basename "$so") ]] || ln -s "../$(basename "$so")" "$lib/$(basename "$so")"
    done
    echo "$want" >"$stamp"
    say "sysroot ready: $(du -sh "$SYSROOT" | cut -f1) from ${#closure[@]} packages ($((SECONDS - t0)) s)"
fi
lib="$SYSROOT/usr/lib/$TRIPLET"
[[ -e $lib/libopencv_core.so && -e $lib/libudev.so ]] || fail "no libopencv_core.so / libudev.so in $lib"

# --- 3. build ---------------------------------------------------------------------
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=$TRIPLET-gcc
# The linker finds the OpenCV libraries' own dependencies (NEEDED entries) in the sysroot.
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUSTFLAGS="-C link-arg=-L$lib -C link-arg=-Wl,-rpath-link,$lib:$SYSROOT/lib/$TRIPLET"
export CC_aarch64_unknown_linux_gnu=$TRIPLET-gcc CXX_aarch64_unknown_linux_gnu=$TRIPLET-g++
export AR_aarch64_unknown_linux_gnu=$TRIPLET-ar
# libudev-sys asks pkg-config; it must answer from the sysroot only.
export PKG_CONFIG_ALLOW_CROSS=1 PKG_CONFIG_SYSROOT_DIR="$SYSROOT"
export PKG_CONFIG_LIBDIR="$lib/pkgconfig:$SYSROOT/usr/share/pkgconfig"
# opencv-rust: explicit paths (no probing of the host's OpenCV).
export OPENCV_INCLUDE_PATHS="$SYSROOT/usr/include/opencv4,$SYSROOT/usr/include/$TRIPLET/opencv4"
export OPENCV_LINK_PATHS="$lib"
OPENCV_LINK_LIBS=$(printf 'opencv_%s,' "${OPENCV_MODULES[@]}")
export OPENCV_LINK_LIBS=${OPENCV_LINK_LIBS%,}
flags=(--target $TARGET -p robot-agent --bin robot-agent)
[[ $PROFILE == release ]] && flags+=(--release)
say "cargo build ${flags[*]}"
t0=$SECONDS
cargo build "${flags[@]}"
bin="${CARGO_TARGET_DIR:-$ROOT/target}/$TARGET/$PROFILE/robot-agent"
say "built $bin in $((SECONDS - t0)) s"
file "$bin" 2>/dev/null || true
