"""g2o pose-graph files: exact round trips on the real data sets, and one-line errors for bad files."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from muqi_graph.errors import InputError, OutputError
from muqi_graph.io.g2o import Edge, PoseGraph, format_g2o, read_g2o, write_g2o

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def real_file(name: str) -> Path:
    path = REAL / name
    if not path.is_file():
        pytest.skip("shared data not present")
    return path


def count_tags(path: Path) -> dict[str, int]:
    """A plain 'grep -c' per tag, independent of the reader."""
    counts: dict[str, int] = {}
    for line in path.read_text().splitlines():
        tokens = line.split()
        if tokens and not tokens[0].startswith("#"):
            counts[tokens[0]] = counts.get(tokens[0], 0) + 1
    return counts


def assert_same_graph(a: PoseGraph, b: PoseGraph, exact: bool = True) -> None:
    same = np.array_equal if exact else (lambda x, y: np.allclose(x, y, rtol=0.0, atol=1e-14))
    assert a.kind == b.kind
    assert list(a.poses) == list(b.poses)
    assert all(same(a.poses[k], b.poses[k]) for k in a.poses)
    assert len(a.edges) == len(b.edges)
    for ea, eb in zip(a.edges, b.edges):
        assert (ea.i, ea.j) == (eb.i, eb.j)
        assert same(ea.measurement, eb.measurement)
        assert np.array_equal(ea.information, eb.information)
    assert a.fixed == b.fixed


@pytest.mark.parametrize("name", ["manhattan.g2o", "killian.g2o"])
def test_real_round_trip(name: str, tmp_path: Path) -> None:
    path = real_file(name)
    counts = count_tags(path)
    graph = read_g2o(path)
    assert graph.kind == "SE2"
    assert len(graph.poses) == counts["VERTEX_SE2"]
    assert len(graph.edges) == counts["EDGE_SE2"]
    assert graph.fixed == set()
    assert not any(e.robust for e in graph.edges)
    assert all(np.array_equal(e.information, e.information.T) for e in graph.edges)
    out = tmp_path / name
    write_g2o(graph, out)
    back = read_g2o(out)
    assert_same_graph(graph, back)
    assert format_g2o(back) == out.read_text()  # writing is a fixed point


def test_manhattan_first_lines() -> None:
    graph = read_g2o(real_file("manhattan.g2o"))
    assert np.array_equal(graph.poses[1], [1.03039, 0.0113498, -0.0129577])
    e = graph.edges[0]
    assert (e.i, e.j) == (0, 1)
    assert np.array_equal(e.measurement, [1.03039, 0.0113498, -0.0129577])
    assert np.array_equal(e.information, np.eye(3) * 44.7214)


def se3_graph() -> PoseGraph:
    rng = np.random.default_rng(3)
    poses = {}
    for k in range(5):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        T[:3, 3] = rng.normal(size=3) * 10
        poses[k * 2] = T
    ids = list(poses)
    edges = []
    for a, b in zip(ids, ids[1:] + ids[:1]):
        A = rng.normal(size=(6, 6))
        edges.append(Edge(a, b, np.linalg.inv(poses[a]) @ poses[b], A @ A.T + 6 * np.eye(6)))
    return PoseGraph("SE3", poses, edges, {0, 4})


def test_se3_round_trip(tmp_path: Path) -> None:
    graph = se3_graph()
    out = tmp_path / "g.g2o"
    write_g2o(graph, out)
    text = out.read_text()
    assert text.count("VERTEX_SE3:QUAT") == 5 and text.count("EDGE_SE3:QUAT") == 5
    assert "FIX 0\nFIX 4\n" in text
    back = read_g2o(out)
    assert_same_graph(graph, back, exact=False)  # rotations pass through a quaternion
    # and the text itself is a fixed point after one pass
    out2 = tmp_path / "g2.g2o"
    write_g2o(back, out2)
    assert_same_graph(back, read_g2o(out2), exact=False)


def test_se3_quaternion_convention(tmp_path: Path) -> None:
    # 90 deg about +Z: qz = qw = sqrt(0.5), in the order x y z qx qy qz qw
    s = float(np.sqrt(0.5))
    path = tmp_path / "q.g2o"
    path.write_text(f"VERTEX_SE3:QUAT 0 1 2 3 0 0 {s!r} {s!r}\n")
    T = read_g2o(path).poses[0]
    assert np.allclose(T[:3, 3], [1, 2, 3])
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0])


def test_file_objects_comments_fix() -> None:
    text = (
        "# a comment\n\n  # indented comment\n"
        "VERTEX_SE2 3 0 0 0\r\n"
        "VERTEX_SE2 7\t1 0 0.5\n"
        "FIX 3\n"
        "EDGE_SE2 3 7 1 0 0.5 1 0 0 2 0 3\n"
    )
    graph = read_g2o(io.StringIO(text))
    assert list(graph.poses) == [3, 7] and graph.fixed == {3}
    assert np.array_equal(graph.edges[0].information, np.diag([1.0, 2.0, 3.0]))
    buf = io.StringIO()
    write_g2o(graph, buf)
    assert_same_graph(graph, read_g2o(io.StringIO(buf.getvalue())))


def test_write_refuses_existing(tmp_path: Path) -> None:
    graph = read_g2o(io.StringIO("VERTEX_SE2 0 0 0 0\n"))
    out = tmp_path / "g.g2o"
    out.write_text("keep me\n")
    with pytest.raises(OutputError, match="exists"):
        write_g2o(graph, out)
    assert out.read_text() == "keep me\n"
    write_g2o(graph, out, overwrite=True)
    assert out.read_text() == "VERTEX_SE2 0 0.0 0.0 0.0\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.g2o"]  # no temporary left behind
    with pytest.raises(OutputError, match="folder"):
        write_g2o(graph, tmp_path, overwrite=True)
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match="cannot write"):
        write_g2o(graph, tmp_path / "file" / "g.g2o")


V2 = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n"
E2 = "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n"
V3 = "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 1 0 0 0 0 0 1\n"
I6 = "1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 1"

BAD_FILES = [
    # (content, line of the error, words the message must contain)
    (V2 + "EDGE_SE2 0 1 1 0 0 1 0\n", 3, "EDGE_SE2 needs 11 numbers, got 7"),
    ("VERTEX_SE2 0 0 0\n", 1, "VERTEX_SE2 needs 4 numbers, got 3"),
    (V2 + "EDGE_SE2 0 1 1 zero 0 1 0 0 1 0 1\n", 3, "'zero' is not a number"),
    ("VERTEX_SE2 0 0 nan 0\n", 1, "'nan' is not finite"),
    ("VERTEX_SE2 0 inf 0 0\n", 1, "'inf' is not finite"),
    ("VERTEX_SE2 1.5 0 0 0\n", 1, "vertex id must be an integer, got '1.5'"),
    ("VERTEX_SE2 -1 0 0 0\n", 1, "must not be negative"),
    (V2 + "EDGE_SE2 0 5 1 0 0 1 0 0 1 0 1\n", 3, "vertex 5, which is not defined"),
    (V2 + "EDGE_SE2 1 1 1 0 0 1 0 0 1 0 1\n", 3, "connects vertex 1 to itself"),
    (V2 + E2 + "EDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n", 4, "not positive definite"),
    (V2 + "EDGE_SE2 0 1 1 0 0 1 2 0 1 0 1\n", 3, "not positive definite"),  # |I12| > sqrt(I11 I22)
    (V2 + "EDGE_SE2 0 1 1 0 0 0 0 0 0 0 0\n", 3, "not positive definite"),
    (V2 + "VERTEX_SE2 0 5 5 5\n", 3, "duplicate vertex id 0 (first defined on line 2)"),
    (V2 + "VERTEX_SE3:QUAT 2 0 0 0 0 0 0 1\n", 3, "mixing SE2 and SE3"),
    (V3 + E2, 3, "mixing SE2 and SE3"),
    (V2 + "FIX 9\n", 3, "FIX refers to vertex 9"),
    (V2 + "FIX\n", 3, "FIX needs at least one vertex id"),
    (V2 + "VERTEX_SE2_BANANA 0 1 2\n", 3, "unknown tag 'VERTEX_SE2_BANANA'"),
    (V2 + "VERTEX_XY 5 1 2\n", 3, "landmarks are not supported"),
    (V2 + "EDGE_SE2_XY 0 5 1 2 1 0 1\n", 3, "landmarks are not supported"),
    ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 2\n", 1, "quaternion (qx qy qz qw) has norm 2"),
    ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0\n", 1, "VERTEX_SE3:QUAT needs 8 numbers, got 7"),
    (V3 + "EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 1 0 0\n", 3, "EDGE_SE3:QUAT needs 30 numbers, got 12"),
    (
        V3 + "EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 " + I6.replace("1", "-1", 1) + "\n",
        3,
        "not positive definite",
    ),
]


@pytest.mark.parametrize(("content", "lineno", "words"), BAD_FILES)
def test_bad_files(content: str, lineno: int, words: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.g2o"
    path.write_text("# header\n" + content)  # the header shifts every line by one
    with pytest.raises(InputError) as info:
        read_g2o(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}:{lineno + 1}: "), msg
    assert words in msg, msg


def test_good_se3_edge_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "ok.g2o"
    path.write_text(V3 + "EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 " + I6 + "\n")
    graph = read_g2o(path)
    assert graph.kind == "SE3" and np.array_equal(graph.edges[0].information, np.eye(6))
    assert np.array_equal(graph.edges[0].measurement[:3, 3], [1, 0, 0])


@pytest.mark.parametrize("content", ["", "\n\n", "# only a comment\n", "FIX 0\n"])
def test_empty_files(content: str, tmp_path: Path) -> None:
    path = tmp_path / "empty.g2o"
    path.write_text(content)
    with pytest.raises(InputError) as info:
        read_g2o(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}") and "\n" not in msg
    assert "no VERTEX_SE2 or VERTEX_SE3:QUAT lines" in msg


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        read_g2o(tmp_path / "missing.g2o")
    with pytest.raises(InputError, match="cannot read"):
        read_g2o(tmp_path)
    path = tmp_path / "binary.g2o"
    path.write_bytes(b"VERTEX_SE2 0 0 0 0\n\xff\xfe\x00\n")
    with pytest.raises(InputError, match=r"binary\.g2o:2: not UTF-8"):
        read_g2o(path)
