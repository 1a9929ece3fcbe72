"""Property tests of every reader on malformed input (quick form; see ``cases.py``).

Each test draws the integers that choose a mutation and hands them to the case of its reader; a
case fails (FuzzFailure) when the reader raises anything but a one-line MuqiError naming the
file, or hangs.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from . import cases
from .conftest import fresh_dir

INT = st.integers(min_value=0, max_value=2**31 - 1)
SMALL = st.integers(min_value=0, max_value=63)

pytestmark = pytest.mark.timeout(120)


@settings(settings.get_profile("muqi-fuzz"))
@given(op=SMALL, pos=INT, length=SMALL, seed=INT, where=INT)
def test_bag_bytes_truncated_or_corrupted(
    bag_corpus, tmp_path: Path, op, pos, length, seed, where
) -> None:
    cases.case_bag_bytes(bag_corpus, (op, pos, length, seed, where), fresh_dir(tmp_path, "b"))


@settings(settings.get_profile("muqi-fuzz"))
@given(topic=SMALL, action=SMALL, other=SMALL, seed=INT)
def test_bag_topics_wrong_types_payloads_empty(
    bag_corpus, tmp_path: Path, topic, action, other, seed
) -> None:
    cases.case_bag_topics(bag_corpus, (topic, action, other, seed), fresh_dir(tmp_path, "t"))


TEXT = dict(op=SMALL, a=INT, b=INT, c=INT)
# the text and mesh readers are cheap: twice the examples of the bag cases
CHEAP = settings(
    settings.get_profile("muqi-fuzz"),
    max_examples=2 * settings.get_profile("muqi-fuzz").max_examples,
)


@CHEAP
@given(**TEXT)
def test_carmen_logs(tmp_path: Path, op, a, b, c) -> None:
    cases.case_carmen(cases.carmen_corpus(), (op, a, b, c), fresh_dir(tmp_path, "c"))


@CHEAP
@given(se3=st.booleans(), **TEXT)
def test_g2o_files(tmp_path: Path, se3, op, a, b, c) -> None:
    corpus = cases.g2o_corpus_se3() if se3 else cases.g2o_corpus()
    cases.case_g2o(corpus, (op, a, b, c), fresh_dir(tmp_path, "g"))


@CHEAP
@given(**TEXT)
def test_route_yaml(tmp_path: Path, op, a, b, c) -> None:
    cases.case_route(cases.route_corpus(), (op, a, b, c), fresh_dir(tmp_path, "r"))


@CHEAP
@given(**TEXT)
def test_config_yaml(tmp_path: Path, op, a, b, c) -> None:
    cases.case_config(cases.config_corpus(), (op, a, b, c), fresh_dir(tmp_path, "y"))


MESHES = cases.mesh_corpus()


@CHEAP
@given(kind=SMALL, op=SMALL, pos=INT, length=SMALL, seed=INT)
def test_world_meshes(tmp_path: Path, kind, op, pos, length, seed) -> None:
    cases.case_mesh(MESHES, (kind, op, pos, length, seed), fresh_dir(tmp_path, "m"))


def test_the_property_catches_a_bad_reader(tmp_path: Path) -> None:
    """The harness itself: a stray exception, a two-line message and a nameless one all fail."""
    from muqi_graph.errors import InputError

    def boom() -> None:
        raise KeyError("x")

    def two_lines() -> None:
        raise InputError(f"{tmp_path}: a\nb")

    def nameless() -> None:
        raise InputError("something is wrong")

    for call in (boom, two_lines, nameless):
        with pytest.raises(cases.FuzzFailure):
            cases.run_reader(call, [str(tmp_path)], "self-test")
    assert (
        cases.run_reader(
            lambda: (_ for _ in ()).throw(InputError(f"{tmp_path}: bad")), [str(tmp_path)], "t"
        )
        == "error"
    )


@settings(settings.get_profile("muqi-fuzz"))
@given(**TEXT)
def test_bag_metadata_yaml(bag_corpus, tmp_path: Path, op, a, b, c) -> None:
    cases.case_bag_metadata(bag_corpus, (op, a, b, c), fresh_dir(tmp_path, "md"))


@CHEAP
@given(**TEXT)
def test_tum_trajectories(tmp_path: Path, op, a, b, c) -> None:
    cases.case_tum(cases.tum_corpus(), (op, a, b, c), fresh_dir(tmp_path, "tum"))


CLOUD = cases.cloud_corpus()


@CHEAP
@given(op=SMALL, pos=INT, length=SMALL, seed=INT, where=INT)
def test_run_folder_cloud_ply(tmp_path: Path, op, pos, length, seed, where) -> None:
    cases.case_cloud_ply(CLOUD, (op, pos, length, seed, where), fresh_dir(tmp_path, "ply"))
