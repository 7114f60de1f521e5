"""What a stage declares so the generic worker can run it."""
from __future__ import annotations

import dataclasses
import importlib
import logging
from typing import Any, Callable

from google.protobuf.message import Message


class StageInputError(ValueError):
    """The stage's input is bad for good (corrupt image, unknown class): fail, don't retry.

    The message must name the input."""


@dataclasses.dataclass
class StageContext:
    """What a stage function may use besides its input message."""
    store: Any                     # LocalBlobStore or BusBlobStore (get/put of BlobRef)
    params: dict                   # the `stage:` section of the service config
    log: logging.Logger
    progress: Callable[[float], None] = lambda _r: None   # report progress 0..1 of a long task
    work_dir: str = ".firebim/work"


@dataclasses.dataclass
class StageSpec:
    """A stage: its name, message types and the function from input to output."""
    name: str
    input_type: type[Message]
    output_type: type[Message]
    run: Callable[[Message, StageContext], Message]
    # Seconds one task may run before its worker is judged stuck (worker.task_timeout_s overrides).
    # A task of a frame or a face takes seconds; a task of a whole survey grows with it (SfM ~7 s
    # per frame here: a 20-minute walk at 3 fps is ~7 h), so those stages declare SURVEY_TASK_S.
    task_timeout_s: float = 3600.0
    # A stage whose tasks differ in size (reconstruct: a part of a few frames, or a survey's mapping) gives each
    # message its own limit instead.
    timeout_for: Callable[[Message], float] | None = None

    def timeout_s(self, msg: Message) -> float:
        """Seconds a task of `msg` may run before its worker is judged stuck."""
        return self.timeout_for(msg) if self.timeout_for is not None else self.task_timeout_s


SURVEY_TASK_S = 12 * 3600.0


def stage_spec(stage: str, handler: str | None = None) -> "StageSpec":
    """The StageSpec of a stage by name: `firebim.<stage>.service.SPEC`, or a handler `module:attr`
    (loaded by name, so the runtime never imports a stage)."""
    if handler:
        mod, _, attr = handler.partition(":")
        return getattr(importlib.import_module(mod), attr or "SPEC")
    return importlib.import_module(f"firebim.{stage.replace('-', '_')}.service").SPEC
