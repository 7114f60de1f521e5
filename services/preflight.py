"""One validation pass at submission: everything a survey needs, checked in seconds before any task runs.

Without it, a text file given as the IFC model, an IFC with no storeys, control frames naming frames the
survey does not have, or an output folder that cannot be written were first noticed by the bim-writer,
after the whole segmentation and SfM (on a real survey, hours). `check_survey` lists every problem, each
naming its input; `firebim run` and `firebim submit` refuse the survey with the list (exit status 2).
Frames are sized from their headers, as ingest does (`ingest.stage.frame_header`), so nothing is decoded.
"""
from __future__ import annotations

import os
import pathlib

import numpy as np

from firebim.bim_writer.align import AlignmentError, read_control_frames, stem
from firebim.ingest.stage import frame_header, survey_size
from firebim.runtime.ifcfile import IfcFileError, check_complete
from firebim.runtime.ifcmodel import space_count, space_label, space_matches
from firebim.runtime.surveys import SurveyError, list_frames, option_problems
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M


def check_frames(folder) -> tuple[list[str], list[str]]:
    """(problems, stems of the usable frames) of a frames folder."""
    try:
        paths = list_frames(folder)
    except SurveyError as exc:
        return [str(exc)], []
    why, sizes = {}, {}
    for p in paths:
        try:
            data = p.read_bytes()
        except OSError as exc:
            why[p.name] = f"cannot be read ({exc.strerror})"
            continue
        sizes[p.name], problem = frame_header(data)
        if problem:
            why[p.name] = problem
    size = survey_size(sizes.values())
    usable = [n for n, s in sizes.items() if size is not None and s == size]
    if len(usable) < 2:
        detail = "; ".join(f"{n}: {r}" for n, r in list(why.items())[:5])
        return [f"frames folder {folder}: only {len(usable)} of {len(paths)} frames are usable equirectangular (2:1) "
                f"images of one size; at least 2 are needed" + (f" ({detail})" if detail else "")], []
    return [], [stem(n) for n in usable]


def check_model(path, has_control_frames: bool, storey: str | None = None, spaces=(),
                control_without_z: bool = False) -> list[str]:
    """Problems of the IFC model: not an IFC, cut short, unreadable, no storeys; no walls when the alignment
    is to be automatic (it fits the reconstruction to the walls); a `storey` it does not have, `spaces`
    patterns that match none of its spaces (on that storey, when one is named)."""
    p = pathlib.Path(path)
    if not p.is_file():
        return [f"IFC model {p} does not exist"]
    try:
        check_complete(p)
    except IfcFileError as exc:
        return [str(exc)]
    import ifcopenshell
    try:
        f = ifcopenshell.open(str(p))
    except Exception as exc:  # ifcopenshell raises its own Error, and others for unparsable files
        return [f"IFC model {p}: cannot be read ({type(exc).__name__}: {exc})"]
    out = []
    if not f.by_type("IfcBuildingStorey"):
        out.append(f"IFC model {p} has no IfcBuildingStorey: the survey cannot be placed on a floor")
    if not has_control_frames and not f.by_type("IfcWall"):
        out.append(f"IFC model {p} has no walls (IfcWall), which the automatic alignment fits the walk to: "
                   f"give --control-frames CSV")
    levels = {s.Name: s for s in f.by_type("IfcBuildingStorey")}
    if storey and storey not in levels:
        out.append(f"IFC model {p}: no storey named {storey!r} (storeys: {', '.join(map(str, levels))})")
    if control_without_z and not storey:
        # a control frame without z stands at the storey's floor plus the camera height: on the wrong storey
        # every asset would be written a floor off, silently
        lived = [n for n, s in levels.items() if space_count(s)]
        if len(lived) > 1:
            out.append(f"IFC model {p} has {len(lived)} storeys with spaces ({', '.join(map(str, lived))}) and the "
                       f"control frames give no z_m: say which storey was walked with --storey")
    if spaces:
        import ifcopenshell.util.element
        pool = [s for s in f.by_type("IfcSpace") if not storey or storey not in levels
                or ifcopenshell.util.element.get_aggregate(s) == levels[storey]
                or ifcopenshell.util.element.get_container(s) == levels[storey]]
        labels = sorted(space_label(s) for s in pool)
        if not any(space_matches(x, spaces) for x in labels):
            where = f" on storey {storey!r}" if storey in levels else ""
            out.append(f"IFC model {p}: no space{where} matches --spaces {','.join(spaces)} "
                       + (f"(spaces: {', '.join(labels[:20])}{' ...' if len(labels) > 20 else ''})" if labels
                          else "(it has no IfcSpace)"))
    return out


def check_control_frames(path, camera_height_m: float, frame_stems: list[str] | None) -> list[str]:
    """Problems of a control-frames CSV: unreadable, too few, non-finite, conflicting, all at one place, or
    naming frames that are not in the survey (`frame_stems`; None for a video, whose frames are named by ingest)."""
    p = pathlib.Path(path)
    try:
        rows = read_control_frames(p.read_bytes(), camera_height_m)
    except OSError as exc:
        return [f"control frames {p}: cannot be read ({exc.strerror})"]
    except (AlignmentError, UnicodeDecodeError) as exc:
        return [f"control frames {p}: {exc}"]
    if frame_stems is None:
        return []
    known = set(frame_stems)
    unknown = [n for n, _ in rows if stem(n) not in known]
    if unknown:
        return [f"control frames {p}: {', '.join(unknown[:5])}{' ...' if len(unknown) > 5 else ''} "
                f"{'is' if len(unknown) == 1 else 'are'} not usable frames of the survey"]
    return []


def _without_z(control_frames) -> bool:
    """Whether a control-frames CSV has a row without z_m (unreadable: False, check_control_frames says why)."""
    if not control_frames:
        return False
    try:
        rows = read_control_frames(pathlib.Path(control_frames).read_bytes(), DEFAULT_CAMERA_HEIGHT_M,
                                   floor_z_m=float("nan"))
    except (OSError, AlignmentError, UnicodeDecodeError):
        return False
    return any(not np.isfinite(q[2]) for _, q in rows)


def check_out(path) -> list[str]:
    """An output folder that is a file or cannot be written (checked without creating anything)."""
    p = pathlib.Path(path).absolute()
    if p.exists() and not p.is_dir():
        return [f"output folder {path} is a file"]
    probe = p
    while not probe.exists():  # the nearest folder that exists is where it would be made
        probe = probe.parent
    if not probe.is_dir():
        return [f"output folder {path}: {probe} is a file"]
    if not os.access(probe, os.W_OK | os.X_OK):
        return [f"output folder {path} cannot be written ({probe} is not writable)"]
    return []


def check_survey(*, frames=None, video=None, ifc, control_frames=None, camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M,
                 sample_fps: float = 3.0, out=None, storey: str | None = None, spaces=()) -> list[str]:
    """Every problem that would stop the survey, each naming its input; empty when it can run."""
    problems = list(option_problems(camera_height_m, sample_fps))
    stems: list[str] | None = None
    if frames:
        found, stems = check_frames(frames)
        problems += found
    elif video and not pathlib.Path(video).is_file():
        problems.append(f"video {video} does not exist")
    problems += check_model(ifc, bool(control_frames), storey, spaces, _without_z(control_frames))
    if control_frames:
        problems += check_control_frames(control_frames, camera_height_m, stems if frames else None)
    if out:
        problems += check_out(out)
    return problems


def refusal(command: str, problems: list[str]) -> str:
    """The message a command prints for a survey that cannot run: every problem on its own line."""
    return f"firebim {command}: the survey cannot run:\n" + "\n".join(f"  - {p}" for p in problems)
