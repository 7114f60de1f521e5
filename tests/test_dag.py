"""The coordinator's survey DAG on its own, in seconds: every stage replaced by a fake that returns a
minimal result of its declared type, so what is tested is the fan-out (frames -> faces), the fan-in
(faces -> a frame's merge; merges + reconstruction -> projection; cluster + accepted alignment -> writer),
a refused alignment that waits for control frames, and a failure that stops the survey."""
from __future__ import annotations

import dataclasses

import pytest

from firebim.coordinator.pipeline import PIPELINE_STAGES
from firebim.runner import run_in_process
from firebim.runtime.stage import StageInputError, stage_spec
from firebim.v1 import common_pb2, stages_pb2, survey_pb2

N_FRAMES, N_FACES = 5, 4


# the revisit pairs the fake first mapping chooses: pairs sequential matching leaves out (it pairs f0 with f1 and f2,
# f1 with f2, f2 with f3 and f4 ...)
REVISITS = [("f0.jpg", "f3.jpg"), ("f1.jpg", "f4.jpg")]


def fakes(log: list[str], align_ok=lambda n: True, bad_face=None, align_inputs: list | None = None,
          sfm_inputs: list | None = None) -> dict:
    def ingest(msg, ctx):
        return stages_pb2.IngestOutput(frames=[stages_pb2.Frame(name=f"f{i}.jpg", index=i, image=msg.images[i])
                                               for i in range(N_FRAMES)])

    def split(msg, ctx):
        return stages_pb2.SplitOutput(frame_name=msg.frame.name, faces=[
            stages_pb2.Face(frame_name=msg.frame.name, face_index=k) for k in range(N_FACES)])

    def segment(msg, ctx):
        if (msg.face.frame_name, msg.face.face_index) == bad_face:
            raise StageInputError(f"{msg.face.frame_name} face {msg.face.face_index}: corrupt")
        return stages_pb2.FaceLabelMap(frame_name=msg.face.frame_name, face_index=msg.face.face_index,
                                       model=stages_pb2.ModelIdentity(name="m.onnx", sha256="ab" * 32))

    def align(msg, ctx):
        if align_inputs is not None:
            align_inputs.append(msg)
        ok = align_ok(len([x for x in log if x.startswith("align")]))
        return stages_pb2.AlignResult(accepted=ok, method="control" if msg.control_frames_csv else "automatic",
                                      reason="" if ok else "symmetric room")

    def run(stage, fn=None):
        spec = stage_spec(stage)

        def wrapped(msg, ctx):
            if stage == "reconstruct" and msg.part == "mapping":   # the first mapping: it chooses revisit pairs
                log.append("reconstruct:mapping")
                if sfm_inputs is not None:
                    sfm_inputs.append(msg)
                return stages_pb2.Reconstruction(first_mapping=common_pb2.BlobRef(sha256="1" * 64), revisit_pairs=[
                    stages_pb2.FramePair(first=a, second=b) for a, b in REVISITS])
            if stage == "reconstruct" and msg.part:   # SfM's parts: "reconstruct:features:f1.jpg" (first frame)
                first = msg.frames[0].name if msg.part == "features" else msg.pairs[0].first
                pairs = [(p.first, p.second) for p in msg.pairs]
                log.append(f"reconstruct:{'revisits' if pairs and set(pairs) <= set(REVISITS) else msg.part}:{first}")
                made = [f.name for f in msg.frames] if msg.part == "features" else [first]
                return stages_pb2.Reconstruction(parts=[stages_pb2.SfmPart(
                    kind=msg.part, frame=n, blob=common_pb2.BlobRef(sha256="0" * 64)) for n in made])
            if stage == "reconstruct" and sfm_inputs is not None:
                sfm_inputs.append(msg)
            log.append(f"{stage}:{getattr(msg, 'frame', None) and msg.frame.name or ''}"
                       f"{':' + msg.face.frame_name + ':' + str(msg.face.face_index) if stage == 'segment' else ''}")
            return fn(msg, ctx) if fn else spec.output_type()
        return dataclasses.replace(spec, run=wrapped)

    return {"ingest": run("ingest", ingest), "split": run("split", split), "segment": run("segment", segment),
            "merge": run("merge"), "reconstruct": run("reconstruct"), "align": run("align", align),
            "project": run("project"), "cluster": run("cluster"), "bim-writer": run("bim-writer")}


def request(store, sid="dag", control=b""):
    req = survey_pb2.SurveyRequest(survey_id=sid)
    req.ifc.CopyFrom(store.put(b"ISO-10303-21;", "application/x-step", "m.ifc"))
    for i in range(N_FRAMES):
        req.images.add().CopyFrom(store.put(f"frame {i}".encode(), "image/jpeg", f"f{i}.jpg"))
    req.options.camera_height_m = 1.6
    req.options.control_frames_csv = control
    return req


@pytest.mark.parametrize("revisit_tasks", [True, False])
def test_fan_out_and_fan_in(tmp_path, revisit_tasks):
    log: list[str] = []
    sfm: list = []
    # SfM's parts one frame (one revisit pair) each here (the default is a few frames a task), so that every fan-in
    # is many to one; revisit_pairs_per_part 0: the revisit pass inside the one mapping task, as before session 32
    one_frame = {"frames_per_part": 1, "match_frames_per_part": 1, "overlap": 2,
                 "revisit_pairs_per_part": 1 if revisit_tasks else 0}
    st = run_in_process(request, str(tmp_path / "out"), params={"reconstruct": one_frame},
                        work_dir=str(tmp_path / "w"), handlers=fakes(log, sfm_inputs=sfm))
    assert st.state == survey_pb2.SURVEY_STATE_SUCCEEDED, st.failure.message
    counts = {s: sum(x.split(":")[0] == s for x in log) for s in PIPELINE_STAGES}
    # reconstruct: features of each frame, matches of each frame with partners ahead (f0: f1, f2; ... f3: f4), then
    # the first mapping, the matches of each revisit pair and the mapping that closes the loop (or the one mapping)
    sfm_tasks = N_FRAMES + (N_FRAMES - 1) + (1 + len(REVISITS) + 1 if revisit_tasks else 1)
    assert counts == {"ingest": 1, "split": N_FRAMES, "segment": N_FRAMES * N_FACES, "merge": N_FRAMES,
                      "reconstruct": sfm_tasks, "align": 1, "project": 1, "cluster": 1, "bim-writer": 1}
    assert {s.stage: s.tasks_total for s in st.stages if s.tasks_total} == counts
    pos = {x: i for i, x in enumerate(log)}
    features = [pos[f"reconstruct:features:f{i}.jpg"] for i in range(N_FRAMES)]
    matches = [pos[f"reconstruct:matches:f{i}.jpg"] for i in range(N_FRAMES - 1)]
    assert max(features) < min(matches) and max(matches) < pos["reconstruct:"]   # fan-in, twice
    close = sfm[-1]   # the mapping: every frame's features, every match part
    assert len(close.features) == N_FRAMES and len(close.matches) == N_FRAMES - 1
    if revisit_tasks:   # ... fan-in twice more: the first mapping, the revisit pairs' matches, the loop's closure
        revisits = [pos[f"reconstruct:revisits:{a}"] for a, _ in REVISITS]
        assert max(matches) < pos["reconstruct:mapping"] < min(revisits) and max(revisits) < pos["reconstruct:"]
        assert [m.part for m in sfm] == ["mapping", ""] and len(sfm[0].features) == N_FRAMES
        assert close.first_mapping.sha256 == "1" * 64 and len(close.revisit_matches) == len(REVISITS)
        assert [(p.first, p.second) for p in close.revisit_pairs] == REVISITS
    else:
        assert "reconstruct:mapping" not in pos and [m.part for m in sfm] == [""] and not close.first_mapping.sha256
    for i in range(N_FRAMES):  # a frame's merge waits for every one of its faces
        assert pos[f"merge:f{i}.jpg"] > max(pos[f"segment::f{i}.jpg:{k}"] for k in range(N_FACES))
    assert pos["project:"] > max(pos[f"merge:f{i}.jpg"] for i in range(N_FRAMES)) and pos["project:"] > pos["reconstruct:"]
    assert pos["align:"] > pos["reconstruct:"]
    assert pos["bim-writer:"] > pos["cluster:"] and pos["bim-writer:"] > pos["align:"]


@pytest.mark.parametrize("given", ["control frames", "spaces"])
def test_a_refused_alignment_waits_and_control_frames_finish_only_the_writer(tmp_path, given):
    """A refused alignment is finished by control frames, or by naming the spaces walked (the refusal of a
    building of mirrored flats asks for them): either way only the alignment and the writer run again."""
    from firebim.coordinator.pipeline import Pipeline
    from firebim.runtime.queue import TaskQueue
    from firebim.runtime.store import LocalBlobStore
    log: list[str] = []
    inputs: list = []
    handlers = fakes(log, align_ok=lambda n: n > 1, align_inputs=inputs)   # the first (automatic) attempt is refused
    st = run_in_process(request, str(tmp_path / "out"), work_dir=str(tmp_path / "w"), handlers=handlers)
    assert st.state == survey_pb2.SURVEY_STATE_NEEDS_CONTROL_FRAMES
    assert "symmetric room" in st.failure.message and "cluster:" in log and "bim-writer:" not in log
    # control frames: one new alignment attempt, then the writer; nothing upstream runs again
    q = TaskQueue(str(tmp_path / "w" / "queue.sqlite"))
    p = Pipeline(q, LocalBlobStore(tmp_path / "w" / "store"))
    if given == "spaces":
        assert not p.add_control(survey_pb2.AddControlRequest(survey_id="dag")).accepted  # nothing given
        req = survey_pb2.AddControlRequest(survey_id="dag", spaces=["A1*", " "], storey="Level 1")
    else:
        req = survey_pb2.AddControlRequest(survey_id="dag", control_frames_csv=b"f0,0,0\nf1,1,0\nf2,1,1\n")
    assert p.add_control(req).accepted
    before = len(log)
    for stage in ("align", "bim-writer"):
        for t in q.lease(stage, "test", 8, lease_s=60):
            spec = handlers[stage]
            msg = spec.input_type()
            msg.ParseFromString(t.payload)
            res = spec.run(msg, None)
            q.complete(t.task_id, t.lease_id, res.SerializeToString(), res.DESCRIPTOR.full_name, 0.0,
                       follow_up=p.follow_up)
    assert log[before:] == ["align:", "bim-writer:"]
    st = p.status("dag").surveys[0]
    assert st.state == survey_pb2.SURVEY_STATE_SUCCEEDED
    again = inputs[-1]
    if given == "spaces":  # the new attempt is automatic, on the storey and within the spaces given
        assert not again.control_frames_csv and list(again.spaces) == ["A1*"] and again.storey == "Level 1"
        assert any("spaces A1* given" in n for n in st.notes), list(st.notes)
    else:
        assert again.control_frames_csv and not again.spaces
    q.close()


def test_a_bad_face_fails_the_survey_and_nothing_downstream_runs(tmp_path):
    log: list[str] = []
    st = run_in_process(request, str(tmp_path / "out"), work_dir=str(tmp_path / "w"),
                        handlers=fakes(log, bad_face=("f1.jpg", 2)))
    assert st.state == survey_pb2.SURVEY_STATE_FAILED
    assert "f1.jpg face 2: corrupt" in st.failure.message
    assert "merge:f1.jpg" not in log and "project:" not in log and "bim-writer:" not in log


def test_the_dag_is_data_every_stage_reached_once_from_ingest_and_built_beside_its_adapter():
    """The table the coordinator follows: every stage but ingest is a node, fed only by stages above it (no cycle,
    nothing unreachable), and each has its own pure input builder (`firebim.<stage>.inputs`)."""
    import importlib

    from firebim.coordinator.pipeline import DAG, ON_DONE
    nodes = [n.stage for n in DAG]
    assert set(nodes) == set(PIPELINE_STAGES) - {"ingest"}
    assert [s for s in nodes if nodes.count(s) > 1] == ["reconstruct", "reconstruct"]   # its parts, then its mapping
    order = {s: i for i, s in enumerate(PIPELINE_STAGES)}
    for n in DAG:   # fed from above, or (reconstruct's later parts) by the stage's own earlier tasks
        assert n.after and all(order[a] < order[n.stage] or a == n.stage for a in n.after), n
        assert n.fan
        assert importlib.import_module(f"firebim.{n.stage.replace('-', '_')}.inputs")
    reached, frontier = {"ingest"}, ["ingest"]
    while frontier:
        s = frontier.pop()
        for n in DAG:
            if s in n.after and n.stage not in reached:
                reached.add(n.stage)
                frontier.append(n.stage)
    assert reached == set(PIPELINE_STAGES)
    assert set(ON_DONE) <= set(PIPELINE_STAGES)
