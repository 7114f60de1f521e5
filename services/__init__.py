"""firebim: 360° walk-through to a located inventory of firefighting assets in IFC.

`firebim.runtime` is the shared runtime (bus, queue, config, metrics, logs);
each other sub-package is one pipeline stage: a pure stage function (`stage.py`)
and a thin bus adapter (`service.py`).
"""
