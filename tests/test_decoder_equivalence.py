"""firebim's YOLO-seg decoder gives Ultralytics' own predictions on the bundled model (recorded fixture)."""
from __future__ import annotations

import pathlib

import cv2
import numpy as np
import pytest

from firebim.segment.service import DEFAULT_MODEL
from firebim.segment.stage import SegmentModel, SegmentParams

FIXTURE = pathlib.Path(__file__).parent / "fixtures" / "decoder_fixture.npz"


def box_iou(a, b):
    x1, y1 = np.maximum(a[0], b[0]), np.maximum(a[1], b[1])
    x2, y2 = np.minimum(a[2], b[2]), np.minimum(a[3], b[3])
    inter = max(x2 - x1, 0) * max(y2 - y1, 0)
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


@pytest.mark.skipif(not FIXTURE.exists() or not pathlib.Path(DEFAULT_MODEL).exists(), reason="no fixture/model")
def test_decoder_matches_ultralytics():
    fx = np.load(FIXTURE)
    model = SegmentModel(DEFAULT_MODEL, SegmentParams(score_threshold=0.25))
    total = 0
    worst = {"box_iou": 1.0, "mask_iou": 1.0, "score_diff": 0.0}
    for i in range(int(fx["n_faces"])):
        img = cv2.imdecode(fx[f"face{i}_jpeg"], cv2.IMREAD_COLOR)
        ours = model.detect(img)
        boxes, cls, conf = fx[f"face{i}_boxes"], fx[f"face{i}_cls"], fx[f"face{i}_conf"]
        shape = tuple(fx[f"face{i}_shape"])
        masks = np.unpackbits(fx[f"face{i}_masks"], axis=-1)[..., :shape[2]].astype(bool) if shape[0] else []
        assert len(ours) == len(boxes), (i, len(ours), len(boxes))
        for b, c, s, m in zip(boxes, cls, conf, masks):
            j = max(range(len(ours)), key=lambda k: box_iou(ours[k][2], b))
            oc, os_, ob, om = ours[j]
            inter, union = (om & m).sum(), (om | m).sum()
            worst["box_iou"] = min(worst["box_iou"], box_iou(ob, b))
            worst["mask_iou"] = min(worst["mask_iou"], inter / max(union, 1))
            worst["score_diff"] = max(worst["score_diff"], abs(os_ - s))
            assert box_iou(ob, b) >= 0.99
            assert oc == c and abs(os_ - s) < 1e-3
            assert inter / max(union, 1) >= 0.98
            total += 1
    print(f"{total} detections matched Ultralytics; worst: {worst}")
    assert total > 0
