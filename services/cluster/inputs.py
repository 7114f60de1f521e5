"""The cluster stage's task: the project stage's input with the reconstruction it refined (its result); one per
survey (the coordinator's DAG; pure)."""
from __future__ import annotations

from firebim.v1 import stages_pb2


def input(project: stages_pb2.LocaliseInput, refined: stages_pb2.Reconstruction) -> stages_pb2.LocaliseInput:
    out = stages_pb2.LocaliseInput()
    out.CopyFrom(project)
    out.reconstruction.CopyFrom(refined)
    return out
