"""report.html: per storey a floor plan drawn from the model's walls with the assets by class,
counts per class, the change list, and an image crop of the evidence for each asset."""
from __future__ import annotations

import base64
import html
import math

import cv2
import numpy as np

from firebim.runtime.classes import CLASS_NAMES
from firebim.split.stage import FaceSpec, forward_maps

from .review_page import REVIEW_JS, review_controls, review_panel

COLOURS = ["#d62728", "#2ca02c", "#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173"]


def evidence_crop(image: np.ndarray, world_from_camera: np.ndarray, p_world: np.ndarray, size_px: int = 160,
                  fov_deg: float = 30.0) -> np.ndarray | None:
    """A rectilinear view of the panorama centred on a world point (None if behind nothing)."""
    d = (p_world - world_from_camera[:3, 3]) @ world_from_camera[:3, :3]
    if np.linalg.norm(d) < 1e-6:
        return None
    yaw = math.degrees(math.atan2(d[0], d[2]))
    pitch = -math.degrees(math.atan2(d[1], math.hypot(d[0], d[2])))
    dist = float(np.linalg.norm(d))
    fov = float(np.clip(math.degrees(2 * math.atan2(0.5, dist)), 8.0, 60.0)) if fov_deg <= 0 else fov_deg
    h, w = image.shape[:2]
    face = FaceSpec(0, pitch, yaw, size_px, fov)
    mx, my = forward_maps(w, h, face)
    crop = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    c = size_px // 2
    cv2.circle(crop, (c, c), size_px // 6, (0, 255, 255), 1, cv2.LINE_AA)
    return crop


def _b64(img: np.ndarray) -> str:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return base64.b64encode(buf.tobytes()).decode()


def floor_plan_svg(walls_xy: list[np.ndarray], assets: list[dict], width_px: int = 900) -> str:
    pts = np.concatenate(walls_xy) if walls_xy else np.zeros((1, 2))
    if assets:
        pts = np.concatenate([pts, np.array([a["position_m"][:2] for a in assets])])
    lo, hi = pts.min(0) - 1.0, pts.max(0) + 1.0
    s = width_px / max(hi[0] - lo[0], 1e-6)
    hpx = int((hi[1] - lo[1]) * s)

    def tx(p):
        return (p[0] - lo[0]) * s, (hi[1] - p[1]) * s

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px}" height="{hpx}" '
             f'style="background:#fafafa;border:1px solid #ccc">']
    for poly in walls_xy:
        d = " ".join(f"{x:.1f},{y:.1f}" for x, y in (tx(p) for p in poly))
        parts.append(f'<polygon points="{d}" fill="#555" stroke="#333" stroke-width="0.5"/>')
    for a in assets:
        x, y = tx(a["position_m"])
        col = COLOURS[CLASS_NAMES.index(a["class"]) % len(COLOURS)]
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="5" fill="{col}" stroke="#000" stroke-width="0.5">'
                     f'<title>{html.escape(a["id"])}: {a["class"]}</title></circle>'
                     f'<text x="{x + 6:.1f}" y="{y - 4:.1f}" font-size="9" fill="#222">{html.escape(a["id"])}</text>')
    bar_m = scale_bar_m(width_px / s)
    bx, by = 12.0, hpx - 12.0
    parts.append(f'<g class="scale-bar"><rect x="{bx:.1f}" y="{by - 5:.1f}" width="{bar_m * s:.1f}" height="5" '
                 f'fill="#000"/><text x="{bx:.1f}" y="{by - 9:.1f}" font-size="11">{bar_m:g} m</text></g>')
    parts.append("</svg>")
    return "".join(parts)


def scale_bar_m(view_width_m: float) -> float:
    """A round length (1, 2 or 5 x 10^k m) about a sixth of the plan's width."""
    target = max(view_width_m / 6.0, 1e-3)
    k = math.floor(math.log10(target))
    return min((m * 10 ** k for m in (1, 2, 5, 10)), key=lambda v: abs(math.log(v / target)))


# A scale correction by the automatic alignment that the report mentions (a camera height given ~3 cm off)
SCALE_WORTH_SAYING = 0.02


def alignment_summary(doc: dict) -> str:
    """How the survey was placed in the model, in words and centimetres."""
    if doc.get("method") == "control frames":
        return (f"Placed in the model by {doc.get('frames', '?')} control frames: the cameras are within "
                f"{100 * float(doc.get('rms_m', 0)):.1f} cm (RMS) of where they were surveyed; scale "
                f"{float(doc.get('scale', 1)):.4f}.")
    if doc.get("method") == "automatic":
        amb = doc.get("ambiguity")
        tail = (f" The best clearly different placement fits {100 * float(amb):.0f} % as well; the points that tell "
                f"them apart favour this one." if amb is not None else "")
        scale = float(doc.get("scale", 1.0))
        if abs(scale - 1.0) >= SCALE_WORTH_SAYING and doc.get("camera_height_m"):
            # the reconstruction's scale comes from the camera height given: a large correction says it was wrong
            given = float(doc["camera_height_m"])
            tail += (f" Its scale was corrected by {100 * (scale - 1):+.1f} %: the camera was about "
                     f"{given * scale:.2f} m above the floor, not the {given:.2f} m given; give that height next time.")
        return (f"Placed in the model automatically, by fitting the reconstruction to the model's walls: "
                f"{100 * float(doc.get('fitness', 0)):.0f} % of its points lie on the model's surfaces, "
                f"{100 * float(doc.get('rms_m', 0)):.1f} cm RMS from them.{tail}")
    return "Alignment: " + ", ".join(f"{k}: {v}" for k, v in doc.items())


def wall_footprints(elements, z0: float, z1: float) -> list[np.ndarray]:
    """Convex hulls (xy) of the walls of a storey."""
    out = []
    for el in elements:
        if el.kind != "wall":
            continue
        v = el.verts[(el.verts[:, 2] >= z0 - 0.5) & (el.verts[:, 2] <= z1 + 0.5)]
        if len(v) < 3:
            continue
        hull = cv2.convexHull(v[:, :2].astype(np.float32))
        out.append(hull.reshape(-1, 2).astype(np.float64))
    return out


def frames_table(frames: list[dict]) -> str:
    """Per frame: registered or not, how many 3-D points it sees, and why not (the reconstruction's evidence)."""
    if not frames:
        return ""
    reg = sum(1 for f in frames if f.get("registered"))
    rows = "".join(f"<tr><td>{html.escape(f['name'])}</td><td>{'yes' if f.get('registered') else '<b>no</b>'}</td>"
                   f"<td>{f.get('points_observed') or ''}</td><td>{html.escape(f.get('note') or '')}</td></tr>"
                   for f in frames)
    return (f"<h2>Frames</h2><p class='frames'>{reg} of {len(frames)} frames registered.</p><details><summary>each "
            f"frame</summary><table><tr><th>frame</th><th>registered</th><th>3-D points seen</th><th>note</th></tr>"
            f"{rows}</table></details>")


def render_report(title: str, storeys: list[dict], inventory: list[dict], changes: list[dict], crops: dict,
                  alignment: dict, models: list[dict] | None = None, review: dict | None = None,
                  frames: list[dict] | None = None) -> str:
    """The page; with `review` (review_page.review_data) each asset gets a confirm / reject / re-label
    control and the page saves the reviewer's verdicts as a review file, offline."""
    counts = {c: sum(1 for a in inventory if a["class"] == c) for c in CLASS_NAMES}
    rows = "".join(f"<tr><td><span style='color:{COLOURS[i % 15]}'>&#9679;</span> {c}</td><td>{n}</td></tr>"
                   for i, (c, n) in enumerate(counts.items()) if n)
    def dist(c):
        return "" if c.get("distance_m") is None else f"{c['distance_m']:.2f} m"

    ch_rows = "".join(f"<tr><td>{html.escape(c['kind'])}</td><td>{html.escape(c['asset_id'])}</td>"
                      f"<td>{c['class']}</td><td>{dist(c)}</td></tr>" for c in changes if c["kind"] != "unchanged")
    plans = "".join(f"<h2>Storey {html.escape(str(s['name']))}</h2>{s['svg']}" for s in storeys)
    cards = []
    for a in inventory:
        img = crops.get(a["id"])
        pic = f"<img src='data:image/jpeg;base64,{_b64(img)}'/>" if img is not None else "<div class='noimg'>no view</div>"
        pos = ", ".join(f"{v:.2f}" for v in a["position_m"])
        conf = a.get("confidence")
        ctl = f"<br>{review_controls(a)}" if review else ""
        flag = f"<br><b class='flag'>{html.escape(a['flag'])}</b>" if a.get("flag") else ""
        cards.append(f"<div class='card'>{pic}<div><b>{html.escape(a['id'])}</b><br>{a['class']}<br>"
                     f"({pos}) m{flag}<br>confidence {0 if conf is None else conf:.2f}<br>"
                     f"{html.escape(str(a.get('space') or ''))}{ctl}</div></div>")
    align = html.escape(alignment_summary(alignment))
    model_line = "; ".join(f"{html.escape(m['name'])} (sha256 <code>{html.escape(m['sha256'])}</code>)"
                           + (f" re-judged by {html.escape(m['verifier']['name'])} (sha256 <code>"
                              f"{html.escape(m['verifier']['sha256'])}</code>)" if m.get("verifier") else "")
                           for m in (models or [])) or "not recorded"
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:20px}} table{{border-collapse:collapse}} td,th{{border:1px solid #ccc;padding:3px 8px}}
.card{{display:inline-flex;gap:8px;margin:6px;padding:6px;border:1px solid #ddd;width:330px;font-size:12px}} .noimg{{width:160px;height:160px;background:#eee}}</style>
</head><body><h1>{html.escape(title)}</h1><p>{len(inventory)} assets.</p><p class='alignment'>{align}</p>
<p class='model'>Recognition model: {model_line}</p>
{plans}<h2>Assets by class</h2><table><tr><th>class</th><th>count</th></tr>{rows}</table>
<h2>Changes since the previous survey</h2><table><tr><th>change</th><th>asset</th><th>class</th><th>distance</th></tr>{ch_rows or '<tr><td colspan=4>none</td></tr>'}</table>
{frames_table(frames or [])}
{review_panel(review) if review else ''}
<h2>Evidence</h2>{''.join(cards)}{f"<script>{REVIEW_JS}</script>" if review else ''}</body></html>"""
