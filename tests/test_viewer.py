"""The interactive 3D viewer: a self-contained, bounded, deterministic fragment, and, in headless
Chromium (WebGL by SwiftShader), it draws, and two picks 3.000 m apart measure 3.000 m."""

from __future__ import annotations

import base64
import io
import json
import re
import socket
import threading
from collections.abc import Iterator
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from muqi_graph.errors import InputError
from muqi_graph.report.viewer import COARSE_POINTS, viewer_html

CHROMIUM = Path("/usr/bin/chromium")
GRID = np.array([512_345.678, 7_012_345.678, 312.5])  # E, N, RL: float32 would lose ~0.06 m
MARK_A = GRID + [1.25, 0.5, 0.0]  # on the floor, 3.000 m apart along x
MARK_B = MARK_A + [3.0, 0.0, 0.0]


def _drift(n_floor: int = 8000, seed: int = 3) -> np.ndarray:
    """A floor (10 x 5 m, z = 0) and two side walls (3 m high) in grid coordinates, plus the two
    markers as the last two points."""
    rng = np.random.default_rng(seed)
    floor = np.c_[rng.uniform(-5, 5, n_floor), rng.uniform(-2.5, 2.5, n_floor), np.zeros(n_floor)]
    m = n_floor // 2
    wall = np.c_[rng.uniform(-5, 5, m), np.full(m, 2.5), rng.uniform(0, 3, m)]
    wall2 = wall * [1, -1, 1]
    return np.vstack([floor, wall, wall2]) + GRID


def _cloud() -> np.ndarray:
    return np.vstack([_drift(), MARK_A, MARK_B])


def _box_mesh() -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.box(extents=(10.0, 5.0, 3.0))
    return np.asarray(m.vertices) + GRID + [0, 0, 1.5], np.asarray(m.faces)


def _data(doc: str) -> dict[str, Any]:
    blob = re.search(r'<script type="application/json" id="muqi-viewer-data">(.*?)</script>', doc)
    assert blob is not None
    return json.loads(blob.group(1))


def _f32(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype="<f4")


# ---------------------------------------------------------------- the fragment


def test_fragment_is_self_contained_and_keeps_grid_precision() -> None:
    cloud = _cloud()
    doc = viewer_html(cloud, _box_mesh(), title="drift <1>")
    assert "http" not in doc  # no CDN, no external src/href: works offline
    assert not re.search(r"""(src|href)\s*=\s*["']?[a-z]+:""", doc)
    assert doc.count("<script") == 2 and "muqiViewer" in doc and 'id="muqi-measure"' in doc
    assert "drift &lt;1&gt;" in doc
    d = _data(doc)
    origin = np.array(d["origin"])
    assert "local origin " + ", ".join(f"{x:.3f}" for x in origin) + " m" in doc
    pts = _f32(d["pos"]).reshape(-1, 3).astype(np.float64) + origin
    assert len(pts) == len(cloud) and d["levels"][-1] == len(cloud)
    # a permutation of the input, to float32 precision of the local offsets (well under 0.1 mm)
    key = np.lexsort(cloud.T)
    got = pts[np.lexsort(pts.T)]
    assert np.abs(got - cloud[key]).max() < 1e-4
    # while float32 grid coordinates would be off by centimetres
    assert np.abs(cloud.astype(np.float32).astype(np.float64) - cloud).max() > 0.01
    mesh = d["mesh"]
    assert len(_f32(mesh["pos"])) == 8 * 3
    idx = np.frombuffer(base64.b64decode(mesh["idx"]), dtype="<u4")
    assert len(idx) == 12 * 3 and idx.max() == 7


def test_size_is_bounded_by_max_points_and_deterministic() -> None:
    cloud = _drift(n_floor=60_000)
    big = viewer_html(cloud)
    small = viewer_html(cloud, max_points=1000)
    d = _data(small)
    assert len(_f32(d["pos"])) == 1000 * 3 and d["levels"] == [1000]
    assert len(small) < 40_000 + 1000 * 16 < len(big) / 5
    assert viewer_html(cloud, max_points=1000) == small  # deterministic
    assert viewer_html(cloud, max_points=1000, seed=1) != small
    # levels of detail: prefixes, coarse first
    lv = _data(big)["levels"]
    assert lv[-1] == len(cloud) and lv[0] <= COARSE_POINTS and lv == sorted(lv) and len(lv) >= 2


def test_mesh_is_decimated_to_max_triangles() -> None:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=2.0)  # 5120 triangles
    doc = viewer_html(
        np.zeros((0, 3)), (np.asarray(s.vertices) + GRID, np.asarray(s.faces)), max_triangles=1000
    )
    m = _data(doc)["mesh"]
    idx = np.frombuffer(base64.b64decode(m["idx"]), dtype="<u4")
    v = _f32(m["pos"]).reshape(-1, 3)
    assert 500 * 3 <= len(idx) <= 1000 * 3 and idx.max() == len(v) - 1
    r = np.linalg.norm(v.astype(np.float64) + _data(doc)["origin"] - GRID, axis=1)
    assert np.abs(r - 2.0).max() < 0.05  # still the sphere


def test_scalars_ranges_and_errors() -> None:
    cloud = _cloud()
    change = cloud[:, 0] - GRID[0]  # -5 .. 5 m: signed, diverging, symmetric range
    over = np.abs(change)
    over[:10] = np.nan
    d = _data(viewer_html(cloud, scalars={"change (m)": change, "over (m)": over}))
    names = [s["name"] for s in d["scalars"]]
    assert names == ["height (z, m)", "change (m)", "over (m)"]
    h, c, o = d["scalars"]
    assert h["data"] is None and h["lo"] + h["shift"] == pytest.approx(GRID[2], abs=1e-9)
    assert c["diverging"] and c["lo"] == pytest.approx(-c["hi"]) and 4.5 < c["hi"] <= 5.0
    assert not o["diverging"] and 0.0 <= o["lo"] < o["hi"] <= 5.0
    ov = _f32(o["data"])
    assert np.sum(ov < -1e37) == 10  # NaN travels as a sentinel, drawn grey
    with pytest.raises(InputError, match="scalar 'x' has 3 values"):
        viewer_html(cloud, scalars={"x": np.zeros(3)})
    with pytest.raises(InputError, match="nothing to show"):
        viewer_html(np.zeros((0, 3)))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        viewer_html(np.zeros((4, 2)))


# ---------------------------------------------------------------- in a real browser


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The page on a localhost http.server (free port); yields its address."""
    root = tmp_path_factory.mktemp("viewer")
    doc = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>viewer</title></head>"
        "<body style='margin:0;width:900px'>"
        + viewer_html(_cloud(), _box_mesh(), scalars={"x (m)": _cloud()[:, 0] - GRID[0]})
        + "</body></html>"
    )
    (root / "index.html").write_text(doc, encoding="utf-8")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    handler = partial(SimpleHTTPRequestHandler, directory=str(root))
    handler.log_message = lambda *a, **k: None  # type: ignore[attr-defined]
    srv = ThreadingHTTPServer(("127.0.0.1", port), handler)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    try:
        yield f"http://127.0.0.1:{port}/index.html"
    finally:
        srv.shutdown()
        srv.server_close()


def test_viewer_draws_and_measures_in_headless_chromium(served: str) -> None:
    if not CHROMIUM.exists():
        pytest.skip("/usr/bin/chromium absent (MUQI_BOOTSTRAP_BROWSER=1 scripts/bootstrap.sh)")
    from playwright import sync_api  # a test dependency (pyproject: test extra)

    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=str(CHROMIUM),
            headless=True,
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
                "--enable-unsafe-swiftshader",  # WebGL on the CPU (SwiftShader)
            ],
        )
        try:
            page = browser.new_page(viewport={"width": 900, "height": 800})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(served)
            page.wait_for_function(
                "window.muqiViewer && (window.muqiViewer.ready || window.muqiViewer.error)",
                timeout=15_000,
            )
            assert page.evaluate("window.muqiViewer.error") is None and not errors, errors
            assert page.evaluate("window.muqiViewer.count") == len(_cloud())
            # it drew something: pixels off the background, a screenshot that is not uniform
            full = page.evaluate("window.muqiViewer.nonBlankFraction()")
            assert full > 0.15, full
            shot = np.asarray(
                Image.open(io.BytesIO(page.locator("#muqi-canvas").screenshot())).convert("RGB"),
                dtype=float,
            )
            assert shot.std(axis=(0, 1)).max() > 10.0
            # the mesh alone draws too; off, fewer pixels are lit
            page.uncheck(".muqi-points")
            mesh_only = page.evaluate("window.muqiViewer.nonBlankFraction()")
            page.uncheck(".muqi-mesh")
            assert page.evaluate("window.muqiViewer.nonBlankFraction()") < 0.001
            page.check(".muqi-points")
            pts_only = page.evaluate("window.muqiViewer.nonBlankFraction()")
            assert mesh_only > 0.15 and 0.01 < pts_only < full
            # another colouring changes the picture
            before = page.locator("#muqi-canvas").screenshot()
            page.select_option(".muqi-colour", label="x (m)")
            page.evaluate("window.muqiViewer.render()")
            after = page.locator("#muqi-canvas").screenshot()
            assert before != after
            # two picks by world coordinates: 3.000 m; a third starts over
            got = page.evaluate(
                "([a, b]) => [window.muqiViewer.pickWorld(...a), "
                "window.muqiViewer.pickWorld(...b)]",
                [MARK_A.tolist(), MARK_B.tolist()],
            )
            assert np.abs(np.array(got) - [MARK_A, MARK_B]).max() < 1e-4
            text = page.text_content("#muqi-measure") or ""
            assert re.fullmatch(r"\d+\.\d{3} m", text), text
            assert float(text.split()[0]) == pytest.approx(3.0, abs=0.01)
            page.evaluate("p => window.muqiViewer.pickWorld(...p)", MARK_A.tolist())
            assert page.evaluate("window.muqiViewer.distance()") is None
            assert page.text_content("#muqi-measure") == "pick a second point"
            # real mouse: orbit by a drag (the markers move on screen), then click both markers
            a0 = page.evaluate("p => window.muqiViewer.project(...p)", MARK_A.tolist())
            page.mouse.move(450, 300)
            page.mouse.down()
            page.mouse.move(500, 320, steps=5)
            page.mouse.up()
            a1 = page.evaluate("p => window.muqiViewer.project(...p)", MARK_A.tolist())
            assert np.hypot(a1["x"] - a0["x"], a1["y"] - a0["y"]) > 10
            assert page.evaluate("window.muqiViewer.distance()") is None  # a drag is no pick
            page.evaluate("p => window.muqiViewer.pickWorld(...p)", MARK_B.tolist())
            for mark in (MARK_A, MARK_B):  # third pick starts over, then the second measures
                q = page.evaluate("p => window.muqiViewer.project(...p)", mark.tolist())
                page.mouse.click(q["x"], q["y"])
            picks = np.array(page.evaluate("window.muqiViewer.picks()"))
            assert np.abs(picks - [MARK_A, MARK_B]).max() < 1e-4, picks
            text = page.text_content("#muqi-measure") or ""
            assert float(text.split()[0]) == pytest.approx(3.0, abs=0.01), text
        finally:
            browser.close()
