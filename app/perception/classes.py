"""The 80 COCO detection classes, in the order of the models' class outputs.

``DARKNET_COCO80`` is the class list shipped with YOLOX-ONNX samples and FastestDet
(``coco.names``), which uses the Darknet/VOC spellings (``diningtable``, ``tvmonitor``,
``sofa``, ...); ``COCO80`` is the same list normalised to COCO names with
``app.domain.labels.normalise_label``, the vocabulary of the map.
"""

from __future__ import annotations

from app.domain.labels import normalise_label

DARKNET_COCO80: tuple[str, ...] = (
    "person", "bicycle", "car", "motorbike", "aeroplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat",
    "dog", "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack",
    "umbrella", "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball",
    "kite", "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket",
    "bottle", "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple",
    "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair",
    "sofa", "pottedplant", "bed", "diningtable", "toilet", "tvmonitor", "laptop", "mouse",
    "remote", "keyboard", "cell phone", "microwave", "oven", "toaster", "sink",
    "refrigerator", "book", "clock", "vase", "scissors", "teddy bear", "hair drier",
    "toothbrush",
)

COCO80: tuple[str, ...] = tuple(normalise_label(name) for name in DARKNET_COCO80)
