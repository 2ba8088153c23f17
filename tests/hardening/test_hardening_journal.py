"""A commit journal (``.NAME.commit``) or a temporary that vispose did not write is never
followed: a dataset that arrives as an archive may carry one, and the next export must not
move, overwrite or delete anything because of it (docs/reliability.md, "Nothing outside")."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from vispose.errors import VisposeError
from vispose.export.staging import MARKER, Staging, complete_interrupted_commit, journal_path
from vispose.temp_files import sweep_stale_temporaries, temp_prefix


def _digest(root: Path) -> dict[str, str]:
    """Every file and folder under ``root`` with its content hash (symlinks by target)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = "-> " + str(p.readlink())
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[rel] = "dir"
    return out


def _dead(target: Path, suffix: str = ".tmp") -> Path:
    """A name of our temporaries of ``target`` made by a process that is gone."""
    prefix = temp_prefix(target)
    return target.with_name(prefix[: prefix.rstrip(".").rfind(".") + 1] + "999999999.abc" + suffix)


@pytest.fixture
def layout(tmp_path):
    """A dataset folder and, beside it, the user's own files that nothing may touch."""
    data, home = tmp_path / "dataset", tmp_path / "home"
    data.mkdir()
    (home / "photos").mkdir(parents=True)
    (home / "photos" / "holiday.jpg").write_bytes(b"jpeg" * 10)
    (home / "notes.txt").write_text("my notes")
    (home / ".photos.h.1.x.old").mkdir()  # an *.old folder elsewhere: must survive
    (home / ".photos.h.1.x.old" / "keep.txt").write_text("keep")
    (home / "empty").mkdir()
    return data, home


def _plant(data: Path, folders: list[list[str]], json_step: list[str]) -> Path:
    out = data / "annotations.json"
    journal_path(out).write_text(json.dumps({"folders": folders, "json": json_step}))
    return out


def _attacks(data: Path, home: Path) -> dict[str, tuple[list[list[str]], list[str]]]:
    out = data / "annotations.json"
    planted_tmp = _dead(out)
    planted_tmp.write_text("{}")
    masks = data / "masks"
    return {
        # os.replace(json_tmp, out) of a file elsewhere: moved into the dataset
        "json temporary outside": ([], [str(home / "notes.txt"), str(out)]),
        # os.replace(json_tmp, out) onto a file elsewhere: overwritten
        "json target outside": ([], [str(planted_tmp), str(home / "notes.txt")]),
        # a folder elsewhere moved into the dataset
        "folder temporary outside": ([[str(home / "photos"), str(masks)]], [str(planted_tmp), str(out)]),
        # an empty folder elsewhere replaced (it is "replaceable")
        "folder target outside": ([[str(_dead(masks)), str(home / "empty")]], [str(planted_tmp), str(out)]),
        # rmtree(<tmp>.old) of a folder elsewhere
        "old folder outside": ([[str(home / ".photos.h.1.x.tmp"), str(home / "photos")]], [str(planted_tmp), str(out)]),
        # a temporary named like ours but beside another target
        "temporary of another target": ([[str(data / ".photos.h.1.x.tmp"), str(masks)]], [str(planted_tmp), str(out)]),
        # a temporary named like ours that is a symlink to the user's folder
        "symlinked temporary": ([[str(_dead(masks)), str(masks)]], [str(planted_tmp), str(out)]),
        "traversal in the name": (
            [[str(data / ".masks.h.1.x/../../home/photos.tmp"), str(masks)]],
            [str(planted_tmp), str(out)],
        ),
    }


@pytest.mark.parametrize(
    "case",
    [
        "json temporary outside",
        "json target outside",
        "folder temporary outside",
        "folder target outside",
        "old folder outside",
        "temporary of another target",
        "symlinked temporary",
        "traversal in the name",
    ],
)
def test_a_planted_journal_is_refused_and_nothing_moves(layout, case):
    data, home = layout
    folders, json_step = _attacks(data, home)[case]
    if case == "symlinked temporary":
        Path(folders[0][0]).symlink_to(home / "photos")
    out = _plant(data, folders, json_step)
    before_home, before_data = _digest(home), _digest(data)
    with pytest.raises(VisposeError, match="not one of this export's own temporaries") as err:
        complete_interrupted_commit(out)
    assert "\n" not in str(err.value) and str(journal_path(out)) in str(err.value)
    # the next export refuses the same way, before writing anything
    with pytest.raises(VisposeError, match="own temporaries"), Staging(out, {"masks": data / "masks"}) as st:
        st.commit({"v": 1})
    assert _digest(home) == before_home
    assert _digest(data) == before_data


def test_a_genuine_journal_is_still_completed(tmp_path):
    """The journal of a real export killed mid-commit (masks beside the file, bop elsewhere but
    named again by the export that completes it) is carried out."""
    data = tmp_path / "d"
    data.mkdir()
    out, masks, bop = data / "annotations.json", data / "masks", tmp_path / "elsewhere" / "bop"
    tmp_json = _dead(out)
    tmp_json.write_text('{"v": 2}\n')
    staged = {}
    for target in (masks, bop):
        target.parent.mkdir(parents=True, exist_ok=True)
        staged[target] = _dead(target)
        staged[target].mkdir()
        (staged[target] / MARKER).write_text("x")
        (staged[target] / "new.txt").write_text("new")
    journal = {"folders": [[str(staged[t]), str(t)] for t in (masks, bop)], "json": [str(tmp_json), str(out)]}
    journal_path(out).write_text(json.dumps(journal))
    # bop lies elsewhere: only an export that writes that folder again may complete it
    with pytest.raises(VisposeError, match="own temporaries"):
        complete_interrupted_commit(out)
    assert complete_interrupted_commit(out, [bop])
    assert json.loads(out.read_text()) == {"v": 2}
    assert (masks / "new.txt").is_file() and (bop / "new.txt").is_file()
    assert not journal_path(out).exists()


@pytest.mark.parametrize("left", ["marker", "empty", "foreign"])
def test_a_commit_killed_while_removing_the_old_folder(tmp_path, left):
    """A kill inside the removal of the displaced folder (``.masks....old``) leaves it with its
    marker (removed last) or empty: the journal is completed and the folder goes. A non-empty
    ``.old`` without the marker is not ours and is refused, nothing moved."""
    data = tmp_path / "d"
    data.mkdir()
    out, masks = data / "annotations.json", data / "masks"
    out.write_text('{"v": 2}\n')  # the json step was done before the kill
    masks.mkdir()
    (masks / MARKER).write_text("x")
    (masks / "new.txt").write_text("new")
    staged = _dead(masks)  # already renamed into place: gone
    old = _dead(masks, ".old")
    old.mkdir()
    if left == "marker":
        (old / MARKER).write_text("x")
    elif left == "foreign":
        (old / "user.txt").write_text("mine")
    journal = {"folders": [[str(staged), str(masks)]], "json": [str(_dead(out)), str(out)]}
    journal_path(out).write_text(json.dumps(journal))
    if left == "foreign":
        before = _digest(tmp_path)
        with pytest.raises(VisposeError, match="own temporaries"):
            complete_interrupted_commit(out)
        assert _digest(tmp_path) == before
        return
    assert complete_interrupted_commit(out)
    assert not old.exists() and (masks / "new.txt").is_file() and not journal_path(out).exists()


def test_sweeps_never_follow_a_symlink_named_like_a_temporary(tmp_path):
    data, home = tmp_path / "d", tmp_path / "home"
    data.mkdir()
    home.mkdir()
    (home / "f.txt").write_text("mine")
    (home / "dir").mkdir()
    (home / "dir" / MARKER).write_text("x")
    out = data / "annotations.json"
    link_file, link_dir = _dead(out), _dead(out, ".old")
    link_file.symlink_to(home / "f.txt")
    link_dir.symlink_to(home / "dir", target_is_directory=True)
    before = _digest(home)
    assert sweep_stale_temporaries(out) == []
    assert link_file.is_symlink() and link_dir.is_symlink() and _digest(home) == before


def test_vispose_export_refuses_a_planted_journal_in_one_line(tmp_path, capsys, headless_gl):
    """The case as reported: a dataset arrives with a hidden journal naming a file elsewhere;
    ``vispose export`` into it stops with one line and exit 2, the file elsewhere unchanged."""
    from hardening_fixtures import write_tiny_scene

    from vispose.cli import main as vispose_main

    scene = write_tiny_scene(tmp_path / "scene", frames=2, objects=1)
    victim = tmp_path / "home" / "notes.txt"
    victim.parent.mkdir()
    victim.write_text("my notes")
    out = scene.root / "annotations.json"
    planted = _dead(out)
    planted.write_text("{}")
    journal_path(out).write_text(json.dumps({"folders": [], "json": [str(planted), str(victim)]}))
    assert vispose_main(["export", str(scene.project_path), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "own temporaries" in err, err
    assert victim.read_text() == "my notes" and planted.exists() and not out.exists()


def test_a_sweep_removes_an_empty_unmarked_folder_and_nothing_more(tmp_path):
    """A kill between a staged folder's mkdir and its marker leaves it empty and unmarked: the
    sweep removes that (rmdir), and leaves an unmarked folder holding anything (not ours to judge)."""
    out = tmp_path / "annotations.json"
    empty = _dead(out)
    full = empty.with_name(empty.name.replace(".abc.", ".def."))
    empty.mkdir()
    full.mkdir()
    (full / "someone.txt").write_text("x")
    assert sweep_stale_temporaries(out) == [empty]
    assert not empty.exists() and (full / "someone.txt").read_text() == "x"
