"""``uwhandles``: synthetic data, statistics, crops, metrics and training for UWHandles."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from vispose.cli.framework import run_cli

DESCRIPTION = "UWHandles: dataset toolkit for 6D pose estimation on underwater fisheye images."


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli("uwhandles", "uwhandles.cli", DESCRIPTION, argv)


if __name__ == "__main__":
    sys.exit(main())
