"""Label normalisation: detector vocabularies (Darknet/VOC, COCO variants) to COCO names."""

from __future__ import annotations

import re
from functools import lru_cache

UNKNOWN_LABEL = "unknown"

ALIASES: dict[str, str] = {
    "diningtable": "dining table",
    "dining_table": "dining table",
    "table": "dining table",
    "tvmonitor": "tv",
    "tv monitor": "tv",
    "television": "tv",
    "monitor": "tv",
    "sofa": "couch",
    "pottedplant": "potted plant",
    "plant": "potted plant",
    "motorbike": "motorcycle",
    "aeroplane": "airplane",
    "cellphone": "cell phone",
    "mobile phone": "cell phone",
    "phone": "cell phone",
    "fridge": "refrigerator",
    "remote control": "remote",
    "hand bag": "handbag",
    "wineglass": "wine glass",
    "hairdryer": "hair drier",
    "hair dryer": "hair drier",
    "teddybear": "teddy bear",
    "sportsball": "sports ball",
    "firehydrant": "fire hydrant",
    "stopsign": "stop sign",
    "parkingmeter": "parking meter",
    "baseballbat": "baseball bat",
    "baseballglove": "baseball glove",
    "tennisracket": "tennis racket",
    "hotdog": "hot dog",
    "trafficlight": "traffic light",
    "laptop computer": "laptop",
}

_SEPARATORS = re.compile(r"[\s_\-]+")


@lru_cache(maxsize=4096)
def normalise_label(label: str) -> str:
    """The canonical COCO name for ``label``: lower case, single spaces, aliases resolved."""
    cleaned = _SEPARATORS.sub(" ", label.strip().lower())
    return ALIASES.get(cleaned, ALIASES.get(cleaned.replace(" ", ""), cleaned))
