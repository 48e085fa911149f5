#!/usr/bin/env bash
# Runs every check and test of the workspace: setup (idempotent), rustfmt,
# clippy with warnings as errors, the binaries the end-to-end tests spawn,
# then `cargo test` (unit, property, integration and end-to-end tests).
# Runs from any directory. Tests build in the dev profile (opt-level 1; see
# docs/setup.md for why not release).
set -Eeuo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

STAGE="setup"
trap 'echo "test: FAILED at stage \"$STAGE\"" >&2' ERR
T0=$SECONDS

stage() {
    STAGE="$1"
    shift
    local t=$SECONDS
    echo "test: ==> $*"
    "$@"
    echo "test: <== $STAGE ok ($((SECONDS - t)) s)"
}

# A test whose input (model, image, tool) is missing fails instead of passing
# with a SKIP line (docs/setup.md); SF_REQUIRE_INPUTS=0 opts out.
export SF_REQUIRE_INPUTS=${SF_REQUIRE_INPUTS:-1}
if [[ ${CI:-} == true ]]; then
    # A one-shot build in a fresh clone gains nothing from incremental caches.
    # Set before setup: setup builds the workspace's binaries (for the masks),
    # and the build stage must find them fresh, not rebuild them.
    export CARGO_INCREMENTAL=0
    export CARGO_TERM_COLOR=never
fi
stage setup bash deploy/setup.sh
[[ -x $HOME/.cargo/bin/cargo ]] && export PATH="$HOME/.cargo/bin:$PATH"

stage fmt cargo fmt --all -- --check
stage clippy cargo clippy --workspace --all-targets -- -D warnings
# End-to-end tests spawn the real binaries of other packages, which
# `cargo test` alone does not build (the REST router, tools/rest-router, too).
stage build cargo build --workspace --bins
stage test cargo test --workspace

echo "test: all stages passed ($((SECONDS - T0)) s in all)"
