#!/usr/bin/env python3
"""Int8 (QDQ) quantization of the OpenPose model with ONNX Runtime's own tools.

deploy/setup.sh runs this once after the float model exists:

    .venv/bin/python deploy/tools/quantize_pose.py \
        models/openpose-mobilenet-thin.onnx models/openpose-mobilenet-thin-int8.onnx

Calibration images are the ones setup already has (test-data/ and the
opencv-doc samples: messi5, basketball1/2 and frames of vtest.avi), letter-
boxed to the cameras' 4:3 and stretched to the network input with
INTER_CUBIC, raw BGR 0-255 NHWC: exactly what the server feeds the network.
Whether the result is good enough is not decided here: the Rust test
`pose_int8_agreement` (perception-server/tests/) and `perception-server bench`
decode both models' outputs into people and compare keypoints (PCK at 2 % of
the image size); see docs/pose.md for the measured settings and why.
"""

import argparse
import os
import sys
import tempfile

import cv2
import numpy as np
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

OPENCV_DATA = "/usr/share/doc/opencv-doc/examples/data"
INPUT_NAME = "image:0"


def letterbox_4_3(image):
    """Pads to 4:3 (the cameras' aspect) with grey, centred."""
    h, w = image.shape[:2]
    target_w = max(w, (h * 4 + 2) // 3)
    target_h = max(h, (w * 3 + 3) // 4)
    out = np.full((target_h, target_w, 3), 114, np.uint8)
    y0, x0 = (target_h - h) // 2, (target_w - w) // 2
    out[y0:y0 + h, x0:x0 + w] = image
    return out


def calibration_images(root, video_frames):
    """(name, BGR image) of every calibration source that exists."""
    paths = [
        os.path.join(root, "test-data", "bus.jpg"),
        os.path.join(root, "test-data", "zidane.jpg"),
        os.path.join(OPENCV_DATA, "messi5.jpg"),
        os.path.join(OPENCV_DATA, "basketball1.png"),
        os.path.join(OPENCV_DATA, "basketball2.png"),
    ]
    images = []
    for path in paths:
        image = cv2.imread(path, cv2.IMREAD_COLOR)
        if image is not None:
            images.append((os.path.basename(path), image))
    video = os.path.join(OPENCV_DATA, "vtest.avi")
    capture = cv2.VideoCapture(video)
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else 0
    if count > 0 and video_frames > 0:
        step = max(1, count // video_frames)
        for index in range(0, count, step)[:video_frames]:
            capture.set(cv2.CAP_PROP_POS_FRAMES, index)
            ok, frame = capture.read()
            if ok:
                images.append((f"vtest.avi#{index}", frame))
    capture.release()
    return images


def network_input(image, width, height):
    """What the server feeds: 4:3 frame stretched to the input, float BGR."""
    resized = cv2.resize(letterbox_4_3(image), (width, height), interpolation=cv2.INTER_CUBIC)
    return resized.astype(np.float32)[None]


class Reader(CalibrationDataReader):
    def __init__(self, tensors):
        self.tensors = iter(tensors)

    def get_next(self):
        tensor = next(self.tensors, None)
        return None if tensor is None else {INPUT_NAME: tensor}


def float_nodes(model_path, keep_float):
    """Names of the nodes whose name contains one of `keep_float`."""
    if not keep_float:
        return []
    import onnx

    model = onnx.load(model_path)
    return [n.name for n in model.graph.node if any(k in n.name for k in keep_float)]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("float_model")
    parser.add_argument("int8_model")
    parser.add_argument("--root", default=os.path.join(os.path.dirname(__file__), "..", ".."))
    parser.add_argument("--width", type=int, default=432)
    parser.add_argument("--height", type=int, default=368)
    parser.add_argument("--video-frames", type=int, default=24)
    parser.add_argument("--method", choices=["minmax", "entropy", "percentile"], default="percentile")
    parser.add_argument("--percentile", type=float, default=99.999)
    parser.add_argument("--activations", choices=["qint8", "quint8"], default="quint8")
    parser.add_argument("--symmetric-activations", action="store_true")
    parser.add_argument(
        "--no-reduce-range",
        action="store_true",
        help="8-bit weights (default 7: x86 CPUs without VNNI multiply u8 x s8 pairs into a "
        "saturating 16-bit sum, which 7-bit weights cannot overflow)",
    )
    parser.add_argument(
        "--keep-float",
        action="append",
        default=[],
        help="node-name substring left in float (repeatable), e.g. MConv_Stage6",
    )
    args = parser.parse_args()

    images = calibration_images(args.root, args.video_frames)
    if len(images) < 3:
        sys.exit(f"quantize_pose: only {len(images)} calibration images found; run deploy/setup.sh")
    tensors = [network_input(image, args.width, args.height) for _, image in images]
    method = {
        "minmax": CalibrationMethod.MinMax,
        "entropy": CalibrationMethod.Entropy,
        "percentile": CalibrationMethod.Percentile,
    }[args.method]
    extra = {
        "ActivationSymmetric": args.symmetric_activations,
        "WeightSymmetric": True,
    }
    if args.method == "percentile":
        extra["CalibPercentile"] = args.percentile
    excluded = float_nodes(args.float_model, args.keep_float)
    with tempfile.TemporaryDirectory() as tmp:
        prepared = os.path.join(tmp, "prepared.onnx")
        # Shape inference and graph clean-up first, as ONNX Runtime advises.
        quant_pre_process(args.float_model, prepared, skip_symbolic_shape=True)
        quantize_static(
            prepared,
            args.int8_model + ".tmp",
            Reader(tensors),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            weight_type=QuantType.QInt8,
            activation_type=QuantType.QInt8 if args.activations == "qint8" else QuantType.QUInt8,
            calibrate_method=method,
            nodes_to_exclude=excluded,
            reduce_range=not args.no_reduce_range,
            extra_options=extra,
        )
    os.replace(args.int8_model + ".tmp", args.int8_model)
    print(
        f"quantize_pose: {args.int8_model} from {len(images)} calibration images, "
        f"{args.method} calibration, {args.activations} activations"
        f"{' (symmetric)' if args.symmetric_activations else ''}, "
        f"{len(excluded)} nodes kept in float"
    )


if __name__ == "__main__":
    main()
