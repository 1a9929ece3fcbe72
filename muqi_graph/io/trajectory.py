"""Trajectory files: TUM (evo's ``tum`` format) and KITTI poses.

TUM: one pose per line, ``timestamp tx ty tz qx qy qz qw``, timestamp in seconds (we write the
bag's epoch time with nanosecond digits; the text keeps full precision). KITTI: the first three
rows of each 4 x 4 pose, row-major, 12 numbers per line, no timestamps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from muqi_graph.errors import InputError


def write_tum(path: str | Path, t_ns: np.ndarray, xyz: np.ndarray, quat: np.ndarray) -> None:
    """Write a TUM file: ``t_ns`` (M,) int ns, ``xyz`` (M, 3) m, ``quat`` (M, 4) x, y, z, w."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    with open(path, "w", encoding="ascii") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, p, q in zip(t_ns, xyz, quat):
            f.write(
                f"{t // 1_000_000_000}.{t % 1_000_000_000:09d} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} "
                f"{q[0]:.12f} {q[1]:.12f} {q[2]:.12f} {q[3]:.12f}\n"
            )


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM file: (t (M,) float64 s, xyz (M, 3), quat (M, 4) x, y, z, w).

    Raises:
        InputError: a line does not have 8 numbers (names the file and line).
    """
    rows = []
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read trajectory: {exc}") from None
    for n, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(
                f"{p}:{n}: expected 8 numbers (t tx ty tz qx qy qz qw), got {len(parts)}"
            )
        try:
            rows.append([float(v) for v in parts])
        except ValueError:
            raise InputError(f"{p}:{n}: not a number in {s!r}") from None
    if not rows:
        raise InputError(f"{p}: no poses")
    a = np.array(rows)
    return a[:, 0], a[:, 1:4], a[:, 4:8]


def write_kitti(path: str | Path, poses: list[np.ndarray] | np.ndarray) -> None:
    """Write KITTI poses: each (4, 4) pose as its 3 x 4 upper part, row-major."""
    with open(path, "w", encoding="ascii") as f:
        for T in poses:
            f.write(" ".join(f"{v:.9e}" for v in np.asarray(T)[:3, :4].ravel()) + "\n")
