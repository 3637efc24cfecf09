"""The server-side detector: an ONNX model run by onnxruntime on the CPU.

``Detector`` loads the model once (load it once per process and share it: a session is
thread-safe and holds no per-call state here), recognises its output layout from its
shapes (``layouts.detect_layout``) unless told, and turns images into ``Detection2D``
lists: letterbox (``preprocess``), inference in batches, decoding (``decoders``),
class-wise NMS (``nms``) and boxes back to the original pixels (``letterbox``).
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.perception.classes import COCO80
from app.perception.decoders import (
    Candidates,
    decode_fastestdet,
    decode_yolov5,
    decode_yolov8,
    decode_yolox,
)
from app.perception.errors import ImageError, ModelError
from app.perception.images import Decoded, check_image, decode
from app.perception.layouts import INPUT_SPECS, InputSpec, Layout, detect_layout, parse_layout
from app.perception.letterbox import Placement, boxes_to_image, place
from app.perception.nms import batched_nms
from app.perception.preprocess import Source, fill_input

if TYPE_CHECKING:
    from app.settings import Settings

# the input size taken when the model's height or width is dynamic
DEFAULT_INPUT_HW = (640, 640)
# candidates past this many (best scores first) are not given to NMS
MAX_CANDIDATES = 10_000

_INPUT_TYPES = {"tensor(float)": np.float32, "tensor(float16)": np.float16}


@dataclass(frozen=True, slots=True)
class Detection2D:
    """A detected object: COCO ``label``, ``confidence`` in [0, 1], and ``bbox``
    ``(u_min, v_min, u_max, v_max)`` in the original image's pixels (inside the image)."""

    label: str
    confidence: float
    bbox: tuple[float, float, float, float]

    def as_manifest(self) -> dict[str, Any]:
        """The detection as a session manifest's 2D detection (CONTRACT.md)."""
        return {"label": self.label, "confidence": self.confidence, "bbox": list(self.bbox)}


@dataclass(frozen=True, slots=True)
class Batch:
    """Preprocessed images: the input tensor (B, 3, H, W) (B can exceed the number of
    images when the model's batch size is fixed: the rest is padding) and where each
    image went."""

    tensor: np.ndarray
    placements: tuple[Placement, ...]


_SHARED: dict[tuple[Any, ...], Detector] = {}
_SHARED_LOCK = threading.Lock()


def shared_detector(settings: Settings) -> Detector:
    """The process's detector for ``settings``' ``OBJMAP_DETECTOR_*`` values, loaded on
    first use (a tenth of a second to a second) and shared by every caller after it: a
    Detector is safe to use from several threads. ModelError as ``from_settings``; a
    failed load is not cached, and a model file replaced in place (a new modification
    time) is loaded anew."""
    path = settings.detector_model
    try:
        stamp = path.stat().st_mtime_ns if path is not None else None
    except OSError:
        stamp = None  # from_settings says what is wrong with it
    key = (path, stamp, settings.detector_threads, settings.detector_layout,
           settings.detector_batch_size, settings.detector_score_threshold,
           settings.detector_iou_threshold)
    with _SHARED_LOCK:
        detector = _SHARED.get(key)
        if detector is None:
            detector = _SHARED[key] = Detector.from_settings(settings)
        return detector


def _chunked(items: Iterable[Any], size: int) -> Iterator[tuple[int, list[Any]]]:
    """``(offset, chunk)``: the items ``size`` at a time, with the index of each chunk's
    first item."""
    iterator = iter(items)
    offset = 0
    while chunk := list(islice(iterator, size)):
        yield offset, chunk
        offset += len(chunk)


def _dim(value: object) -> int | None:
    """A static dimension of an onnxruntime shape, or None for a dynamic one."""
    return value if isinstance(value, int) and value > 0 else None


class Detector:
    """An ONNX COCO detector. ``detect`` takes BGR uint8 images, ``detect_encoded`` image
    files' bytes; both return, per image, its detections above ``score_threshold`` after
    class-wise NMS at ``iou_threshold``, best first.

    ``threads`` is onnxruntime's intra-op thread count (0: one per physical core); the
    decoding and letterboxing of the next batch run beside it on one helper thread, so
    ``threads`` = cores − 1 keeps every core busy without contention. ``batch_size``
    is how many images go into one run when the model's batch dimension is dynamic; a
    model with a fixed batch size B (the usual export, B = 1) is run B images at a time.
    ``layout`` (a ``Layout`` or its name; None or ``"auto"``: recognised from the shapes)
    and ``input_hw`` (used only when the model's input size is dynamic) override what
    the model says. Raises ModelError when the model cannot be used.
    """

    def __init__(self, model_path: str | Path, *, threads: int = 1, batch_size: int = 8,
                 layout: Layout | str | None = None, score_threshold: float = 0.35,
                 iou_threshold: float = 0.45, labels: Sequence[str] = COCO80,
                 input_hw: tuple[int, int] | None = None, max_detections: int = 300) -> None:
        path = Path(model_path)
        if not path.is_file():
            raise ModelError(f"detector model {path} does not exist or is not a file")
        import onnxruntime as ort  # here, not at the top: a server without a model never loads it

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3
        # no busy-waiting between operators: a spinning pool takes the cores that the
        # pipeline's helper thread and the rest of the service need
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            session = ort.InferenceSession(str(path), options,
                                           providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own classes, all of them Exception
            raise ModelError(f"detector model {path} cannot be loaded by onnxruntime: "
                             f"{exc}") from exc
        self.model_path: Path | None = path
        self.threads = threads
        self._setup(session, batch_size=batch_size, layout=layout,
                    score_threshold=score_threshold, iou_threshold=iou_threshold,
                    labels=labels, input_hw=input_hw, max_detections=max_detections)

    @classmethod
    def from_session(cls, session: Any, **options: Any) -> Detector:
        """A detector over an already built session (anything with onnxruntime's
        ``get_inputs``, ``get_outputs`` and ``run``), with ``__init__``'s options."""
        detector = cls.__new__(cls)
        detector.model_path = None
        detector.threads = options.pop("threads", 1)
        detector._setup(session, **options)
        return detector

    @classmethod
    def from_settings(cls, settings: Settings) -> Detector:
        """The detector of ``OBJMAP_DETECTOR_MODEL`` and its ``OBJMAP_DETECTOR_*`` settings;
        ModelError when no model is configured."""
        if settings.detector_model is None:
            raise ModelError("no detector configured: set OBJMAP_DETECTOR_MODEL to the path "
                             "of an ONNX model")
        return cls(settings.detector_model, threads=settings.detector_threads,
                   batch_size=settings.detector_batch_size, layout=settings.detector_layout,
                   score_threshold=settings.detector_score_threshold,
                   iou_threshold=settings.detector_iou_threshold)

    def _setup(self, session: Any, *, batch_size: int = 8, layout: Layout | str | None = None,
               score_threshold: float = 0.35, iou_threshold: float = 0.45,
               labels: Sequence[str] = COCO80, input_hw: tuple[int, int] | None = None,
               max_detections: int = 300) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        if not 0 < score_threshold < 1 or not 0 < iou_threshold <= 1:
            raise ValueError(f"thresholds must be in (0, 1): score {score_threshold}, "
                             f"IoU {iou_threshold}")
        self.session = session
        self.labels = tuple(labels)
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        self.max_detections = max_detections
        inputs = session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4 or _dim(inputs[0].shape[1]) not in (
                3, None) or inputs[0].type not in _INPUT_TYPES:
            got = [(i.name, i.shape, i.type) for i in inputs]
            raise ModelError(f"a detector takes one float image tensor (B, 3, H, W); this "
                             f"model takes {got}")
        self.input_name: str = inputs[0].name
        self.output_name: str = session.get_outputs()[0].name
        self._dtype = _INPUT_TYPES[inputs[0].type]
        batch, _, height, width = inputs[0].shape
        self.fixed_batch = _dim(batch)
        self.batch_size = self.fixed_batch or batch_size
        hw = (_dim(height), _dim(width))
        given = input_hw or DEFAULT_INPUT_HW
        self.input_hw = (hw[0] or given[0], hw[1] or given[1])
        probe = self._run(np.zeros((self.fixed_batch or 1, 3, *self.input_hw), self._dtype))
        self.output_shape = (1, *probe.shape[1:])
        named = parse_layout(layout)
        self.layout = named or detect_layout(self.input_hw, self.output_shape, len(self.labels))
        self.spec: InputSpec = INPUT_SPECS[self.layout]
        try:
            self.decode(probe[0])
        except ValueError as exc:
            raise ModelError(f"layout {self.layout.value} does not fit this model: {exc}"
                             ) from exc

    def __repr__(self) -> str:
        return (f"Detector({self.model_path}, layout={self.layout.value}, "
                f"input={self.input_hw[0]}×{self.input_hw[1]}, batch="
                f"{self.fixed_batch or f'dynamic ≤ {self.batch_size}'}, threads={self.threads})")

    # the pipeline ---------------------------------------------------------------------

    def detect(self, images: Sequence[np.ndarray]) -> list[list[Detection2D]]:
        """Detections of each BGR (H, W, 3) uint8 image, in the images' order."""
        return list(self.iter_detect(images))

    def detect_encoded(self, files: Sequence[bytes]) -> list[list[Detection2D]]:
        """Detections of each encoded image (JPEG, PNG, ...), in order; ImageError for one
        that does not decode."""
        return list(self.iter_detect(files))

    def iter_detect(self, sources: Iterable[bytes | np.ndarray]) -> Iterator[list[Detection2D]]:
        """Detections of each source (an encoded image's bytes, or a BGR uint8 array), in
        order, as a stream: sources are read ``batch_size`` at a time, so a long sequence
        of frames is processed with bounded memory.

        Overlapped: a helper thread decodes and letterboxes the next batch and decodes the
        outputs of the previous one (NMS included) while onnxruntime runs the current one;
        both release the GIL for most of their work. With ``threads`` below the number of
        cores this hides the pre- and post-processing behind inference.
        """
        chunks = _chunked(sources, self.batch_size)
        # two input buffers, taken in turn: one is being inferred while the helper fills
        # the other (a fresh 2 MB array per batch costs more in page faults than the fill)
        buffers = [self.input_buffer(), self.input_buffer()]
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="objmap-detect") as pool:
            pending_input: Future[Batch] | None = None
            first = next(chunks, None)
            if first is not None:
                pending_input = pool.submit(self._prepare, *first, buffers[0])
            pending_output: Future[list[list[Detection2D]]] | None = None
            turn = 0
            while pending_input is not None:
                batch = pending_input.result()
                following = next(chunks, None)
                turn ^= 1
                pending_input = None if following is None else pool.submit(
                    self._prepare, *following, buffers[turn])
                output = self.infer(batch)
                if pending_output is not None:
                    yield from pending_output.result()
                pending_output = pool.submit(self.postprocess, output, batch.placements)
            if pending_output is not None:
                yield from pending_output.result()

    def input_buffer(self) -> np.ndarray:
        """A zeroed input tensor of ``batch_size`` images, for ``preprocess(out=...)``."""
        return np.zeros((self.batch_size, 3, *self.input_hw), np.float32)

    def _prepare(self, offset: int, chunk: Sequence[bytes | np.ndarray], out: np.ndarray
                 ) -> Batch:
        images: list[Source] = []
        for index, source in enumerate(chunk, start=offset):
            if isinstance(source, bytes | bytearray | memoryview):
                try:
                    images.append(self.read_image(bytes(source)))
                except ImageError as exc:
                    raise ImageError(f"images[{index}]: {exc}", index=index) from exc
            else:
                images.append(check_image(source, f"images[{index}]", index=index))
        return self.preprocess(images, out)

    def read_image(self, data: bytes) -> Decoded:
        """An image file decoded as the pipeline does: a JPEG far larger than the model's
        input at a reduced scale (``images.decode``). ImageError if it does not decode."""
        return decode(data, shrink_to=self._resized_hw)

    def _resized_hw(self, image_hw: tuple[int, int]) -> tuple[int, int]:
        return place(image_hw, self.input_hw, self.spec.fit).resized_hw

    def preprocess(self, images: Sequence[Source], out: np.ndarray | None = None) -> Batch:
        """At most ``batch_size`` images (Pillow images in RGB, ``images.Decoded`` files,
        arrays in BGR) into one input tensor, written into ``out`` ((batch_size, 3, H, W)
        float32) when given."""
        if not 0 < len(images) <= self.batch_size:
            raise ValueError(f"a batch holds 1 to {self.batch_size} images, got {len(images)}")
        rows = self.fixed_batch or len(images)
        if out is None:
            tensor = np.zeros((rows, 3, *self.input_hw), np.float32)
        else:
            tensor = out[:rows]
            tensor[len(images):] = 0.0
        placements = tuple(fill_input(tensor[i], image, self.spec)
                           for i, image in enumerate(images))
        if self._dtype is not np.float32:
            tensor = tensor.astype(self._dtype)
        return Batch(tensor, placements)

    def infer(self, batch: Batch) -> np.ndarray:
        """The model's first output for the images of ``batch`` (padding rows dropped)."""
        return self._run(batch.tensor)[:len(batch.placements)]

    def _run(self, tensor: np.ndarray) -> np.ndarray:
        try:
            outputs = self.session.run([self.output_name], {self.input_name: tensor})
        except Exception as exc:  # onnxruntime's own classes; a broken model, not the input
            raise ModelError(f"detector inference failed on an input of {tensor.shape}: "
                             f"{exc}") from exc
        return np.asarray(outputs[0])

    def postprocess(self, output: np.ndarray, placements: Sequence[Placement]
                    ) -> list[list[Detection2D]]:
        """Raw outputs (one per image) to detections in each image's pixels."""
        return [self._detections(self.decode(output[i]), placement)
                for i, placement in enumerate(placements)]

    def decode(self, output: np.ndarray) -> Candidates:
        """One image's raw output to candidates in input pixels (before NMS)."""
        n = len(self.labels)
        threshold = self.score_threshold
        if self.layout is Layout.YOLOX:
            return decode_yolox(output, self.input_hw, n, threshold)
        if self.layout is Layout.YOLOV5:
            return decode_yolov5(output, n, threshold)
        if self.layout is Layout.YOLOV8:
            return decode_yolov8(output, n, threshold)
        return decode_fastestdet(output, self.input_hw, n, threshold)

    def _detections(self, candidates: Candidates, placement: Placement) -> list[Detection2D]:
        if len(candidates) > MAX_CANDIDATES:
            candidates = candidates.take(np.argsort(-candidates.scores)[:MAX_CANDIDATES])
        kept = batched_nms(candidates.boxes, candidates.scores, candidates.class_ids,
                           self.iou_threshold)[:self.max_detections]
        boxes = boxes_to_image(candidates.boxes[kept], placement)
        scores = candidates.scores[kept]
        ids = candidates.class_ids[kept]
        visible = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        confidences = np.clip(scores, 0.0, 1.0)
        return [Detection2D(self.labels[int(c)], float(s), (float(b[0]), float(b[1]),
                                                            float(b[2]), float(b[3])))
                for b, s, c, ok in zip(boxes, confidences, ids, visible, strict=True) if ok]
