"""Label aliases are normalised to COCO names."""

from __future__ import annotations

import pytest

from app.domain.labels import normalise_label


@pytest.mark.parametrize(
    ("raw", "coco"),
    [("diningtable", "dining table"), ("tvmonitor", "tv"), ("sofa", "couch"),
     ("pottedplant", "potted plant"), ("cellphone", "cell phone"), ("  Cup ", "cup"),
     ("dining_table", "dining table"), ("Cell-Phone", "cell phone"), ("motorbike", "motorcycle"),
     ("toaster", "toaster")],
)
def test_aliases(raw: str, coco: str) -> None:
    assert normalise_label(raw) == coco
