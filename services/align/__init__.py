"""Align stage: the reconstruction onto the IFC model, right after SfM (beside segmentation)."""
