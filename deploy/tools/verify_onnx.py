#!/usr/bin/env python3
"""Checks that an ONNX file is the OpenPose mobilenet-thin network the Rust
side expects, by loading it in ONNX Runtime and running it once.

Signature: one input `image:0`, rank 4 (NHWC), float; one output
`Openpose/concat_stage7:0` whose last axis has 57 channels (19 heatmaps +
38 PAF). A dummy 1x368x432x3 image must give a finite [1, 46, 54, 57]
output (stride 8). Exit status 0 when all holds, 1 with one line saying
what is wrong otherwise.

Usage: verify_onnx.py MODEL.onnx
"""

import sys

import numpy as np
import onnxruntime as ort

INPUT_NAME = "image:0"
OUTPUT_NAME = "Openpose/concat_stage7:0"
CHANNELS = 57
DUMMY_SHAPE = (1, 368, 432, 3)
EXPECTED_OUTPUT_SHAPE = [1, 46, 54, 57]


def check(path: str) -> str | None:
    """Returns None when the model fits, else what is wrong."""
    try:
        session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    except Exception as error:  # ORT raises several unrelated types here.
        return f"cannot load: {error}"
    inputs = session.get_inputs()
    outputs = session.get_outputs()
    if [i.name for i in inputs] != [INPUT_NAME]:
        return f"inputs are {[i.name for i in inputs]}, expected [{INPUT_NAME!r}]"
    if [o.name for o in outputs] != [OUTPUT_NAME]:
        return f"outputs are {[o.name for o in outputs]}, expected [{OUTPUT_NAME!r}]"
    image = inputs[0]
    if len(image.shape) != 4 or image.type != "tensor(float)":
        return f"input {INPUT_NAME} is {image.type} {image.shape}, expected rank-4 float"
    out = outputs[0]
    if len(out.shape) != 4 or out.shape[-1] != CHANNELS:
        return f"output {OUTPUT_NAME} has shape {out.shape}, expected 4 axes and {CHANNELS} channels last"
    # Any image works for the shape check; a fixed ramp keeps runs repeatable.
    dummy = np.linspace(0.0, 255.0, num=int(np.prod(DUMMY_SHAPE)), dtype=np.float32)
    (result,) = session.run([OUTPUT_NAME], {INPUT_NAME: dummy.reshape(DUMMY_SHAPE)})
    if list(result.shape) != EXPECTED_OUTPUT_SHAPE:
        return f"dummy {list(DUMMY_SHAPE)} gave {list(result.shape)}, expected {EXPECTED_OUTPUT_SHAPE}"
    if not np.isfinite(result).all():
        return "dummy run gave non-finite values"
    return None


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    problem = check(sys.argv[1])
    if problem is not None:
        print(f"{sys.argv[1]}: {problem}", file=sys.stderr)
        return 1
    print(f"{sys.argv[1]}: ok ({INPUT_NAME} -> {OUTPUT_NAME} {EXPECTED_OUTPUT_SHAPE}, onnxruntime {ort.__version__})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
