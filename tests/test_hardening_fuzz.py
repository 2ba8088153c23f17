"""Property-based fuzzing of every text loader: nothing but VisposeError escapes."""

import os
import tempfile
from pathlib import Path

import pytest
from fuzz_loaders import LOADERS, mutated
from hypothesis import HealthCheck, given, settings

from vispose.errors import VisposeError

EXAMPLES = int(os.environ.get("VISPOSE_FUZZ_EXAMPLES", "2000"))


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_seed_is_valid(name, tmp_path):
    filename, seed, loader = LOADERS[name]
    (tmp_path / filename).write_text(seed)
    loader(tmp_path / filename)


@pytest.mark.parametrize("name", sorted(LOADERS))
def test_fuzz_loader(name):
    filename, seed, loader = LOADERS[name]
    folder = Path(tempfile.mkdtemp(prefix="fuzz-"))
    target = folder / filename

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    @given(mutated(seed))
    def check(data: bytes) -> None:
        target.write_bytes(data)
        try:
            loader(target)
        except VisposeError as exc:
            assert "\n" not in str(exc)

    check()
