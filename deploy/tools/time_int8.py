#!/usr/bin/env python3
"""Times the float and the int8 pose model on this CPU, interleaved.

Usage (after `SF_INT8=1 bash deploy/setup.sh` made the int8 file):

    .venv/bin/python deploy/tools/time_int8.py [--runs 40] [--batch 1|2]

Both models run in ONNX Runtime from .venv (the same library version the
server loads through models/onnxruntime.path), default session options, on
the same real image (test-data/bus.jpg stretched to the network input with
INTER_CUBIC, as the server feeds it). Runs alternate float / int8 after a
warm-up, so drift in the machine's load hits both alike; the median of each
and their ratio are printed with the load average before and after. Speed
only: docs/pose.md has the keypoint agreement (pose_int8_agreement).
"""

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]
FLOAT_MODEL = ROOT / "models" / "openpose-mobilenet-thin.onnx"
INT8_MODEL = ROOT / "models" / "openpose-mobilenet-thin-int8.onnx"
IMAGE = ROOT / "test-data" / "bus.jpg"
INPUT_W, INPUT_H = 432, 368


def load(path: Path) -> ort.InferenceSession:
    if not path.is_file():
        sys.exit(f"time_int8: {path} missing (SF_INT8=1 bash deploy/setup.sh makes the int8 file)")
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=40, help="timed runs of each model")
    parser.add_argument("--batch", type=int, choices=(1, 2), default=1, help="images per run")
    args = parser.parse_args()
    if not 1 <= args.runs <= 10_000:
        sys.exit("time_int8: --runs must be 1..10000")

    image = cv2.imread(str(IMAGE), cv2.IMREAD_COLOR)
    if image is None:
        sys.exit(f"time_int8: cannot read {IMAGE} (bash deploy/setup.sh fetches it)")
    resized = cv2.resize(image, (INPUT_W, INPUT_H), interpolation=cv2.INTER_CUBIC)
    batch = np.repeat(resized[np.newaxis].astype(np.float32), args.batch, axis=0)

    sessions = {"float": load(FLOAT_MODEL), "int8": load(INT8_MODEL)}
    names = {k: s.get_inputs()[0].name for k, s in sessions.items()}
    for key, session in sessions.items():
        for _ in range(3):
            session.run(None, {names[key]: batch})

    load_before = os.getloadavg()
    times = {key: [] for key in sessions}
    for _ in range(args.runs):
        for key, session in sessions.items():
            start = time.perf_counter()
            session.run(None, {names[key]: batch})
            times[key].append((time.perf_counter() - start) * 1e3)
    load_after = os.getloadavg()

    medians = {key: statistics.median(t) for key, t in times.items()}
    print(f"onnxruntime {ort.__version__}, {os.cpu_count()} CPUs, batch {args.batch} at {INPUT_W}x{INPUT_H}, {args.runs} runs each, interleaved")
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f}")
    for key in sessions:
        t = sorted(times[key])
        print(f"{key}: median {medians[key]:.1f} ms, p10 {t[len(t) // 10]:.1f}, p90 {t[(9 * len(t)) // 10]:.1f}")
    print(f"int8 / float time: {medians['int8'] / medians['float']:.2f}x")


if __name__ == "__main__":
    main()
