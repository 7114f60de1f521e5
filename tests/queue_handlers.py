"""A trivial stage for queue tests: echoes the task name with the worker's pid."""
import os
import time

from firebim.v1 import stages_pb2

from firebim.runtime.stage import StageSpec


def _echo(msg: stages_pb2.SkippedInput, ctx) -> stages_pb2.SkippedInput:
    time.sleep(float(ctx.params.get("sleep_s", 0.0)))
    return stages_pb2.SkippedInput(name=msg.name, reason=str(os.getpid()))


SPEC = StageSpec("echo", stages_pb2.SkippedInput, stages_pb2.SkippedInput, _echo)
# The same stage declaring that a task of it taking over 2 s is stuck (StageSpec.task_timeout_s).
IMPATIENT_SPEC = StageSpec("echo", stages_pb2.SkippedInput, stages_pb2.SkippedInput, _echo, task_timeout_s=2.0)
