"""``flexarm bag``: inspect and repair rosbag2 bags (``ros2 bag info`` / ``reindex`` for our bags).

``flexarm bag info BAG [--json]``
    Topics, message counts, time span and the data-quality report of :func:`read_bag`
    (missing or empty topics, truncated files, stamp gaps, duplicates, …) without changing the
    bag. Exit code 0; 2 if the bag cannot be read.

``flexarm bag recover BAG``
    Close a bag whose writer died (``kill -9``, power loss, …): every MCAP storage file is cut at
    the end of its last complete record (the recorder's live summary tail and a torn record at
    the end are dropped) and gets its summary section and footer; ``metadata.yaml`` is rebuilt
    from the storage files. Messages written after the writer's last flush were never on disk
    and are lost; everything up to it is kept. A bag that is still being recorded (its storage
    file locked by a live writer) is refused. Prints one line per storage file. Exit code 0;
    2 on an error (not a bag, still recorded, not MCAP/sqlite3).

The recorder's bags open with rosbags and ``ros2 bag`` also before this repair (see
:mod:`flexarm_ros.io.bags`, "Crash safety"); ``recover`` turns them into closed bags.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from flexarm_ros.errors import BagError

__all__ = ["add_parser", "run_info", "run_recover"]

_NS = 1e9


def add_parser(subparsers: Any) -> argparse.ArgumentParser:  # noqa: ANN401 - private argparse type
    """Register ``flexarm bag`` with its ``info`` and ``recover`` subcommands."""
    parser = subparsers.add_parser(
        "bag", help="inspect or recover rosbag2 bags",
        description="Inspect (info) or repair (recover) a rosbag2 bag.",
    )
    sub = parser.add_subparsers(dest="bag_command", metavar="SUBCOMMAND", required=True)
    info = sub.add_parser("info", help="topics, counts and the data-quality report of a bag")
    info.add_argument("bag", type=Path, metavar="BAG", help="bag directory or storage file")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=run_info)
    recover = sub.add_parser(
        "recover", help="close a bag whose writer died (summary, footer, metadata.yaml)"
    )
    recover.add_argument("bag", type=Path, metavar="BAG", help="bag directory")
    recover.set_defaults(func=run_recover)
    return parser


def run_info(args: argparse.Namespace) -> int:
    """``flexarm bag info``: print topics, counts, span and issues; returns the exit code."""
    from flexarm_ros.io.bags import read_bag  # noqa: PLC0415 - keeps `flexarm --help` fast

    data = read_bag(args.bag, repair=False)
    topics = {
        name: {
            "type": topic.msgtype,
            "count": topic.count,
            "first_log_time": float(topic.log_time[0]) / _NS if topic.count else None,
            "last_log_time": float(topic.log_time[-1]) / _NS if topic.count else None,
        }
        for name, topic in sorted(data.topics.items())
    }
    issues = [{"kind": i.kind, "topic": i.topic, "message": i.message} for i in data.issues]
    if args.json:
        print(json.dumps({"bag": str(args.bag), "topics": topics, "issues": issues}, indent=2))
        return 0
    print(data.report())
    if not issues:
        print("  no problems found")
    return 0


def run_recover(args: argparse.Namespace) -> int:
    """``flexarm bag recover``: finish the storage files and rebuild metadata.yaml."""
    from flexarm_ros.io.bags import recover_with_notes  # noqa: PLC0415

    bag = Path(args.bag)
    if not bag.is_dir():
        msg = f"Bag {str(bag)!r} is not a directory (recover takes a bag directory)."
        raise BagError(msg)
    meta, notes = recover_with_notes(bag)
    for note in notes:
        print(note)
    print(f"wrote {meta}", file=sys.stdout)
    return 0
