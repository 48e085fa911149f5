#!/usr/bin/env bash
# Our pipeline against the paper's on every shipped scenario, lock-step:
# the table in docs/simulation.md ("Ours against the paper's method").
#
#   bash deploy/compare-methods.sh [SCENARIO...]
#
# Default: every deploy/scenarios/*.toml. Each scenario runs twice through
# deploy/demo.sh --lock-step (SF_CONSOLE=0), once with SF_METHOD=ours and
# once with SF_METHOD=paper, serially, from binaries built once and copied
# aside (so a rebuild meanwhile does not mix versions; SF_COMPARE_NO_BUILD=1
# takes target/debug as it is). Writes
# out/compare-<time>/table.md (a markdown table, also printed) and keeps
# each run's report.json and summary.txt next to it; the runs' other files
# (truth, events, plots) are deleted to save disk. Lock-step makes the
# numbers independent of the machine's speed (docs/simulation.md); the
# virtual perception latency is fixed (SF_COMPARE_LATENCY_MS, default 150)
# rather than the server's measured per-pair time, which a loaded machine
# makes long. The load average at the start goes into the table's header.
set -Eeuo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
[[ -x $HOME/.cargo/bin/cargo ]] && export PATH="$HOME/.cargo/bin:$PATH"

if (($#)); then
    SCENARIOS=("$@")
else
    SCENARIOS=()
    for f in deploy/scenarios/*.toml; do SCENARIOS+=("$(basename "${f%.toml}")"); done
fi
OUT="$ROOT/out/compare-$(date -u +%Y%m%dT%H%M%SZ)"
mkdir -p "$OUT/bin"
if [[ ${SF_COMPARE_NO_BUILD:-0} == 1 ]]; then
    echo "compare: SF_COMPARE_NO_BUILD=1: the binaries in target/debug as they are"
else
    echo "compare: building once (see $OUT/build.log)"
    cargo build --workspace --bins >"$OUT/build.log" 2>&1 || {
        echo "compare: FAILED: cargo build; see $OUT/build.log" >&2
        exit 1
    }
fi
for b in perception-server sf-sim; do cp "target/debug/$b" "$OUT/bin/"; done
trap 'rm -rf "$OUT/bin"' EXIT

LOAD="$(cut -d' ' -f1-3 /proc/loadavg)"
# A fixed virtual latency (the e2e scenario tests' 150 ms): the numbers do
# not move with the server's speed on a loaded machine.
LATENCY_MS="${SF_COMPARE_LATENCY_MS:-150}"
COMMIT="$(git rev-parse --short HEAD)"
for scenario in "${SCENARIOS[@]}"; do
    for method in ours paper; do
        echo "compare: $scenario, $method"
        log="$OUT/$scenario-$method.log"
        if SF_CONSOLE=0 SF_METHOD=$method SF_BIN="$OUT/bin" SF_WORKER_STALL_S=120 bash deploy/demo.sh "$scenario" --lock-step --virtual-latency-ms "$LATENCY_MS" >"$log" 2>&1; then
            run="$(sed -n 's/^demo: done; \(.*\)\/{.*/\1/p' "$log" | tail -n 1)"
            cp "$run/report.json" "$OUT/$scenario-$method.json"
            cp "$run/summary.txt" "$OUT/$scenario-$method.summary.txt" 2>/dev/null || true
            rm -rf "$run"
        else
            echo "compare:   FAILED; see $log" >&2
        fi
    done
done

LATENCY_MS="$LATENCY_MS" python3 - "$OUT" "$LOAD" "$COMMIT" "${SCENARIOS[@]}" >"$OUT/table.md" <<'PY'
import json, os, sys
out, load, commit, scenarios = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
def f(v, digits=2):
    return "-" if v is None else f"{v:.{digits}f}"
print(f"Lock-step, 5 Hz, {os.environ.get('LATENCY_MS', '150')} ms virtual latency, commit {commit}, load average at the start {load}.")
print()
print("| scenario | method | range error rmse (m) | follow error while walking, rmse (m) | wrong target (s) | longest on a look-alike (s) | detected fraction | closest (m) |")
print("|---|---|---|---|---|---|---|---|")
for s in scenarios:
    for m in ("ours", "paper"):
        path = os.path.join(out, f"{s}-{m}.json")
        if not os.path.exists(path):
            print(f"| {s} | {m} | run failed | | | | | |")
            continue
        r = json.load(open(path))
        print(f"| {s} | {m} | {f(r.get('range_error_rmse_m'), 3)} | {f(r.get('follow_distance_rmse_m'))} | "
              f"{f(r.get('wrong_target_s'), 1)} | {f(r.get('lookalike_longest_s'), 1)} | "
              f"{f(r.get('detected_fraction'))} | {f(r.get('min_distance_m'))} |")
PY
cat "$OUT/table.md"
echo "compare: done; $OUT/table.md"
