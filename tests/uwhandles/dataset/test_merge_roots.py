"""``uwhandles merge`` / ``split`` keep every image resolvable: ``file_name`` relative to a
recorded common ``image_root``; same-named sequences renamed only on ``--rename``; commands that
read images default ``--images`` to the recorded root."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from toolkit_fixtures import make_coco, write_json

from uwhandles.cli import main
from uwhandles.dataset.merge import merge_coco
from vispose.errors import VisposeError
from vispose.export.coco import recorded_image_root
from vispose.export.coco_read import load_coco


def _export(root: Path, sequence: str, n: int, value: int, seed: int) -> Path:
    """An export as vispose writes it: ROOT/annotations.json with image_root 'images' and bare
    file names 000000.png ... whose pixels all equal ``value`` (to tell the sequences apart)."""
    data = make_coco(n_images=n, sequences=(sequence,), seed=seed)
    (root / "images").mkdir(parents=True)
    for img in data["images"]:
        img["file_name"] = f"{img['frame_index']:06d}.png"
        cv2.imwrite(str(root / "images" / img["file_name"]), np.full((img["height"], img["width"], 3), value, np.uint8))
    data["info"] = {"description": "export", "image_root": "images"}
    return write_json(root / "annotations.json", data)


def _resolve(coco_path: Path) -> list[Path]:
    data = json.loads(coco_path.read_text())
    root = recorded_image_root(coco_path, data["info"], allow_outside=True)  # merged/all.json: '..'
    return [root / img["file_name"] for img in data["images"]]


def test_merge_keeps_every_image_resolvable(tmp_path: Path) -> None:
    a = _export(tmp_path / "dive1" / "reefA", "reefA", 5, 40, 1)
    b = _export(tmp_path / "dive2" / "reefB", "reefB", 3, 200, 2)
    out = tmp_path / "merged" / "all.json"
    assert main(["merge", str(a), str(b), "-o", str(out), "-q"]) == 0
    data = json.loads(out.read_text())
    names = [img["file_name"] for img in data["images"]]
    assert len(set(names)) == len(names) == 8
    assert names[0] == "dive1/reefA/images/000000.png" and data["info"]["image_root"] == ".."
    files = _resolve(out)
    assert all(p.is_file() for p in files)
    # each image entry still points at its own sequence's pixels
    for img, p in zip(data["images"], files):
        assert int(cv2.imread(str(p))[0, 0, 0]) == (40 if img["sequence"] == "reefA" else 200)


def test_same_named_sequences_need_rename(tmp_path: Path, capsys) -> None:
    a = _export(tmp_path / "d1", "reef", 2, 40, 1)
    b = _export(tmp_path / "d2", "reef", 2, 200, 2)
    out = tmp_path / "all.json"
    assert main(["merge", str(a), str(b), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "sequence 'reef' is also in" in err and "--rename" in err and not out.exists()
    assert main(["merge", str(a), str(b), "-o", str(out), "--rename"]) == 0
    assert "renamed to 'reef_2'" in capsys.readouterr().err
    data = json.loads(out.read_text())
    assert [img["sequence"] for img in data["images"]] == ["reef", "reef", "reef_2", "reef_2"]
    assert data["info"]["renamed"] and all(p.is_file() for p in _resolve(out))
    # the very same export twice is still refused
    with pytest.raises(VisposeError, match="merge each export once"):
        merge_coco([load_coco(a), load_coco(a)], out, rename=True)


def test_merge_refuses_a_source_without_image_root(tmp_path: Path) -> None:
    a = _export(tmp_path / "d1", "s1", 2, 40, 1)
    data = json.loads(a.read_text())
    del data["info"]["image_root"]
    b = write_json(tmp_path / "old.json", data)
    with pytest.raises(VisposeError, match=r"records no info\.image_root"):
        merge_coco([load_coco(_export(tmp_path / "d2", "s2", 1, 9, 3)), load_coco(b)], tmp_path / "m.json")


def test_split_writes_an_image_root_for_its_folder(tmp_path: Path) -> None:
    a = _export(tmp_path / "d1", "s1", 3, 40, 1)
    b = _export(tmp_path / "d2", "s2", 2, 200, 2)
    merged = tmp_path / "all.json"
    assert main(["merge", str(a), str(b), "-o", str(merged), "-q"]) == 0
    out = tmp_path / "deep" / "splits"
    assert main(["split", str(merged), "--train", "s1", "--test", "s2", "-o", str(out), "-q"]) == 0
    for name, n in (("train", 3), ("test", 2)):
        files = _resolve(out / f"{name}.json")
        assert len(files) == n and all(p.is_file() for p in files)


def test_crops_default_to_the_recorded_image_root(tmp_path: Path) -> None:
    a = _export(tmp_path / "d1", "s1", 2, 40, 1)
    b = _export(tmp_path / "d2", "s2", 1, 200, 2)
    merged = tmp_path / "all.json"
    assert main(["merge", str(a), str(b), "-o", str(merged), "-q"]) == 0
    out = tmp_path / "crops"
    assert main(["crops", str(merged), "-o", str(out), "--size", "32", "--focal", "30", "--workers", "1", "-q"]) == 0
    crops = json.loads((out / "crops.json").read_text())
    assert crops["images"] and not crops["info"]["skipped_images"]
    assert all(p.is_file() for p in _resolve(out / "crops.json"))


def test_train_predict_study_resolve_images_from_the_file(tmp_path: Path, monkeypatch) -> None:
    """Without --images the training commands get the recorded folder (their work is stubbed:
    only the argument resolution is under test here; the loops have their own tests)."""
    import uwhandles.train.loop as loop
    import uwhandles.train.predict as predict
    import uwhandles.train.study as study

    a = _export(tmp_path / "d1", "s1", 2, 40, 1)
    seen: dict[str, object] = {}

    def fake(name):
        def f(*args, **kw):
            seen[name] = (args, kw)
            raise VisposeError("stub")

        return f

    monkeypatch.setattr(loop, "train", fake("train"))
    monkeypatch.setattr(predict, "predict_file", fake("predict"))
    monkeypatch.setattr(study, "run_study", fake("study"))
    root = (tmp_path / "d1" / "images").resolve()
    for argv, key, pos in (
        (["train", "--train", str(a), "-o", str(tmp_path / "run")], "train", 2),
        (["predict", "--checkpoint", str(tmp_path / "x.pt"), str(a), "-o", str(tmp_path / "p.json")], "predict", 2),
        (["study", "--train", str(a), "--test", str(a), "-o", str(tmp_path / "st")], "study", 2),
    ):
        assert main([*argv, "-q"]) == 2
        args, _kw = seen[key]
        assert Path(args[pos]).resolve() == root, key
    assert Path(seen["study"][1]["test_images"]).resolve() == root
