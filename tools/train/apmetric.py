"""Average precision as COCO computes it (101 recall points), numpy only: shared by the verifier's training
(tools/train/verifier.py, in the training environment) and tools/ap_by_size.py (the runtime's environment, no
PyTorch)."""
from __future__ import annotations

import numpy as np


def ap101(scores: np.ndarray, tp: np.ndarray, n_gt: int) -> float:
    """AP of detections (`scores`, and whether each is a true positive) against `n_gt` instances: the precision
    envelope at 101 evenly spaced recalls, averaged; NaN without instances, 0 without detections."""
    if not n_gt:
        return float("nan")
    if not len(tp):
        return 0.0
    order = np.argsort(-np.asarray(scores), kind="stable")
    ctp = np.cumsum(np.asarray(tp, bool)[order])
    recall = ctp / n_gt
    prec = np.maximum.accumulate((ctp / np.arange(1, len(ctp) + 1))[::-1])[::-1]
    k = np.searchsorted(recall, np.linspace(0, 1, 101), side="left")
    return float(np.where(k < len(prec), prec[np.minimum(k, len(prec) - 1)], 0.0).sum() / 101)
