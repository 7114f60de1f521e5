"""The review half of report.html: what the page embeds (the assets and the poses of the frames that saw
each) and its confirm / reject / re-label controls, which save a review file (`firebim.review/v1`) offline.
`firebim review import` (firebim.review) turns that file into training data.
"""
from __future__ import annotations

import html
import json

import numpy as np

from firebim.runtime.classes import CLASS_NAMES

SCHEMA = "firebim.review/v1"
VIEWS_PER_ASSET = 3


def review_data(survey_id: str, inventory: list[dict], observing: dict[str, list[str]],
                poses_model: dict[str, np.ndarray], models: list[dict] | None = None) -> dict:
    """What report.html embeds for review: the assets and the poses of the frames that saw each best."""
    cams, assets = {}, []
    for a in inventory:
        p = np.asarray(a["position_m"], np.float64)
        names = [n for n in observing.get(a["id"], []) if n in poses_model] or list(poses_model)
        names = sorted(names, key=lambda n: float(np.linalg.norm(poses_model[n][:3, 3] - p)))[:VIEWS_PER_ASSET]
        for n in names:
            cams[n] = np.round(poses_model[n], 6).tolist()
        assets.append({"id": a["id"], "class": a["class"], "position_m": [round(float(v), 4) for v in p],
                       "confidence": a.get("confidence"), "frames": names})
    return {"schema": SCHEMA, "survey_id": survey_id, "models": list(models or []), "assets": assets,
            "cameras": cams}


REVIEW_JS = r"""
(function () {
  const data = JSON.parse(document.getElementById('review-data').textContent);
  const state = {};
  function doc() {
    return {schema: data.schema, survey_id: data.survey_id, models: data.models, cameras: data.cameras,
            assets: data.assets.map(a => Object.assign({}, a, state[a.id] || {decision: 'unreviewed'}))};
  }
  function refresh() {
    const d = doc();
    document.getElementById('review-json').textContent = JSON.stringify(d);
    const n = d.assets.filter(a => a.decision !== 'unreviewed').length;
    document.getElementById('review-count').textContent = n + ' of ' + d.assets.length + ' reviewed';
  }
  document.querySelectorAll('select.review').forEach(sel => sel.addEventListener('change', () => {
    const v = sel.value, id = sel.dataset.asset;
    if (v === 'unreviewed') delete state[id];
    else if (v.startsWith('relabel:')) state[id] = {decision: 'relabel', new_class: v.slice(8)};
    else state[id] = {decision: v};
    refresh();
  }));
  document.getElementById('review-save').addEventListener('click', () => {
    const blob = new Blob([JSON.stringify(doc(), null, 1)], {type: 'application/json'});
    const a = document.createElement('a');
    a.href = URL.createObjectURL(blob);
    a.download = 'review-' + data.survey_id + '.json';
    document.body.appendChild(a); a.click(); a.remove();
    document.getElementById('review-status').textContent = 'saved ' + a.download;
  });
  refresh();
})();
"""


def review_controls(asset: dict) -> str:
    """The per-asset review control of report.html."""
    opts = ["<option value='unreviewed'>not reviewed</option>", "<option value='confirm'>confirm</option>",
            "<option value='reject'>reject (not this asset)</option>"]
    opts += [f"<option value='relabel:{c}'>re-label as {c}</option>" for c in CLASS_NAMES if c != asset["class"]]
    return f"<select class='review' data-asset='{html.escape(asset['id'])}'>{''.join(opts)}</select>"


def review_panel(data: dict) -> str:
    payload = json.dumps(data).replace("</", "<\\/")
    return (f"<h2>Review</h2><p>Confirm, reject or re-label each asset below, then <button id='review-save'>Save "
            f"review</button> <span id='review-count'></span> <span id='review-status'></span>. "
            f"<code>firebim review import review-{data['survey_id']}.json --frames FRAMES --out DATASET</code> turns "
            f"the saved file into training data for <code>firebim train</code>.</p>"
            f"<pre id='review-json' style='display:none'></pre>"
            f"<script type='application/json' id='review-data'>{payload}</script>")


