"""Run a Python module or script as if some packages were not installed.

    python3 bench/without_modules.py trimesh,moderngl,rtree,zlib_ng -m uwhandles train ...

The GPU machines this project can use lack moderngl, trimesh, rtree and zlib-ng
(``bench/gpu_pilot.sh``); on a machine that has them this proves, before a lease is spent, that a
command does not need them: importing one (or a submodule) raises ``ModuleNotFoundError``, as it would there.
"""

from __future__ import annotations

import importlib.abc
import runpy
import sys
from collections.abc import Sequence
from typing import Any


class _Blocker(importlib.abc.MetaPathFinder):
    def __init__(self, names: set[str]) -> None:
        self.names = names

    def find_spec(self, fullname: str, path: Sequence[str] | None, target: Any = None) -> None:
        if fullname.split(".")[0] in self.names:
            raise ModuleNotFoundError(
                f"No module named {fullname!r} (hidden by bench/without_modules.py)", name=fullname
            )
        return None


def main(argv: list[str]) -> None:
    if len(argv) < 2:
        raise SystemExit("usage: without_modules.py NAME[,NAME...] (-m MODULE | SCRIPT) [ARGS...]")
    names = {n.strip() for n in argv[0].split(",") if n.strip()}
    for name in list(sys.modules):
        if name.split(".")[0] in names:
            del sys.modules[name]
    sys.meta_path.insert(0, _Blocker(names))
    if argv[1] == "-m":
        sys.argv = [argv[2], *argv[3:]]
        runpy.run_module(argv[2], run_name="__main__", alter_sys=True)
    else:
        sys.argv = argv[1:]
        runpy.run_path(argv[1], run_name="__main__")


if __name__ == "__main__":
    main(sys.argv[1:])
