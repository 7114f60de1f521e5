"""Review closes the loop: verdicts given in the report, in a real browser, become a training set."""
from __future__ import annotations

import json
import os
import pathlib
import shutil
import time

import numpy as np
import pytest

from firebim.review import ReviewError, import_review, load_review

ROOT = pathlib.Path(__file__).resolve().parent.parent
CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")


@pytest.fixture(scope="module")
def smoke_report(tmp_path_factory):
    """A smoke-scene survey's deliverables written from its ground truth, plus one false positive."""
    from firebim.bim_writer.stage import write_outputs
    from firebim.world.scene import quick_smoke
    from firebim.world.synth import synth
    d = tmp_path_factory.mktemp("smoke")
    synth(quick_smoke(8.0, 1.0), d / "survey")
    gt = json.loads((d / "survey" / "gt.json").read_text())["assets"]
    poses = {f["name"]: np.array(f["world_from_camera"]) for f in
             json.loads((d / "survey" / "poses.json").read_text())["frames"]}
    assets = [{"id": a["id"], "class": a["class"], "position_m": a["position_m"], "confidence": 0.9,
               "frames": list(poses), "observations": len(poses), "method": "triangulation"} for a in gt]
    # a false positive: a "fire call point" on a bare stretch of wall
    assets.append({"id": "FP1", "class": "fire_call_point", "position_m": [5.0, 0.02, 1.4], "confidence": 0.4,
                   "frames": list(poses), "observations": 3, "method": "triangulation"})
    write_outputs(str(d / "survey" / "model.ifc"), d / "out", assets, "smoke-review",
                  {"method": "control frames", "frames": 3, "rms_m": 0.01, "scale": 1.0},
                  frame_images=None, poses_model=poses,
                  models=[{"name": "m.onnx", "sha256": "ab" * 32, "classes": ["fire_extinguisher"],
                           "verifier": {"name": "v.onnx", "sha256": "cd" * 32}}])
    return d


@pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="chromium and chromedriver are not installed")
def test_a_review_in_headless_chromium_becomes_a_dataset_with_both_edits(smoke_report, tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select
    os.environ["SE_OFFLINE"] = "true"
    opts = Options()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-dev-shm-usage", f"--user-data-dir={tmp_path / 'profile'}"):
        opts.add_argument(arg)
    opts.add_experimental_option("prefs", {"download.default_directory": str(tmp_path / "dl"),
                                           "download.prompt_for_download": False})
    drv = webdriver.Chrome(service=Service(DRIVER), options=opts)
    try:
        drv.get((smoke_report / "out" / "report.html").as_uri())
        inv = json.loads((smoke_report / "out" / "inventory.json").read_text())["assets"]
        ext = next(a["id"] for a in inv if a["class"] == "fire_extinguisher")
        Select(drv.find_element(By.CSS_SELECTOR, "select[data-asset='FP1']")).select_by_value("reject")
        Select(drv.find_element(By.CSS_SELECTOR, f"select[data-asset='{ext}']")).select_by_value(
            "relabel:fire_hose_reel")
        assert drv.find_element(By.ID, "review-count").text == f"2 of {len(inv)} reviewed"
        drv.find_element(By.ID, "review-save").click()
        saved = tmp_path / "dl" / "review-smoke-review.json"
        deadline = time.time() + 20
        while not saved.exists() and time.time() < deadline:
            time.sleep(0.2)
        assert drv.find_element(By.ID, "review-status").text == "saved review-smoke-review.json"
        shown = json.loads(drv.execute_script("return document.getElementById('review-json').textContent"))
    finally:
        drv.quit()
    print(f"review file downloaded by the browser: {saved.exists()}")
    review = saved if saved.exists() else tmp_path / "review.json"
    if not saved.exists():  # headless builds without downloads: the page shows the same document
        review.write_text(json.dumps(shown))
    doc = load_review(review)
    by_id = {a["id"]: a for a in doc["assets"]}
    assert by_id["FP1"]["decision"] == "reject"
    assert by_id[ext]["decision"] == "relabel" and by_id[ext]["new_class"] == "fire_hose_reel"
    res = import_review(review, smoke_report / "survey" / "frames", tmp_path / "ds")
    assert res["decisions"]["reject"] == 1 and res["decisions"]["relabel"] == 1 and res["images"] >= 4
    names = [ln.split(":")[1].strip() for ln in (tmp_path / "ds" / "data.yaml").read_text().splitlines()
             if ln.startswith("  ")]
    labels = {p.name: [names[int(ln.split()[0])] for ln in p.read_text().splitlines()]
              for p in (tmp_path / "ds" / "labels" / "train").glob("*.txt")}
    fp_views = [v for k, v in labels.items() if "_FP1_" in k]
    ext_views = [v for k, v in labels.items() if f"_{ext}_" in k]
    assert fp_views and all("fire_call_point" not in v for v in fp_views)  # the rejection: a hard negative
    assert ext_views and all("fire_hose_reel" in v for v in ext_views)     # the re-label: its new class
    # the dataset is one firebim train accepts
    from firebim.usertrain import build_dataset
    conv = build_dataset(tmp_path / "ds", tmp_path / "train-ds")
    assert conv["instances"]["train"]["fire_hose_reel"] + conv["instances"]["val"]["fire_hose_reel"] >= len(ext_views)


def test_report_embeds_the_review_page_and_bad_review_files_are_named(smoke_report, tmp_path):
    html = (smoke_report / "out" / "report.html").read_text()
    assert "id='review-data'" in html and "select class='review' data-asset='FP1'" in html
    assert "sha256 <code>" + "ab" * 32 in html
    # the verifier that re-judged the detections is named with its model, in the report, inventory and IFC
    assert "re-judged by v.onnx (sha256 <code>" + "cd" * 32 in html
    inv = json.loads((smoke_report / "out" / "inventory.json").read_text())
    assert inv["models"][0]["verifier"] == {"name": "v.onnx", "sha256": "cd" * 32}
    import ifcopenshell
    import ifcopenshell.util.element as el
    f = ifcopenshell.open(str(smoke_report / "out" / "enriched.ifc"))
    labels = {el.get_psets(e).get("Pset_FirebimDetection", {}).get("Model") for e in f.by_type("IfcProduct")}
    assert f"m.onnx sha256:{'ab' * 32} + verifier v.onnx sha256:{'cd' * 32}" in labels
    (tmp_path / "r.json").write_text('{"schema": "something/else"}')
    with pytest.raises(ReviewError, match="not a review file"):
        load_review(tmp_path / "r.json")
    data = html.split("id='review-data'>")[1].split("</script>")[0]
    doc = json.loads(data)
    doc["assets"][0].update(decision="relabel", new_class="fire_hydrant")
    (tmp_path / "r2.json").write_text(json.dumps(doc))
    with pytest.raises(ReviewError, match="re-labelled as 'fire_hydrant', not one of the 15"):
        load_review(tmp_path / "r2.json")
    doc["assets"][0].update(decision="confirm")
    (tmp_path / "r3.json").write_text(json.dumps(doc))
    with pytest.raises(ReviewError, match="frames not found in"):
        import_review(tmp_path / "r3.json", tmp_path / "no-frames", tmp_path / "ds")
