import os
import signal
import subprocess
import sys
import textwrap

import pytest

from vispose.errors import VisposeError
from vispose.io_utils import atomic_write, load_json, resolve_inside, save_json
from vispose.keyed import load_yaml


def test_resolve_inside(tmp_path):
    (tmp_path / "a").mkdir()
    assert resolve_inside(tmp_path, "a/b.png") == (tmp_path / "a" / "b.png").resolve()
    for bad in ("../x.png", "/etc/passwd", "a/../../x", "", "a\x00b"):
        with pytest.raises(VisposeError):
            resolve_inside(tmp_path, bad)
    assert resolve_inside(tmp_path, "../x.png", allow_outside=True) == (tmp_path.parent / "x.png").resolve()


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "out.json"
    save_json(target, {"v": 1})
    with pytest.raises(RuntimeError):
        with atomic_write(target) as f:
            f.write('{"v": 2')
            raise RuntimeError("crash mid-write")
    assert load_json(target) == {"v": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]  # no temp file left behind


def test_atomic_write_survives_sigkill(tmp_path):
    """A process killed while writing never leaves a half-written file under the real name."""
    target = tmp_path / "data.json"
    save_json(target, {"old": True})
    script = textwrap.dedent(
        f"""
        import time
        from vispose.io_utils import atomic_write
        with atomic_write({str(target)!r}) as f:
            f.write('{{"new": ')
            f.flush()
            print("writing", flush=True)
            time.sleep(30)
            f.write('true}}')
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert load_json(target) == {"old": True}


def test_loaders_name_the_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{\n "a": 1,\n }')
    with pytest.raises(VisposeError, match=r"bad.json:3"):
        load_json(bad)
    y = tmp_path / "bad.yaml"
    y.write_text("a: 1\nb: [1, 2\n")
    with pytest.raises(VisposeError, match=r"bad.yaml:\d+: malformed YAML"):
        load_yaml(y)
    with pytest.raises(VisposeError, match="not found"):
        load_json(tmp_path / "missing.json")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(VisposeError, match="not UTF-8"):
        load_yaml(tmp_path / "bin.yaml")
