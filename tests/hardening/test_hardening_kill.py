"""Crashes lose nothing: SIGKILL in the middle of saving a project, autosaving it, or exporting,
at random moments.

Each try forks a child (from this process for saves, from a fork server for exports, so no try
pays an interpreter start) that saves / exports in a loop, kills it after a random delay, and
checks the file on disk: always byte-for-byte a complete version (the old or the new one), it
always loads, and it never goes back to an older version than before the try.
``VISPOSE_KILLS`` (default 100) tries each.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hardening_fixtures import write_tiny_scene
from paths import FIXTURES, ROOT

from vispose.gui.autosave import recovery_path
from vispose.project import backup_path, load_project, save_project
from vispose.temp_files import sweep_stale_temporaries

KILLS = int(os.environ.get("VISPOSE_KILLS", "100"))


def _tmp_leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.startswith(".") and p.name.endswith((".tmp", ".old"))]


def _version(path: Path) -> int:
    return int(load_project(path, verify="skip").name[1:])


def _save(project, path: Path) -> Path:
    save_project(project, path)
    return path


def _autosave(project, path: Path) -> Path:
    from vispose.gui.autosave import write_recovery  # plain Python: no GL, no imgui

    return write_recovery(project, path)


@pytest.mark.parametrize("writer", [_save, _autosave], ids=["save_project", "autosave"])
def test_sigkill_while_saving_a_project(tmp_path, writer):
    """``save_project`` (and the annotator's autosave recovery file) under SIGKILL."""
    scene = write_tiny_scene(tmp_path / "scene", frames=3, objects=2)
    project = load_project(scene.project_path)
    for k in range(3, 150):  # a bigger file: a save takes long enough to be hit mid-write
        project.add_instance("box", project.instances[1].world_T_obj, name=f"box number {k}")
    project.name = "v0"
    path = scene.project_path
    written = writer(project, path)  # the file this writer maintains
    writer(project, path)  # twice: the backup is v0 too, not the fixture's file (named otherwise)
    reference = path.with_name("reference.vispose.json")  # same folder: same relative input paths

    def canonical(version: int) -> bytes:
        project.name = f"v{version}"
        return writer(project, reference).read_bytes()

    t0 = time.perf_counter()
    for _ in range(5):
        writer(project, reference)
    save_s = (time.perf_counter() - t0) / 5

    rng = random.Random(0)
    mid_write = 0
    after = _version(written)
    for _ in range(KILLS):
        before = after
        pid = os.fork()
        if pid == 0:  # the child: save newer versions back to back until killed
            try:
                k = before
                while True:
                    k += 1
                    project.name = f"v{k}"
                    writer(project, path)
            finally:
                os._exit(0)
        time.sleep(rng.uniform(0.0, 3 * save_s))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)

        leftovers = _tmp_leftovers(path.parent)
        mid_write += bool(leftovers)
        # what a killed writer leaves is never read as the project, and the next save sweeps it
        for target in (path, backup_path(path), recovery_path(path)):
            sweep_stale_temporaries(target)
        assert not _tmp_leftovers(path.parent)
        after = _version(written)
        assert after >= before, "a kill made the file go back to an older version"
        assert written.read_bytes() == canonical(after), "the file is not a complete version"
        if writer is _save:
            load_project(path)  # loads with its inputs verified
            if backup_path(path).exists():
                backup = _version(backup_path(path))
                assert backup_path(path).read_bytes() == canonical(backup)
                assert backup <= after
        else:
            from vispose.gui.autosave import find_recovery, load_recovery

            info = find_recovery(path)
            assert info is not None and info.newer_than_project  # recovery is offered ...
            assert load_recovery(path).name == f"v{after}"  # ... and restores the last autosave
    print(f"{writer.__name__}: {KILLS} kills survived, {mid_write} of them left a half-written temporary")
    assert mid_write >= KILLS // 10, "too few kills landed in the middle of a write to test anything"


@pytest.fixture()
def fork_server():
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(FIXTURES), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(
        [sys.executable, "-c", "from hardening_fixtures import export_fork_server as s; s()"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )
    assert proc.stdout is not None and proc.stdin is not None
    assert proc.stdout.readline().strip() == "ready"

    def ask(line: str) -> str:
        proc.stdin.write(line + "\n")
        proc.stdin.flush()
        return proc.stdout.readline().strip()

    yield ask
    ask("quit")
    proc.wait(timeout=30)


def test_sigkill_while_exporting(tmp_path, fork_server):
    scene = write_tiny_scene(tmp_path / "scene", frames=4, objects=2)
    out, masks = scene.root / "annotations.json", scene.root / "masks"
    refs = {}
    seconds = []
    for minvis in ("0.1", "0.2"):  # the two versions the looping child alternates between
        reply = fork_server(f"once {scene.project_path} {out} {masks} {minvis}").split()
        assert reply[0] == "done" and reply[2] == "0", reply
        seconds.append(float(reply[1]))
        refs[minvis] = (out.read_bytes(), sorted(p.name for p in masks.iterdir()))
    assert refs["0.1"][0] != refs["0.2"][0]
    export_s = max(seconds)

    rng = random.Random(1)
    from vispose.export.staging import complete_interrupted_commit, journal_path
    from vispose.temp_files import sweep_stale_temporaries

    mid_export = 0
    mid_commit = 0
    for _ in range(KILLS):
        pid = int(fork_server(f"go {scene.project_path} {out} {masks}"))
        time.sleep(rng.uniform(0.0, 1.5 * export_s))
        os.kill(pid, signal.SIGKILL)
        assert fork_server(f"reap {pid}") == f"reaped {int(signal.SIGKILL)}"

        data = out.read_bytes()
        assert data in (refs["0.1"][0], refs["0.2"][0]), "annotations.json is not a complete export"
        json.loads(data)
        leftovers = _tmp_leftovers(scene.root)
        mid_export += bool(leftovers)
        # what the next export does first: complete a commit the kill interrupted
        if complete_interrupted_commit(out):
            mid_commit += 1
        assert masks.is_dir(), "the masks folder is missing after completing the commit"
        assert sorted(p.name for p in masks.iterdir()) == refs["0.1"][1]
        # ... and sweep the dead process's temporaries
        for target in (out, journal_path(out), masks):
            sweep_stale_temporaries(target)
        assert not _tmp_leftovers(scene.root)
        data = out.read_bytes()
        assert data in (refs["0.1"][0], refs["0.2"][0])
    print(f"exports: {KILLS} kills survived, {mid_export} mid-export, {mid_commit} mid-commit (completed)")
    assert mid_export >= KILLS // 10, "too few kills landed in the middle of an export to test anything"
