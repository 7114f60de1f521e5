"""The one place that owns Zenoh key expressions (``firebim/v1/...``).

No service formats key strings itself; it asks this module.
"""
from __future__ import annotations

ROOT = "firebim/v1"

STAGES: tuple[str, ...] = ("ingest", "split", "segment", "merge", "reconstruct", "align",
                           "project", "cluster", "bim-writer")


def _seg(s: str) -> str:
    if not s or any(c in s for c in "/*$?#"):
        raise ValueError(f"invalid key segment {s!r}")
    return s


def queue_pull(stage: str) -> str:
    """Queryable where workers of `stage` pull leased tasks."""
    return f"{ROOT}/queue/pull/{_seg(stage)}"


def queue_ack(stage: str) -> str:
    """Queryable where workers of `stage` confirm tasks."""
    return f"{ROOT}/queue/ack/{_seg(stage)}"


def queue_renew(stage: str) -> str:
    """Queryable where workers extend leases."""
    return f"{ROOT}/queue/renew/{_seg(stage)}"


def queue_enqueue(stage: str) -> str:
    """Queryable that accepts raw tasks for a stage (operators, tests)."""
    return f"{ROOT}/queue/enqueue/{_seg(stage)}"


def queue_result(task_id: str) -> str:
    """Queryable answering the recorded result of a task."""
    return f"{ROOT}/queue/result/{_seg(task_id)}"


QUEUE_RESULT_ALL = f"{ROOT}/queue/result/*"
QUEUE_PULL_ALL = f"{ROOT}/queue/pull/*"
QUEUE_ACK_ALL = f"{ROOT}/queue/ack/*"
QUEUE_RENEW_ALL = f"{ROOT}/queue/renew/*"
QUEUE_ENQUEUE_ALL = f"{ROOT}/queue/enqueue/*"


def worker_token(stage: str, worker_id: str) -> str:
    """Liveliness token of a worker."""
    return f"{ROOT}/workers/{_seg(stage)}/{_seg(worker_id)}"


WORKERS_ALL = f"{ROOT}/workers/**"


def parse_worker_token(key: str) -> tuple[str, str]:
    parts = str(key).split("/")
    return parts[-2], parts[-1]


def blob_get(sha256: str) -> str:
    """Queryable answering the bytes of a blob."""
    return f"{ROOT}/store/blob/{_seg(sha256)}"


BLOB_GET_ALL = f"{ROOT}/store/blob/*"
BLOB_PUT = f"{ROOT}/store/put"
SURVEY_SUBMIT = f"{ROOT}/survey/submit"
SURVEY_STATUS = f"{ROOT}/survey/status"
SURVEY_ADD_CONTROL = f"{ROOT}/survey/add-control"


def survey_events(survey_id: str) -> str:
    """Publication of a survey's status changes."""
    return f"{ROOT}/survey/events/{_seg(survey_id)}"


def tail(key) -> str:
    return str(key).rsplit("/", 1)[-1]


def server_of(key) -> str:
    """The service that answers requests on `key` (for error messages): the coordinator serves the queue, the
    store and the survey endpoints."""
    part = str(key).removeprefix(ROOT + "/").split("/", 1)[0]
    return "the coordinator" if part in ("queue", "store", "survey") else "the service serving it"
