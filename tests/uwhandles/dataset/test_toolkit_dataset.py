"""Dataset toolkit: stats against the poses the files were built from, merge, split, commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from toolkit_fixtures import SMALL_CAMERA, make_coco, write_json

from uwhandles.cli import main
from uwhandles.dataset import load_many, merge_coco, split_by_sequence
from uwhandles.dataset.stats import VIEW_BINS, annotation_table, dataset_stats, stats_markdown, view_bins
from vispose.errors import VisposeError
from vispose.export.coco_read import dataset_from_dict, load_coco


def test_annotation_table_matches_known_geometry() -> None:
    data = make_coco(n_images=4, seed=5, ignore_every=4)
    ds = dataset_from_dict(data)
    tab = annotation_table(ds)
    for k, a in enumerate(data["annotations"]):
        t = np.asarray(a["cam_t_m2c"])
        assert tab.distance[k] == pytest.approx(np.linalg.norm(t))
        # the off-axis angle is the angle of the ray the camera model images the centre on
        ray = SMALL_CAMERA.unproject(np.asarray([a["center_uv"]]))[0]
        assert np.degrees(tab.off_axis[k]) == pytest.approx(np.degrees(np.arccos(ray[2])), abs=1e-6)
        R = np.asarray(a["cam_R_m2c"]).reshape(3, 3)
        cam_in_obj = R.T @ (-t)
        np.testing.assert_allclose(tab.view_obj[k], cam_in_obj / np.linalg.norm(cam_in_obj), atol=1e-12)
        assert tab.box_w[k] == a["bbox"][2] and tab.ignore[k] == a["ignore"]


def test_stats_groups_and_counts() -> None:
    data = make_coco(n_images=6, objects_per_image=3, sequences=("s1", "s2", "s3"), seed=2, ignore_every=5)
    st = dataset_stats(dataset_from_dict(data))
    assert list(st["sequences"]) == ["s1", "s2", "s3"]
    assert all(g["images"] == 2 and g["annotations"] == 6 for g in st["sequences"].values())
    n_ignored = sum(a["ignore"] for a in data["annotations"])
    assert st["total"]["ignored"] == n_ignored and st["total"]["annotations"] == 18
    assert sum(g["ignored"] for g in st["categories"].values()) == n_ignored
    vis = [a["visib_fract"] for a in data["annotations"] if not a["ignore"]]
    assert st["total"]["visib_fract"]["mean"] == pytest.approx(np.mean(vis))
    assert st["categories"]["soihandle"]["images"] == 6
    assert 0 < st["total"]["viewpoint_coverage_pct"] <= 100
    md = stats_markdown(st)
    assert "**Per sequence**" in md and "| s2 | 2 | 6 |" in md and "| soihandle | 6 | 6 |" in md


def test_view_bins_are_equal_area() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(400_000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    counts = np.bincount(view_bins(v), minlength=VIEW_BINS)
    assert counts.size == VIEW_BINS
    assert counts.min() > 0.9 * counts.mean() and counts.max() < 1.1 * counts.mean()


def test_merge_unique_ids_shared_categories(tmp_path: Path) -> None:
    a = make_coco(n_images=3, sequences=("a1",), seed=1)
    b = make_coco(n_images=2, sequences=("b1", "b2"), seed=2)
    remap = {c["id"]: 20 - c["id"] for c in b["categories"]}  # same names, other ids and order
    b["categories"] = [dict(c, id=remap[c["id"]]) for c in b["categories"][::-1]]
    for ann in b["annotations"]:
        ann["category_id"] = remap[ann["category_id"]]
    pa, pb = write_json(tmp_path / "a.json", a), write_json(tmp_path / "b.json", b)
    merged = merge_coco([load_coco(pa), load_coco(pb)]).data
    ds = dataset_from_dict(merged)  # validates ids and references
    assert len(ds.images) == 5 and len(ds.annotations) == len(a["annotations"]) + len(b["annotations"])
    assert [c["name"] for c in merged["categories"]] == [c["name"] for c in a["categories"]]
    assert len(merged["cameras"]) == 1
    assert [img["sequence"] for img in merged["images"]] == ["a1", "a1", "a1", "b1", "b2"]
    names = {c["id"]: c["name"] for c in merged["categories"]}
    src_names = [
        {c["id"]: c["name"] for c in d["categories"]}[x["category_id"]] for d in (a, b) for x in d["annotations"]
    ]
    assert [names[x["category_id"]] for x in merged["annotations"]] == src_names
    np.testing.assert_allclose(ds.t[-1], b["annotations"][-1]["cam_t_m2c"])
    with pytest.raises(VisposeError, match="also in"):
        merge_coco([load_coco(pa), load_coco(pa)])


def test_merge_refuses_conflicting_symmetry(tmp_path: Path) -> None:
    a = make_coco(n_images=1, seed=1)
    b = make_coco(n_images=1, sequences=("other",), seed=2)
    b["categories"][0]["symmetry"] = {"discrete": [], "continuous": [[1, 0, 0]]}
    with pytest.raises(VisposeError, match="different symmetries"):
        merge_coco([dataset_from_dict(a, "a.json"), dataset_from_dict(b, "b.json")])


def test_split_by_sequence() -> None:
    data = make_coco(n_images=8, sequences=("s1", "s2", "s3", "s4"), seed=3)
    ds = dataset_from_dict(data)
    parts = split_by_sequence(ds, {"train": ["s1", "s2"], "val": ["s3"], "test": ["s4"]})
    assert {k: len(v["images"]) for k, v in parts.items()} == {"train": 4, "val": 2, "test": 2}
    all_ids = sorted(a["id"] for p in parts.values() for a in p["annotations"])
    assert all_ids == sorted(a["id"] for a in data["annotations"])  # ids kept, nothing lost
    for p in parts.values():
        dataset_from_dict(p)
    with pytest.raises(VisposeError, match="unknown sequence 'nope'"):
        split_by_sequence(ds, {"train": ["nope"]})
    with pytest.raises(VisposeError, match="both train and test"):
        split_by_sequence(ds, {"train": ["s1"], "test": ["s1"]})


def test_bad_coco_files(tmp_path: Path) -> None:
    data = make_coco(n_images=2)
    data["annotations"][0]["image_id"] = 99
    with pytest.raises(VisposeError, match=r"annotations\[0\].image_id.*unknown image_id 99"):
        load_coco(write_json(tmp_path / "x.json", data))
    with pytest.raises(VisposeError, match="must be a JSON object"):
        load_coco(write_json(tmp_path / "y.json", [1, 2]))
    (tmp_path / "z.json").write_text("{ nope", encoding="utf-8")
    with pytest.raises(VisposeError, match="malformed JSON"):
        load_coco(tmp_path / "z.json")


def test_commands_stats_merge_split(tmp_path: Path, capsys) -> None:
    a = write_json(tmp_path / "a.json", make_coco(n_images=4, sequences=("s1", "s2"), seed=1))
    b = write_json(tmp_path / "b.json", make_coco(n_images=2, sequences=("s3",), seed=2))
    allp = tmp_path / "all.json"
    assert main(["merge", str(a), str(b), "-o", str(allp), "-q"]) == 0
    assert (
        main(
            [
                "split",
                str(allp),
                "--by",
                "sequence",
                "--train",
                "s1",
                "s2",
                "--val",
                "s3",
                "-o",
                str(tmp_path / "sp"),
                "-q",
            ]
        )
        == 0
    )
    assert len(json.loads((tmp_path / "sp" / "train.json").read_text())["images"]) == 4
    capsys.readouterr()
    assert (
        main(["stats", str(a), str(b), "--plots", str(tmp_path / "plots"), "--json", str(tmp_path / "st.json"), "-q"])
        == 0
    )
    out = capsys.readouterr().out
    assert "**Per category**" in out and "| s3 |" in out
    st = json.loads((tmp_path / "st.json").read_text())
    assert st == {"format": "uwhandles stats", **dataset_stats(load_many([a, b], require_poses=False))}
    for name in ("histograms.png", "fov_polar.png", "viewpoints.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:4] == b"\x89PNG"
    assert main(["stats", str(allp), "--json", "-q"]) == 0
    assert json.loads(capsys.readouterr().out)["total"]["images"] == 6
    assert main(["split", str(allp), "--train", "zzz", "-o", str(tmp_path / "sp2"), "-q"]) == 2
    assert "unknown sequence 'zzz'" in capsys.readouterr().err
