"""``python -m curator.sources FILE...``: list each recording's topics, types and message counts
(a LeRobot dataset folder: its layout, fps, episodes and features)."""

from __future__ import annotations

import sys

from pathlib import Path

from curator.sources import SourceError, describe_recording
from curator.sources.lerobot import INFO, describe_dataset


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python -m curator.sources RECORDING|DATASET [...]", file=sys.stderr)
        return 2
    status = 0
    for path in argv:
        if not Path(path).exists():
            print(f"error: {path}: no such file or folder (give a ROS 1 .bag, a .mcap file, a ROS 2 bag folder or a LeRobot "
                  f"dataset folder holding {INFO}; relative paths are relative to the current directory)", file=sys.stderr)
            status = 1
            continue
        try:
            print(describe_dataset(path) if (Path(path) / INFO).is_file() else describe_recording(path))
        except (SourceError, OSError) as err:  # a message naming the file, never a traceback
            print(f"error: {err}", file=sys.stderr)
            status = 1
    return status


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
