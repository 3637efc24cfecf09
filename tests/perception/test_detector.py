"""The detector end to end (app/perception/detector.py).

With the two real COCO models of ../shared/data/real/models (YOLOX-nano, FastestDet),
reached through OBJMAP_DETECTOR_MODEL's setting, each loaded once for the module; the
tests skip, saying so, when ../shared is absent. YOLOv5 and YOLOv8, of which no model file
is here, run through the same pipeline over a stand-in session that checks the input it
gets and answers with a synthetic output tensor.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from pydantic import ValidationError

from app.domain.labels import normalise_label
from app.manifest import DetectionModel
from app.perception.classes import COCO80
from app.perception.detector import Detection2D, Detector, shared_detector
from app.perception.errors import ImageError, ModelError
from app.perception.images import decode_image
from app.perception.layouts import Layout
from app.perception.nms import box_iou
from app.settings import Settings
from tests.conftest import shared_data

SAMPLE = ("real", "models", "coco_sample_image_from_FastestDet_repo.jpg")
KITCHEN = ("real", "rgbd_7scenes_redkitchen")

# Measured once on the COCO sample (500 × 335, four people and four frisbees) with the
# default thresholds (score 0.35, IoU 0.45): label, confidence, box in image pixels.
GOLDEN = {
    "yolox_nano.onnx": [
        ("person", 0.901, (41.2, 61.7, 189.4, 303.5)),
        ("frisbee", 0.873, (250.4, 165.4, 295.8, 205.6)),
        ("person", 0.838, (289.4, 141.9, 484.3, 302.5)),
        ("frisbee", 0.801, (91.1, 152.1, 137.4, 193.2)),
        ("frisbee", 0.800, (183.4, 198.9, 217.5, 231.9)),
        ("frisbee", 0.798, (216.0, 186.6, 248.9, 219.1)),
        ("person", 0.651, (233.1, 134.3, 312.0, 282.2)),
        ("person", 0.456, (166.0, 137.7, 249.8, 253.5)),
    ],
    "FastestDet.onnx": [
        ("person", 0.901, (40.5, 62.6, 178.1, 294.2)),
        ("person", 0.894, (288.9, 141.9, 482.5, 297.0)),
        ("person", 0.806, (159.2, 136.2, 255.9, 265.5)),
        ("person", 0.780, (231.1, 138.8, 322.6, 277.3)),
        ("sports ball", 0.532, (273.9, 253.4, 296.8, 285.8)),
        ("person", 0.519, (242.8, 136.2, 295.3, 248.0)),
        ("frisbee", 0.389, (411.0, 260.0, 495.3, 294.8)),
        ("baseball glove", 0.364, (232.6, 135.7, 268.5, 170.7)),
    ],
}
# Near the score threshold a detection may come or go with the last bits of a float (an
# other CPU, another onnxruntime): the golden lists bind above this score.
FIRM = 0.45


def _settings(model: str, **values: Any) -> Settings:
    return Settings(detector_model=shared_data("real", "models", model), **values)


@pytest.fixture(scope="module")
def yolox() -> Detector:
    return Detector.from_settings(_settings("yolox_nano.onnx"))


@pytest.fixture(scope="module")
def fastestdet() -> Detector:
    return Detector.from_settings(_settings("FastestDet.onnx"))


@pytest.fixture(scope="module")
def sample() -> bytes:
    return shared_data(*SAMPLE).read_bytes()


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return float(box_iou(np.array([a]), np.array([b]))[0, 0])


def _match(expected: list[tuple[str, float, tuple[float, ...]]], found: list[Detection2D]
           ) -> tuple[list[tuple[int, Detection2D | None, float]], list[Detection2D]]:
    """Each expected detection with the same-label detection of best IoU (each used once),
    and the detections left over."""
    left = list(found)
    pairs: list[tuple[int, Detection2D | None, float]] = []
    for i, (label, _, box) in enumerate(expected):
        same = [d for d in left if d.label == label]
        best = max(same, key=lambda d: _iou(d.bbox, box), default=None)
        if best is not None:
            left.remove(best)
        pairs.append((i, best, 0.0 if best is None else _iou(best.bbox, box)))
    return pairs, left


# -- the real models ----------------------------------------------------------------------


def test_layouts_and_inputs_are_recognised_from_the_models(yolox: Detector,
                                                           fastestdet: Detector) -> None:
    assert (yolox.layout, yolox.input_hw, yolox.fixed_batch) == (Layout.YOLOX, (416, 416), 1)
    assert yolox.output_shape == (1, 3549, 85)
    assert (fastestdet.layout, fastestdet.input_hw) == (Layout.FASTESTDET, (352, 352))
    assert fastestdet.output_shape == (1, 85, 22, 22)
    assert yolox.labels == COCO80 and "dining table" in yolox.labels
    assert "layout=yolox" in repr(yolox)


@pytest.mark.parametrize("model", sorted(GOLDEN))
def test_coco_sample_gives_the_golden_detections(model: str, yolox: Detector,
                                                 fastestdet: Detector, sample: bytes) -> None:
    detector = yolox if model == "yolox_nano.onnx" else fastestdet
    [found] = detector.detect_encoded([sample])
    for d in found:
        assert d.label in COCO80
        assert 0 <= d.bbox[0] < d.bbox[2] <= 500 and 0 <= d.bbox[1] < d.bbox[3] <= 335
        assert detector.score_threshold < d.confidence <= 1
    assert [d.confidence for d in found] == sorted((d.confidence for d in found),
                                                   reverse=True)
    pairs, extra = _match(GOLDEN[model], found)
    for i, d, iou in pairs:
        confidence = GOLDEN[model][i][1]
        if confidence < FIRM and d is None:
            continue
        assert d is not None, f"{model}: golden {GOLDEN[model][i]} not found in {found}"
        assert iou > 0.9, f"{model}: {d} against golden {GOLDEN[model][i]}"
        assert d.confidence == pytest.approx(confidence, abs=0.03)
    assert all(d.confidence < FIRM for d in extra), f"{model}: unexpected {extra}"


def test_kitchen_frames_agree_with_the_shipped_yolox_detections(yolox: Detector) -> None:
    """The 100 frames against detections_yolox_nano.json (made with OpenCV's pipeline):
    same labels (Darknet names normalised), matched boxes at IoU > 0.8."""
    folder = shared_data(*KITCHEN)
    shipped = json.loads((folder / "detections_yolox_nano.json").read_text())
    assert (shipped["score_threshold"], shipped["nms_iou"]) == (yolox.score_threshold,
                                                                yolox.iou_threshold)
    names = sorted(shipped["frames"])
    assert len(names) == 100
    found = yolox.detect_encoded([(folder / f"{name}.color.jpg").read_bytes()
                                  for name in names])
    total = matched = 0
    for name, detections in zip(names, found, strict=True):
        expected = [(normalise_label(d["label"]), d["score"], tuple(d["bbox_xyxy"]))
                    for d in shipped["frames"][name]]
        pairs, extra = _match(expected, detections)
        for i, d, iou in pairs:
            total += 1
            score = expected[i][1]
            if d is not None and iou > 0.8:
                matched += 1
                assert d.confidence == pytest.approx(score, abs=0.05), (name, d, expected[i])
            else:  # only a borderline detection may be lost or swapped for its neighbour
                assert score < FIRM, (name, expected[i], d, iou)
        assert all(d.confidence < FIRM for d in extra), (name, extra)
    assert total == 347
    assert matched >= 0.98 * total, f"{matched} of {total} shipped detections matched"


def test_bgr_arrays_and_encoded_files_give_the_same_detections(yolox: Detector,
                                                               sample: bytes) -> None:
    assert yolox.detect([decode_image(sample)]) == yolox.detect_encoded([sample])


def test_streaming_gives_the_same_detections_in_order(yolox: Detector, sample: bytes) -> None:
    kitchen = shared_data(*KITCHEN, "frame-000000.color.jpg").read_bytes()
    frames = [sample, kitchen, sample]
    streamed = list(yolox.iter_detect(iter(frames)))
    assert streamed == yolox.detect_encoded(frames)
    assert streamed[0] == streamed[2] != streamed[1]
    assert yolox.detect_encoded([]) == []


def test_a_large_frame_decoded_at_half_scale_gives_the_same_boxes(yolox: Detector,
                                                                  sample: bytes) -> None:
    """The COCO sample upscaled 2× (1000 × 670): its JPEG is decoded at 1/2 for the
    416 × 416 input, and the boxes come back in the large frame's pixels."""
    large = Image.open(io.BytesIO(sample)).resize((1000, 670), Image.Resampling.BICUBIC)
    buffer = io.BytesIO()
    large.save(buffer, format="JPEG", quality=95)
    assert yolox.read_image(buffer.getvalue()).image.size == (500, 335)
    [found] = yolox.detect_encoded([buffer.getvalue()])
    [original] = yolox.detect_encoded([sample])
    doubled = [(d.label, d.confidence, tuple(2 * x for x in d.bbox)) for d in original]
    pairs, extra = _match(doubled, found)
    for i, d, iou in pairs:
        if doubled[i][1] >= FIRM:
            assert d is not None and iou > 0.85, (doubled[i], d)
            assert d.confidence == pytest.approx(doubled[i][1], abs=0.1)
    assert all(d.confidence < FIRM for d in extra), extra


def test_a_corrupt_frame_names_its_index(yolox: Detector, sample: bytes) -> None:
    with pytest.raises(ImageError, match=r"images\[2\]: not a decodable image") as info:
        yolox.detect_encoded([sample, sample, b"\xff\xd8 not a jpeg"])
    assert info.value.index == 2
    with pytest.raises(ImageError, match=r"images\[0\] must be an \(H, W, 3\) uint8"):
        yolox.detect([np.zeros((10, 10), np.uint8)])


def test_detections_are_manifest_detections(yolox: Detector, sample: bytes) -> None:
    [found] = yolox.detect_encoded([sample])
    for d in found:
        DetectionModel.model_validate(d.as_manifest())
        assert d.as_manifest()["bbox"] == list(d.bbox)


def test_a_forced_layout_must_fit_the_model() -> None:
    path = shared_data("real", "models", "yolox_nano.onnx")
    assert Detector(path, layout="yolox").layout is Layout.YOLOX
    with pytest.raises(ModelError, match="layout fastestdet does not fit this model"):
        Detector(path, layout="fastestdet")
    with pytest.raises(ModelError, match="layout yolov8 does not fit"):
        Detector.from_settings(_settings("yolox_nano.onnx", detector_layout="yolov8"))


def test_thread_and_threshold_settings_reach_the_detector() -> None:
    detector = Detector.from_settings(_settings(
        "FastestDet.onnx", detector_threads=1, detector_score_threshold=0.6,
        detector_iou_threshold=0.3, detector_batch_size=3))
    assert (detector.threads, detector.score_threshold, detector.iou_threshold) == (1, 0.6, 0.3)
    assert detector.batch_size == 1  # the model's batch dimension is fixed at 1


def test_the_shared_detector_is_loaded_once_per_configuration(tmp_path: Path) -> None:
    model = tmp_path / "model.onnx"
    model.write_bytes(shared_data("real", "models", "FastestDet.onnx").read_bytes())
    settings = Settings(detector_model=model)
    first = shared_detector(settings)
    assert shared_detector(Settings(detector_model=model)) is first
    other = shared_detector(Settings(detector_model=model, detector_score_threshold=0.5))
    assert other is not first and other.score_threshold == 0.5
    os.utime(model, ns=(1, 1))  # the file replaced in place
    assert shared_detector(settings) is not first
    model.write_bytes(b"broken")
    with pytest.raises(ModelError, match="cannot be loaded"):
        shared_detector(settings)
    with pytest.raises(ModelError, match="OBJMAP_DETECTOR_MODEL"):
        shared_detector(Settings(detector_model=None))


# -- unusable models ----------------------------------------------------------------------


def test_missing_and_invalid_model_files_are_model_errors(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="does not exist"):
        Detector(tmp_path / "nowhere.onnx")
    with pytest.raises(ModelError, match="is not a file"):
        Detector(tmp_path)
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"\x00\x01 not a protobuf" * 100)
    with pytest.raises(ModelError, match="cannot be loaded by onnxruntime"):
        Detector(garbage)
    with pytest.raises(ModelError, match="set OBJMAP_DETECTOR_MODEL"):
        Detector.from_settings(Settings(detector_model=None))


def test_settings_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OBJMAP_DETECTOR_MODEL", "/models/yolox_nano.onnx")
    monkeypatch.setenv("OBJMAP_DETECTOR_THREADS", "2")
    monkeypatch.setenv("OBJMAP_DETECTOR_LAYOUT", "yolov8")
    settings = Settings()
    assert settings.detector_model == Path("/models/yolox_nano.onnx")
    assert (settings.detector_threads, settings.detector_layout) == (2, "yolov8")
    monkeypatch.setenv("OBJMAP_DETECTOR_LAYOUT", "ssd")
    with pytest.raises(ValidationError, match="detector_layout"):
        Settings()


# -- batching, over the real YOLOX session --------------------------------------------------


@dataclass
class _Arg:
    name: str
    shape: list[Any]
    type: str = "tensor(float)"


class _Rebatching:
    """The real YOLOX session presented with another batch dimension: ``batch`` (an int,
    or a name for a dynamic one). Records the batch of every run."""

    def __init__(self, session: Any, batch: int | str) -> None:
        self.session = session
        self.batch = batch
        self.runs: list[int] = []

    def get_inputs(self) -> list[_Arg]:
        return [_Arg("images", [self.batch, 3, 416, 416])]

    def get_outputs(self) -> list[_Arg]:
        return [_Arg("output", [self.batch, 3549, 85])]

    def run(self, names: list[str], feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        tensor = feeds["images"]
        if isinstance(self.batch, int):
            assert len(tensor) == self.batch
        self.runs.append(len(tensor))
        outs = [self.session.run(names, {"images": tensor[i:i + 1]})[0]
                for i in range(len(tensor))]
        return [np.concatenate(outs)]


@pytest.fixture(scope="module")
def five(yolox: Detector, sample: bytes) -> tuple[list[bytes], list[list[Detection2D]]]:
    """Five frames and their detections one at a time."""
    folder = shared_data(*KITCHEN)
    frames = [sample] + [(folder / f"frame-{i:06d}.color.jpg").read_bytes()
                         for i in (0, 100, 200, 300)]
    return frames, yolox.detect_encoded(frames)


def test_a_dynamic_batch_is_stacked(
        yolox: Detector, five: tuple[list[bytes], list[list[Detection2D]]]) -> None:
    frames, one_by_one = five
    stand_in = _Rebatching(yolox.session, "batch")
    batched = Detector.from_session(stand_in, batch_size=2)
    assert batched.fixed_batch is None and batched.batch_size == 2
    assert batched.detect_encoded(frames) == one_by_one
    assert stand_in.runs == [1, 2, 2, 1]  # the probe at load, then 2 + 2 + 1


def test_a_fixed_batch_is_padded(
        yolox: Detector, five: tuple[list[bytes], list[list[Detection2D]]]) -> None:
    frames, one_by_one = five
    stand_in = _Rebatching(yolox.session, 3)
    batched = Detector.from_session(stand_in, batch_size=8)
    assert batched.batch_size == 3
    assert batched.detect_encoded(frames) == one_by_one
    assert stand_in.runs == [3, 3, 3]  # the probe, then 3 + 2 and a row of padding


# -- YOLOv5 and YOLOv8, through a synthetic session ------------------------------------------


class _Synthetic:
    """A stand-in YOLOv5/YOLOv8 export (640 × 640, RGB/255, centred letterbox): checks the
    input and answers with one detection of ``class_id`` at ``box_input`` (input pixels)."""

    def __init__(self, layout: Layout, box_input: tuple[float, float, float, float],
                 class_id: int) -> None:
        self.layout = layout
        self.box = box_input
        self.class_id = class_id
        self.inputs: list[np.ndarray] = []

    def get_inputs(self) -> list[_Arg]:
        return [_Arg("images", [1, 3, 640, 640])]

    def get_outputs(self) -> list[_Arg]:
        return [_Arg("output0", [1, 84, 8400] if self.layout is Layout.YOLOV8
                     else [1, 25200, 85])]

    def run(self, names: list[str], feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        self.inputs.append(feeds["images"])
        u0, v0, u1, v1 = self.box
        xywh = [(u0 + u1) / 2, (v0 + v1) / 2, u1 - u0, v1 - v0]
        if self.layout is Layout.YOLOV8:
            out = np.zeros((1, 84, 8400), np.float32)
            out[0, :4, 1234] = xywh
            out[0, 4 + self.class_id, 1234] = 0.9
        else:
            out = np.zeros((1, 25200, 85), np.float32)
            out[0, 4321, :4] = xywh
            out[0, 4321, 4] = 0.95
            out[0, 4321, 5 + self.class_id] = 0.8
        return [out]


@pytest.mark.parametrize("layout", [Layout.YOLOV5, Layout.YOLOV8])
def test_yolov5_and_yolov8_exports_end_to_end(layout: Layout) -> None:
    # a 640 × 480 frame: 80 px bands above and below in the 640 × 640 input
    frame = np.zeros((480, 640, 3), np.uint8)
    frame[..., 2] = 255  # red, in BGR
    session = _Synthetic(layout, (100.0, 180.0, 300.0, 380.0), COCO80.index("cup"))
    detector = Detector.from_session(session)
    assert detector.layout is layout
    [[cup]] = detector.detect([frame])
    tensor = session.inputs[-1]
    assert tensor.shape == (1, 3, 640, 640)
    np.testing.assert_allclose(tensor[0, :, :80], 114 / 255)  # the band above
    np.testing.assert_allclose(tensor[0, :, 560:], 114 / 255)  # and below
    np.testing.assert_allclose(tensor[0, 0, 80:560], 1.0)  # red first: RGB
    np.testing.assert_allclose(tensor[0, 1:, 80:560], 0.0)
    assert cup.label == "cup"
    assert cup.confidence == pytest.approx(0.9 if layout is Layout.YOLOV8 else 0.76)
    assert cup.bbox == pytest.approx((100.0, 100.0, 300.0, 300.0))
