#!/usr/bin/env bash
# The main job: a complete follow run in simulation on this machine, no
# robot attached, and its report under out/<run>/.
#
#   bash deploy/demo.sh [SCENARIO] [--lock-step [--virtual-latency-ms MS]]
#
# SCENARIO is a name from deploy/scenarios/ (default straight-stop-restart)
# or a path to a scenario TOML. What runs, all of it real code over real
# zenoh on loopback:
#   - perception-server run: OpenPose mobilenet_thin via ONNX Runtime on
#     both images, clothes-colour identification against a template enrolled
#     from the first frame, stereo fusion, tracking; publishes TargetEstimate;
#   - sf-sim run: the real agent loop (follow controller, capture
#     thread, JPEG streaming over zenoh) driving a simulated Pioneer 3-AT
#     through the real ARCOS serial driver over a pseudo-terminal, with the
#     simulated stereo cameras rendering real photographed people from the
#     robot's true pose (sim/src/scene, docs/simulation.md);
#     it records the run as MCAP (run.mcap: the truth of every frame, every
#     estimate and robot status; the format of perception-server record);
#   - sf-sim report: report.json, range.png (distance vs time with
#     undetected spans shaded, as the paper's Fig. 11, plus commanded speed),
#     trajectory.png (top view) and summary.txt.
# --lock-step makes every frame wait for its estimate, at 5 Hz, on a virtual
# clock shared by the simulated Pioneer, the agent and the cameras: time
# stands still while the server works, so the run comes out the same on any
# CPU (slower than real time on a small one; docs/simulation.md). Each
# estimate still arrives a virtual perception latency after its capture:
# the server's measured per-pair time, or --virtual-latency-ms MS.
#
# SF_METHOD=paper runs the paper's pipeline instead of ours ([server]
# method = "paper", template enrolled with --paper; docs/fusion.md).
# SF_BIN=DIR takes the binaries from DIR and skips the build
# (deploy/compare-methods.sh builds once for all its runs).
# SF_WORKER_STALL_S=S: the server's worker_stall_s (default 10; a heavily
# loaded machine can take longer than that over the first pair).
set -Eeuo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
[[ -x $HOME/.cargo/bin/cargo ]] && export PATH="$HOME/.cargo/bin:$PATH"

SCENARIO_ARG=straight-stop-restart
LOCK_STEP=()
LATENCY=()
while (($#)); do
    case "$1" in
    --lock-step) LOCK_STEP=(--lock-step 10 --frame-rate-hz 5) ;;
    --virtual-latency-ms)
        [[ $# -ge 2 ]] || {
            echo "demo: --virtual-latency-ms needs a value (MS or measured)" >&2
            exit 2
        }
        LATENCY=(--virtual-latency-ms "$2")
        shift
        ;;
    -h | --help)
        sed -n '2,26p' "$0"
        exit 0
        ;;
    *) SCENARIO_ARG="$1" ;;
    esac
    shift
done
if ((${#LATENCY[@]})) && ! ((${#LOCK_STEP[@]})); then
    echo "demo: --virtual-latency-ms needs --lock-step (real time has real latency)" >&2
    exit 2
fi
if [[ -f $SCENARIO_ARG ]]; then
    SCENARIO="$(cd "$(dirname "$SCENARIO_ARG")" && pwd)/$(basename "$SCENARIO_ARG")"
else
    SCENARIO="$ROOT/deploy/scenarios/$SCENARIO_ARG.toml"
fi
fail() {
    echo "demo: FAILED: $*" >&2
    exit 1
}
[[ -f $SCENARIO ]] || fail "no scenario $SCENARIO_ARG (the shipped ones: $(cd deploy/scenarios && ls *.toml | sed 's/\.toml//' | tr '\n' ' '))"
NAME="$(basename "${SCENARIO%.toml}")"
RUN="$NAME-$(date -u +%Y%m%dT%H%M%SZ)"
OUT="$ROOT/out/$RUN"
mkdir -p "$OUT/templates"
ROBOT=demo

PIDS=()
cleanup() {
    for pid in "${PIDS[@]}"; do kill "$pid" 2>/dev/null || true; done
}
trap cleanup EXIT

METHOD="${SF_METHOD:-ours}"
case "$METHOD" in
ours) ENROLL_METHOD=() ;;
paper) ENROLL_METHOD=(--paper) ;;
*) fail "SF_METHOD=$METHOD: expected ours or paper" ;;
esac
if [[ -n ${SF_BIN:-} ]]; then
    BIN="$SF_BIN"
else
    echo "demo: building (the dev profile the tests use; see $OUT/build.log)"
    cargo build --workspace --bins >"$OUT/build.log" 2>&1 || fail "cargo build; see $OUT/build.log"
    BIN="$ROOT/target/debug"
fi
[[ -f $ROOT/models/openpose-mobilenet-thin.onnx ]] || fail "models/openpose-mobilenet-thin.onnx missing: run bash deploy/setup.sh"

"$BIN/sf-sim" check "$SCENARIO" || fail "scenario $SCENARIO does not load"

echo "demo: [1/4] enrolling the target from the robot's first view"
"$BIN/sf-sim" render "$SCENARIO" --at-s 0 --x-m 0 --out "$OUT/first-frame" >"$OUT/first-frame.log" ||
    fail "scene render; see $OUT/first-frame.log"
"$BIN/perception-server" enroll --image "$OUT/first-frame/left.png" --out "$OUT/templates/$ROBOT.json" \
    "${ENROLL_METHOD[@]}" >"$OUT/enroll.log" 2>&1 || fail "perception-server enroll; see $OUT/enroll.log"
echo "demo:   $(tail -n 1 "$OUT/enroll.log")"

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
ENDPOINT="tcp/127.0.0.1:$(free_port)"
cat >"$OUT/server.toml" <<EOF
[server]
method = "$METHOD"
worker_stall_s = ${SF_WORKER_STALL_S:-10}
robots = ["$ROBOT"]
template_dir = "templates"
EOF

# The agent runs with its defaults, the timeouts included, in both clocks:
# what a user who changes nothing gets.
echo "# the defaults" >"$OUT/agent.toml"

echo "demo: [2/4] perception server on $ENDPOINT"
"$BIN/perception-server" run --config "$OUT/server.toml" --listen "$ENDPOINT" >"$OUT/server.log" 2>&1 &
SERVER=$!
PIDS+=("$SERVER")
kill -0 "$SERVER" 2>/dev/null || fail "perception-server exited; see $OUT/server.log"

# The operator's view (docs/operator.md): Foxglove WebSocket server and the
# browser console, a zenoh node of its own. SF_CONSOLE=0 leaves it out;
# SF_FOXGLOVE_ADDR / SF_CONSOLE_ADDR move it (default Foxglove's 8765 and 8080).
AGENT_CONSOLE=()
if [[ ${SF_CONSOLE:-1} != 0 ]]; then
    CONSOLE_ENDPOINT="tcp/127.0.0.1:$(free_port)"
    "$BIN/operator-console" --robot "$ROBOT" --listen "$CONSOLE_ENDPOINT" --connect "$ENDPOINT" \
        --foxglove "${SF_FOXGLOVE_ADDR:-127.0.0.1:8765}" --http "${SF_CONSOLE_ADDR:-127.0.0.1:8080}" \
        >"$OUT/console.out" 2>"$OUT/console.log" &
    CONSOLE=$!
    PIDS+=("$CONSOLE")
    for _ in $(seq 100); do grep -q ready "$OUT/console.out" 2>/dev/null && break; sleep 0.1; done
    if grep -q ready "$OUT/console.out" 2>/dev/null; then
        AGENT_CONSOLE=(--connect "$CONSOLE_ENDPOINT")
        read -r CONSOLE_URL FOXGLOVE_URL < <(sed -n 's/.*console \(http:[^ ]*\) foxglove \(ws:[^ ]*\).*/\1 \2/p' "$OUT/console.out")
        echo "demo:   operator console: open $CONSOLE_URL in a browser (tap a person to follow them, E-STOP)"
        echo "demo:   Foxglove: open connection > Foxglove WebSocket > $FOXGLOVE_URL; layout deploy/foxglove/layout.json"
    else
        echo "demo:   operator console did not start (ports busy?); see $OUT/console.log. Running without it." >&2
    fi
fi

echo "demo: [3/4] agent + simulated Pioneer + simulated cameras: scenario $NAME ${LOCK_STEP[*]:-(real time)}"
RUST_LOG=warn,robot_agent=info,sf_sim=info "$BIN/sf-sim" run --scenario "$SCENARIO" --robot-id "$ROBOT" \
    --config "$OUT/agent.toml" \
    --connect "$ENDPOINT" "${AGENT_CONSOLE[@]}" \
    --record "$OUT/run.mcap" --follow "${LOCK_STEP[@]}" "${LATENCY[@]}" >"$OUT/agent.log" 2>&1 ||
    fail "sf-sim run; see $OUT/agent.log"
echo "demo:   $(tail -n 1 "$OUT/agent.log")"
kill -INT "$SERVER" 2>/dev/null || true
wait "$SERVER" 2>/dev/null || true

echo "demo: [4/4] report"
"$BIN/sf-sim" report --scenario "$SCENARIO" --recording "$OUT/run.mcap" \
    --component "perception-server run (OpenPose mobilenet_thin, ONNX Runtime CPU; method $METHOD)" \
    --component "robot-agent follow loop + ARCOS driver over a pty to the simulated Pioneer 3-AT" \
    --component "zenoh on loopback" \
    --component "simulated stereo cameras (real photos, exact pinhole geometry)" \
    "${LOCK_STEP[@]:2}" --out "$OUT" | sed 's/^/demo:   /' || fail "scene report"
echo "demo: done; $OUT/{report.json,range.png,trajectory.png,summary.txt}"
