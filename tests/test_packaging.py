"""Shaders and models are found from a built wheel installed in a fresh virtual environment (and it ships py.typed)."""

import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _venv_seeing_this_interpreter(venv: Path) -> Path:
    """A fresh virtual environment whose only third-party packages are the running interpreter's.

    ``venv --system-site-packages`` is not that: run from inside a virtualenv it exposes the *base*
    Python's packages, not the virtualenv's (where the README's install put them). So the new
    environment gets a ``.pth`` file naming the running interpreter's site folders instead (plain
    path lines: their own ``.pth`` files, such as the editable install of this project, are not
    processed, so ``vispose`` comes from the wheel alone)."""
    import site

    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout.strip()
    ours = [p for p in site.getsitepackages() + [site.getusersitepackages()] if Path(p).is_dir()]
    (Path(purelib) / "_outer_site.pth").write_text("".join(p + "\n" for p in ours))
    return py


@pytest.mark.slow
def test_wheel_in_fresh_venv_finds_shaders_and_models(tmp_path):
    wheels = tmp_path / "wheels"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = wheels.glob("vispose-*.whl")
    with zipfile.ZipFile(wheel) as zf:  # PEP 561: both packages are typed
        assert {"vispose/py.typed", "uwhandles/py.typed"} <= set(zf.namelist())
    venv = tmp_path / "venv"
    py = _venv_seeing_this_interpreter(venv)
    subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-deps", "--ignore-installed", str(wheel)], check=True, timeout=300
    )
    probe = textwrap.dedent(
        """
        import vispose, pathlib
        from vispose.resources import shaders_dir, assets_dir
        from vispose.models import default_registry
        pkg = pathlib.Path(vispose.__file__).parent
        assert shaders_dir() == pkg / "shaders", shaders_dir()
        assert assets_dir() == pkg / "assets", assets_dir()
        assert any(shaders_dir().glob("*.glsl")), "no shaders in the wheel"
        reg = default_registry()
        for name in reg.names():
            assert len(reg.get(name).load_mesh().faces) > 0
        import numpy, trimesh
        print("DEPS", numpy.__file__, trimesh.__file__)
        print("OK", pkg)
        """
    )
    out = subprocess.run([str(py), "-c", probe], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "site-packages" in out.stdout
    import numpy
    import trimesh

    # the dependencies are the running interpreter's (a virtualenv's own, when the suite runs in one)
    assert out.stdout.split("DEPS ", 1)[1].split()[:2] == [numpy.__file__, trimesh.__file__], out.stdout
    cli = subprocess.run([str(venv / "bin" / "vispose"), "--help"], capture_output=True, text=True, cwd=tmp_path)
    assert cli.returncode == 0, cli.stderr


def test_license_and_citation():
    """LICENSE is the MIT text pyproject declares; CITATION.cff is valid CFF citing the paper."""
    import yaml

    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == {"text": "MIT"}
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "Permission is hereby granted, free of charge" in text
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "MIT" and cff["version"] == meta["version"]
    assert cff["message"] and cff["authors"] and cff["title"]
    ref = cff["preferred-citation"]
    assert ref["title"].startswith("SilhoNet-Fisheye") and ref["type"]
    assert [a["family-names"] for a in ref["authors"]] == ["Billings", "Johnson-Roberson"]
    seed = Path("/work/shared/seeds/000_e356eaf1f1093194.txt")
    if seed.is_file():  # the paper's own title and authors
        tex = " ".join(seed.read_text(errors="replace").split())
        assert ref["title"] in tex
        assert all(f"{a['given-names']} {a['family-names']}" in tex for a in ref["authors"])
