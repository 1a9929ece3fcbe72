"""report.html: every section present, images embedded and not blank, opens in headless Chromium."""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from muqi_graph.recon.export import write_mesh_ply
from muqi_graph.report.html import SECTIONS, build_report
from muqi_graph.sim.worlds import build_world
from tests.test_eval_map import _fake_run


def _images(doc: str) -> dict[str, np.ndarray]:
    out = {}
    for alt, data in re.findall(r'<img alt="([^"]+)" src="data:image/png;base64,([^"]+)"', doc):
        out[alt] = np.asarray(
            Image.open(io.BytesIO(base64.b64decode(data))).convert("L"), dtype=float
        )
    return out


@pytest.fixture
def run_folder(box_drive_bag, tmp_path: Path) -> tuple[Path, Path]:  # noqa: ANN001
    bag, _ = box_drive_bag
    run = _fake_run(tmp_path, bag)
    w = build_world("box")
    write_mesh_ply(run / "mesh.ply", w.vertices, w.triangles)
    (run / "config.yaml").write_text("recon:\n  voxel: 0.01\n", encoding="utf-8")
    (run / "metrics.json").write_text(
        json.dumps(
            {
                "bag": str(bag),
                "scans": 300,
                "sweeps": 4,
                "loops_accepted": 1,
                "loop_candidates": 1,
                "timings_s": {"ingest": 0.5, "graph": 0.1},
                "recon": {"timings_s": {"fusion": 1.0, "mesh": 2.0}},
                "peak_memory_mb": {"ingest": 300.0},
            }
        ),
        encoding="utf-8",
    )
    (run / "sweeps_tum.txt").write_text(
        "".join(
            f"{t} {x} 0 0 0 0 0 1\n" for t, x in ((1.0, 0.0), (2.0, 0.1), (3.0, 0.2), (4.0, 0.0))
        ),
        encoding="utf-8",
    )
    return run, bag


def test_report_has_every_section_and_real_images(run_folder: tuple[Path, Path]) -> None:
    run, _ = run_folder
    path, fig = build_report(run, samples=20_000)
    doc = path.read_text(encoding="utf-8")
    for s in SECTIONS:
        assert f'<section id="{s}">' in doc, s
    assert 'src="file:' not in doc and "http" not in doc  # self-contained
    imgs = _images(doc)
    for alt in (
        "trajectory plot",
        "plan slice",
        "cloud views",
        "mesh view",
        "c2m_hist",
        "walls_hist",
        "e_ape",
        "timings",
    ):
        assert alt in imgs, alt
        assert imgs[alt].std() > 5.0, f"{alt} is blank"
    assert "voxel: 0.01" in doc and "world box" in doc
    assert fig["map"]["world"] == "box"


def test_report_without_ground_truth_says_so(run_folder: tuple[Path, Path]) -> None:
    run, _ = run_folder
    m = json.loads((run / "metrics.json").read_text())
    m.pop("bag")
    (run / "metrics.json").write_text(json.dumps(m))
    path, fig = build_report(run, samples=20_000)
    doc = path.read_text(encoding="utf-8")
    assert "not computed: trajectory: no bag given" in doc
    assert "no ground truth: estimate only" in doc
    assert "cloud views" in _images(doc)  # the rest is still there


@pytest.mark.slow  # ~12 s: two Chromium launches
@pytest.mark.skipif(
    shutil.which("chromium") is None,
    reason="headless Chromium not installed (scripts/bootstrap.sh)",
)
def test_report_renders_in_headless_chromium(run_folder: tuple[Path, Path], tmp_path: Path) -> None:
    run, _ = run_folder
    path, _ = build_report(run, samples=20_000)
    shot = tmp_path / "shot.png"
    proc = subprocess.run(
        [
            "chromium",
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--window-size=1200,5000",
            f"--screenshot={shot}",
            path.resolve().as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert img.shape == (5000, 1200)
    # the page is not blank: the embedded plots put dark pixels all the way down
    rows_with_ink = np.mean(img.min(axis=1) < 128)
    assert rows_with_ink > 0.3
    dom = subprocess.run(
        [
            "chromium",
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--dump-dom",
            path.resolve().as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    assert all(f'id="{s}"' in dom for s in SECTIONS)


def test_report_viewer_offers_the_survey_colourings(run_folder: tuple[Path, Path]) -> None:
    from muqi_graph.recon.export import read_cloud_ply
    from muqi_graph.report.survey_scalars import OVERBREAK_NAME
    from muqi_graph.survey.overbreak import write_signed_cloud_ply
    from tests.test_viewer import _data, _f32

    run, _ = run_folder
    pts = read_cloud_ply(run / "cloud.ply")[0]
    (run / "survey").mkdir()
    write_signed_cloud_ply(run / "survey" / "overbreak_cloud.ply", pts, pts[:, 0] - pts[:, 0].min())
    path, _ = build_report(run, samples=20_000)
    scalars = _data(path.read_text(encoding="utf-8"))["scalars"]
    assert [s["name"] for s in scalars] == ["height (z, m)", OVERBREAK_NAME]
    vals = _f32(scalars[1]["data"])
    assert len(vals) == len(pts) and vals.min() >= 0.0 and vals.max() > 0.1  # every point found
