"""Relation-based error (Kuemmerle et al. 2009) on synthetic trajectories with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from click.testing import CliRunner

from cli.relations_cmd import relations as relations_cmd
from muqi_graph.eval.relations import (
    Relations,
    evaluate_relations,
    relation_errors,
    write_relations,
)
from muqi_graph.io.trajectory import write_tum


def traj(n=50):
    t = 100.0 + 0.5 * np.arange(n)
    yaw = 0.05 * np.arange(n)
    xyz = np.column_stack([np.cos(yaw) * 3, np.sin(yaw) * 3, np.zeros(n)])
    q = np.column_stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)])
    return t, xyz, q, yaw


def true_relations(t, xyz, yaw, pairs):
    t1, t2, rx, rr = [], [], [], []
    for i, j in pairs:
        c, s = math.cos(yaw[i]), math.sin(yaw[i])
        d = xyz[j] - xyz[i]
        rx.append([c * d[0] + s * d[1], -s * d[0] + c * d[1], 0.0])
        rr.append([0.0, 0.0, yaw[j] - yaw[i]])
        t1.append(t[i])
        t2.append(t[j])
    return Relations(np.array(t1), np.array(t2), np.array(rx), np.array(rr))


def test_perfect_trajectory_has_zero_error():
    t, xyz, q, yaw = traj()
    rel = true_relations(t, xyz, yaw, [(i, i + 1) for i in range(49)] + [(0, 40)])
    e = relation_errors(t, xyz, q, rel)
    assert e.used == 50 and e.skipped == 0
    assert e.trans_mean < 1e-9 and e.rot_mean_deg < 1e-6


def test_known_errors():
    t, xyz, q, yaw = traj()
    pairs = [(i, i + 1) for i in range(49)]
    rel = true_relations(t, xyz, yaw, pairs)
    # references off by 0.1 m along x for even relations, 0.3 m along y for odd ones; 2 deg in yaw
    off = np.array([[0.1, 0, 0] if k % 2 == 0 else [0, 0.3, 0] for k in range(49)])
    rel.xyz = rel.xyz + off
    rel.rpy[:, 2] += math.radians(2.0)
    e = relation_errors(t, xyz, q, rel)
    te = np.where(np.arange(49) % 2 == 0, 0.1, 0.3)
    assert e.trans_mean == pytest.approx(te.mean(), abs=1e-9)
    assert e.trans_std == pytest.approx(te.std(), abs=1e-9)
    assert e.trans_sq_mean == pytest.approx((te**2).mean(), abs=1e-9)
    assert e.rot_mean_deg == pytest.approx(2.0, abs=1e-6)
    assert e.rot_std_deg == pytest.approx(0.0, abs=1e-6)
    assert e.rot_sq_mean_deg2 == pytest.approx(4.0, abs=1e-5)


def test_unmatched_times_are_skipped_and_interpolation():
    t, xyz, q, yaw = traj()
    rel = true_relations(t, xyz, yaw, [(0, 1), (2, 3)])
    rel.t2[1] = t[3] + 0.25  # between two poses
    e = relation_errors(t, xyz, q, rel, tolerance=0.01)
    assert e.used == 1 and e.skipped == 1
    # with interpolation the mid-time pose is used: a nonzero but small error (the reference is for t[3])
    e2 = relation_errors(t, xyz, q, rel, interpolate=True)
    assert e2.used == 2 and 0 < e2.trans_errors[1] < 0.1


def test_files_and_cli(tmp_path):
    t, xyz, q, yaw = traj()
    rel = true_relations(t, xyz, yaw, [(i, i + 2) for i in range(48)])
    rel.rpy[:, 2] += math.radians(1.0)
    tp, rp = tmp_path / "traj.tum", tmp_path / "rel.relations"
    write_tum(tp, np.round(t * 1e9).astype(np.int64), xyz, q)
    write_relations(rp, rel)
    e = evaluate_relations(tp, rp)
    assert e.used == 48 and e.rot_mean_deg == pytest.approx(1.0, abs=1e-4)
    r = CliRunner().invoke(relations_cmd, [str(tp), str(rp), "--json"])
    assert r.exit_code == 0, r.output
    assert '"used": 48' in r.output
