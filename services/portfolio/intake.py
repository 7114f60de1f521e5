"""Survey intake: uploads that appear in a building's inbox folder are checked once and queued.

    INBOX/<building id>/<upload>

An upload is a 360° video file (any container ffmpeg/OpenCV reads: .mp4 .mov .mkv .avi .m4v .webm
.insv) or a folder holding either equirectangular frames (.jpg/.png, walk order = name order) or one
video, plus optionally `control_frames.csv` (frame,x_m,y_m[,z_m]) and `survey.yaml`
(`camera_height_m`, `sample_fps`, `face_res_px`; `storey` and `spaces`, where the walk was, for the
automatic alignment: `spaces: [A1*]`). It is taken once nothing in it has changed for `settle_s`
seconds (a copy in progress is left alone).

Each upload is identified by the SHA-256 of its content (media and control file, not its name), per
building, so the same walk uploaded twice, under any name, is processed once. Outcomes, all inside the
building's folder:

- `.accepted/<hash12>-<name>`: checked, recorded, waiting for or in its survey;
- `.rejected/<name>` + `<name>.reason.txt`: unreadable, not 2:1, too few usable frames, bad control
  file. Never retried (the same content again is set aside at once);
- `.duplicates/<name>` + `<name>.reason.txt`: content already received.

Crash safety: an accepted upload is moved first and recorded second; a scan records any entry of
`.accepted/` the store does not know, so a crash between the two loses nothing. Folders of unknown
buildings are left untouched (and reported) until the building is added.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import pathlib
import shutil
import time

import cv2
import yaml

from firebim.bim_writer.align import AlignmentError, read_control_frames
from firebim.ingest.stage import IngestParams, ingest_images
from firebim.runtime.ifcmodel import parse_spaces
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M
from firebim.runtime.surveys import option_problems

from .store import PENDING, REJECTED, PortfolioError, PortfolioStore

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = {".mp4", ".mov", ".mkv", ".avi", ".m4v", ".webm", ".insv"}
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png"}
CONTROL_NAME = "control_frames.csv"
OPTIONS_NAME = "survey.yaml"
OPTION_KEYS = {"camera_height_m", "sample_fps", "face_res_px", "storey", "spaces"}
ACCEPTED, REJECTED_DIR, DUPLICATES_DIR = ".accepted", ".rejected", ".duplicates"


class UploadError(ValueError):
    """An upload that cannot become a survey; the message says why."""


@dataclasses.dataclass
class Upload:
    """A checked upload: what to submit."""
    building_id: str
    name: str
    path: pathlib.Path
    sha256: str
    frames_dir: pathlib.Path | None
    video: pathlib.Path | None
    control_frames: pathlib.Path | None
    camera_height_m: float
    sample_fps: float
    face_res_px: int = 0
    storey: str | None = None
    spaces: tuple = ()


def _files(entry: pathlib.Path) -> list[pathlib.Path]:
    """The files of an upload. Symbolic links are refused, never followed: a link can loop (itself, a parent),
    dangle, or lead out of the inbox into files the uploader has no business submitting."""
    if entry.is_symlink():
        raise UploadError("is a symbolic link; copy the walk itself into the inbox")
    if not entry.is_dir():
        return [entry]
    out = []
    for root, dirs, files in os.walk(entry, followlinks=False):
        for name in dirs + files:
            if os.path.islink(os.path.join(root, name)):
                rel = pathlib.Path(root, name).relative_to(entry)
                raise UploadError(f"{rel} is a symbolic link; copy the files themselves into the inbox")
        out += [pathlib.Path(root, f) for f in files]
    return sorted(out)


def settled(entry: pathlib.Path, settle_s: float, now: float | None = None) -> bool:
    """True when no file of the entry changed in the last `settle_s` seconds (UploadError for a symlink)."""
    now = time.time() if now is None else now
    try:
        newest = max([entry.lstat().st_mtime] + [p.stat().st_mtime for p in _files(entry)])
    except FileNotFoundError:
        return False
    return now - newest >= settle_s


def _layout(entry: pathlib.Path):
    """(frames, video, control csv, options yaml) of an upload, or UploadError."""
    if entry.is_file():
        if entry.suffix.lower() in VIDEO_SUFFIXES:
            return [], entry, None, None
        raise UploadError(f"not a video ({', '.join(sorted(VIDEO_SUFFIXES))}) or a folder of frames")
    names = {p.name: p for p in entry.iterdir() if p.is_file()}
    frames = sorted(p for p in names.values() if p.suffix.lower() in IMAGE_SUFFIXES)
    videos = sorted(p for p in names.values() if p.suffix.lower() in VIDEO_SUFFIXES)
    if frames and videos:
        raise UploadError(f"holds both frames and a video ({videos[0].name}); upload one or the other")
    if len(videos) > 1:
        raise UploadError(f"holds {len(videos)} videos; one walk per upload")
    if not frames and not videos:
        raise UploadError("holds no frames (.jpg/.png) and no video")
    return frames, (videos[0] if videos else None), names.get(CONTROL_NAME), names.get(OPTIONS_NAME)


def content_hash(entry: pathlib.Path) -> str:
    """SHA-256 over the upload's media and control file (names inside a folder count, the upload's own name not)."""
    h = hashlib.sha256()
    if entry.is_file():
        files = [(entry, "video")]
    else:
        files = [(p, p.relative_to(entry).as_posix()) for p in _files(entry)]
    for p, rel in files:
        h.update(rel.encode() + b"\0")
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        h.update(b"\0")
    return h.hexdigest()


def check(building_id: str, entry: pathlib.Path, sha: str, min_frames: int = 3,
          default_camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M, default_fps: float = 3.0,
          decode: bool = True) -> Upload:
    """Open everything the survey will need, as the ingest stage would; UploadError says what is wrong.
    `decode=False` re-reads the layout and options of an upload checked before."""
    frames, video, control, options = _layout(entry)
    opts = {}
    if options is not None:
        try:
            opts = yaml.safe_load(options.read_text()) or {}
        except yaml.YAMLError as exc:
            raise UploadError(f"{OPTIONS_NAME}: not valid YAML ({exc})") from None
        if not isinstance(opts, dict):
            raise UploadError(f"{OPTIONS_NAME}: expected a mapping of options")
        unknown = set(opts) - OPTION_KEYS
        if unknown:
            raise UploadError(f"{OPTIONS_NAME}: unknown option(s) {sorted(unknown)}; allowed: {sorted(OPTION_KEYS)}")
    try:
        cam_h = float(opts.get("camera_height_m", default_camera_height_m))
        fps = float(opts.get("sample_fps", default_fps))
        face_res = int(opts.get("face_res_px", 0))
    except (TypeError, ValueError) as exc:
        raise UploadError(f"{OPTIONS_NAME}: {exc}") from None
    storey = opts.get("storey")
    if storey is not None and (not isinstance(storey, (str, int, float)) or not str(storey).strip()):
        raise UploadError(f"{OPTIONS_NAME}: storey must be a storey's name")
    spaces = opts.get("spaces", [])
    if isinstance(spaces, str):   # "A101,A102", as on the command line
        spaces = parse_spaces(spaces)
    if not isinstance(spaces, list) or not all(isinstance(x, (str, int)) for x in spaces):
        raise UploadError(f"{OPTIONS_NAME}: spaces must be a list of space names or patterns (e.g. [A1*])")
    spaces = tuple(parse_spaces(",".join(map(str, spaces))))
    if face_res and not 128 <= face_res <= 2048:
        raise UploadError(f"{OPTIONS_NAME}: face_res_px {face_res} outside 128-2048")
    problems = option_problems(cam_h, fps)
    if problems:
        raise UploadError(f"{OPTIONS_NAME}: " + "; ".join(problems))
    if not decode:
        pass
    elif frames:
        kept, skipped = ingest_images([(p.name, p.read_bytes()) for p in frames], IngestParams())
        if len(kept) < min_frames:
            why = "; ".join(f"{n}: {r}" for n, r in skipped[:5])
            raise UploadError(f"only {len(kept)} usable frame(s) of {len(frames)} (need {min_frames})"
                              + (f": {why}" if why else ""))
    else:
        cap = cv2.VideoCapture(str(video))
        ok, img = cap.read() if cap.isOpened() else (False, None)
        cap.release()
        if not ok or img is None:
            raise UploadError(f"{video.name}: not a readable video")
        h, w = img.shape[:2]
        if w != 2 * h:
            raise UploadError(f"{video.name}: frames are {w}x{h}, not equirectangular 2:1")
    if control is not None:
        try:
            read_control_frames(control.read_bytes(), cam_h)
        except (AlignmentError, UnicodeDecodeError) as exc:
            raise UploadError(f"{CONTROL_NAME}: {exc}") from None
    return Upload(building_id, entry.name, entry, sha, entry if frames else None, video, control, cam_h, fps,
                  face_res, str(storey).strip() if storey is not None else None, spaces)


def _move_aside(entry: pathlib.Path, folder: pathlib.Path, reason: str | None = None) -> pathlib.Path:
    folder.mkdir(exist_ok=True)
    dst = folder / entry.name
    k = 1
    while dst.exists() or dst.with_name(dst.name + ".reason.txt").exists():
        dst = folder / f"{entry.name}-{k}"
        k += 1
    shutil.move(str(entry), str(dst))
    if reason is not None:
        dst.with_name(dst.name + ".reason.txt").write_text(reason.rstrip() + "\n")
    return dst


@dataclasses.dataclass
class ScanResult:
    accepted: list[str] = dataclasses.field(default_factory=list)
    rejected: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    duplicates: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    unknown_buildings: list[str] = dataclasses.field(default_factory=list)


class Intake:
    def __init__(self, store: PortfolioStore, inbox: str | pathlib.Path, settle_s: float = 5.0, min_frames: int = 3):
        self.store = store
        self.inbox = pathlib.Path(inbox)
        self.settle_s = settle_s
        self.min_frames = min_frames
        self._warned: set[str] = set()

    def ensure_folders(self) -> set[str]:
        """One inbox folder per known building (so surveyors know where to drop their walks); their ids."""
        ids = {b.building_id for b in self.store.buildings()}
        for bid in ids:
            (self.inbox / bid).mkdir(parents=True, exist_ok=True)
        return ids

    def scan(self, now: float | None = None) -> ScanResult:
        res = ScanResult()
        self.inbox.mkdir(parents=True, exist_ok=True)
        known = self.ensure_folders()
        for bdir in sorted(p for p in self.inbox.iterdir() if p.is_dir() and not p.name.startswith(".")):
            if bdir.name not in known:
                res.unknown_buildings.append(bdir.name)
                if bdir.name not in self._warned:
                    self._warned.add(bdir.name)
                    log.warning("inbox folder %s: no building %r (add it with `firebim buildings add`); "
                                "its uploads wait", bdir, bdir.name)
                continue
            self._recover(bdir)
            # lstat: a dangling or looping link has no target to stat, and must not stop the scan
            entries = sorted((p for p in bdir.iterdir() if not p.name.startswith(".")),
                             key=lambda p: (p.lstat().st_mtime, p.name))
            for entry in entries:
                # one entry that cannot be taken is set aside with its reason; the others, and every other
                # building's uploads, are taken as usual
                try:
                    if settled(entry, self.settle_s, now):
                        self._take(bdir.name, entry, res)
                except UploadError as exc:
                    self._set_aside(entry, f"{entry.name}: {exc}", res)
                except Exception as exc:  # a bug or an odd file system: still only this entry's problem
                    log.exception("upload %s: cannot be taken", entry)
                    self._set_aside(entry, f"{entry.name}: cannot be taken ({type(exc).__name__}: {exc})", res)
        return res

    def _set_aside(self, entry: pathlib.Path, why: str, res: ScanResult) -> None:
        """Move an entry that cannot be taken to .rejected/ with its reason (or, if even that fails, leave it
        and say so once)."""
        try:
            _move_aside(entry, entry.parent / REJECTED_DIR, why)
        except OSError as exc:
            if str(entry) not in self._warned:
                self._warned.add(str(entry))
                log.error("upload %s: %s; and it cannot be moved aside (%s): remove it by hand", entry, why, exc)
            return
        res.rejected.append((entry.name, why))
        log.warning("upload %s set aside: %s", entry, why)

    def _recover(self, bdir: pathlib.Path) -> None:
        acc = bdir / ACCEPTED
        if not acc.is_dir():
            return
        for entry in sorted(acc.iterdir()):
            if entry.name.endswith(".reason.txt"):
                continue
            sha = content_hash(entry)
            if self.store.upload(bdir.name, sha) is None:
                self.store.record_upload(bdir.name, sha, entry.name.split("-", 1)[-1], str(entry), PENDING)
                log.warning("recovered accepted upload %s (recorded after a restart)", entry)

    def _take(self, building_id: str, entry: pathlib.Path, res: ScanResult) -> None:
        bdir = entry.parent
        try:
            sha = content_hash(entry)
        except OSError as exc:
            log.warning("upload %s: cannot read it yet (%s)", entry, exc)
            return
        seen = self.store.upload(building_id, sha)
        if seen is not None:
            if seen["state"] == REJECTED:
                why = f"same content as {seen['name']}, rejected before: {seen['reason']}"
                _move_aside(entry, bdir / REJECTED_DIR, why)
                res.rejected.append((entry.name, why))
            else:
                why = (f"same content as {seen['name']} (received {time.strftime('%Y-%m-%d %H:%M', time.gmtime(seen['arrived']))}"
                       + (f", survey {seen['survey_id']})" if seen["survey_id"] else ")"))
                _move_aside(entry, bdir / DUPLICATES_DIR, why)
                res.duplicates.append((entry.name, why))
            log.info("upload %s/%s: %s", building_id, entry.name, why)
            return
        try:
            check(building_id, entry, sha, self.min_frames)
        except UploadError as exc:
            why = f"{entry.name}: {exc}"
            if self.store.record_upload(building_id, sha, entry.name, str(bdir / REJECTED_DIR / entry.name),
                                        REJECTED, why):
                _move_aside(entry, bdir / REJECTED_DIR, why)
                res.rejected.append((entry.name, why))
                log.warning("upload %s/%s rejected: %s", building_id, entry.name, exc)
            return
        acc = bdir / ACCEPTED
        acc.mkdir(exist_ok=True)
        dst = acc / f"{sha[:12]}-{entry.name}"
        if dst.exists():
            shutil.rmtree(dst) if dst.is_dir() else dst.unlink()
        shutil.move(str(entry), str(dst))
        self.store.record_upload(building_id, sha, entry.name, str(dst), PENDING)
        res.accepted.append(entry.name)
        log.info("upload %s/%s accepted (%s)", building_id, entry.name, sha[:12])

    def load(self, upload: dict) -> Upload:
        """The checked upload of a pending record (re-read from `.accepted/`)."""
        path = pathlib.Path(upload["path"])
        if not path.exists():
            raise PortfolioError(f"upload {upload['name']} of {upload['building_id']}: {path} is gone")
        return check(upload["building_id"], path, upload["content_sha256"], self.min_frames, decode=False)

