"""ff_tools.recorder's command line, as bringup and the loops bench call it."""

from __future__ import annotations

from pathlib import Path

from ff_tools.cell import cell_children
from ff_tools.recorder import parse_args


def test_topics_after_the_hidden_topics_flag_are_the_topics():
    args = parse_args(["bag", "--include-hidden-topics", "/flange_pose", "/joint_states"])
    assert args.bag == Path("bag") and args.include_hidden_topics
    assert args.topics == ["/flange_pose", "/joint_states"]
    assert parse_args(["bag", "/a", "--compression", "zstd", "/b"]).topics == ["/a", "/b"]


def test_the_recorder_child_of_a_cell_with_topics_parses(tmp_path):
    (spec, *_) = cell_children(None, record=tmp_path / "bag", topics=["/flange_pose"],
                               state_publisher=False)
    assert spec.name == "recorder"
    args = parse_args(spec.argv[spec.argv.index("ff_tools.recorder") + 1:])
    assert args.topics == ["/flange_pose"] and args.include_hidden_topics
