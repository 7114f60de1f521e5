"""The benchmark world: synthetic 360° surveys from IFC models, with ground truth, and the evaluator."""
