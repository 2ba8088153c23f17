"""``vispose``: tag SLAM, rendering, annotation and export for fisheye image sequences."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from vispose.cli.framework import run_cli

DESCRIPTION = "VisPose: 6D object pose annotation on fisheye image sequences."


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli("vispose", "vispose.cli", DESCRIPTION, argv)


if __name__ == "__main__":
    sys.exit(main())
