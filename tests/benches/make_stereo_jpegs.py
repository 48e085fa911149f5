#!/usr/bin/env python3
"""Bench input for pair_transport: real 640x480 JPEG stereo pairs.

Takes consecutive frames of opencv-doc's vtest.avi (768x576, people walking),
cuts a left and a right view from each frame 48 px apart (a stand-in for a
94 mm baseline at a few metres), scales both to 640x480 and writes them at
the given JPEG qualities as <out>/q<Q>/<NNN>_left.jpg and <NNN>_right.jpg.
Prints the JPEG sizes per quality.

    python3 -m venv /tmp/sf-jpeg-venv
    /tmp/sf-jpeg-venv/bin/pip install opencv-python-headless numpy
    /tmp/sf-jpeg-venv/bin/python tests/benches/make_stereo_jpegs.py target/bench-data
"""
import pathlib
import statistics
import sys

import cv2

VIDEO = "/usr/share/doc/opencv-doc/examples/data/vtest.avi"
PAIRS = 60
QUALITIES = (80, 90)
SHIFT_PX = 48


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    out = pathlib.Path(sys.argv[1])
    video = cv2.VideoCapture(VIDEO)
    if not video.isOpened():
        print(f"cannot open {VIDEO}: install opencv-doc (deploy/setup.sh)", file=sys.stderr)
        return 1
    sizes = {q: [] for q in QUALITIES}
    for index in range(PAIRS):
        ok, frame = video.read()
        if not ok:
            print(f"{VIDEO} ended after {index} frames", file=sys.stderr)
            return 1
        width = frame.shape[1]
        views = {
            "left": frame[:, : width - SHIFT_PX],
            "right": frame[:, SHIFT_PX:],
        }
        for quality in QUALITIES:
            folder = out / f"q{quality}"
            folder.mkdir(parents=True, exist_ok=True)
            for side, view in views.items():
                image = cv2.resize(view, (640, 480), interpolation=cv2.INTER_AREA)
                ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
                if not ok:
                    print("JPEG encoding failed", file=sys.stderr)
                    return 1
                (folder / f"{index:03}_{side}.jpg").write_bytes(jpeg.tobytes())
                sizes[quality].append(len(jpeg))
    for quality, values in sizes.items():
        pair = [a + b for a, b in zip(values[0::2], values[1::2])]
        print(
            f"q{quality}: {len(values)} JPEGs 640x480, bytes min {min(values)} "
            f"median {int(statistics.median(values))} max {max(values)}; "
            f"pair median {int(statistics.median(pair))} max {max(pair)}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
