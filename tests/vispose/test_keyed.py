"""The one keyed reader (vispose.keyed) and the YAML load/save pair, and that the loaders built
on it are strict: booleans, NaN and digit strings are refused where numbers are expected."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml

from vispose.errors import VisposeError
from vispose.io_utils import save_yaml
from vispose.keyed import Keyed, load_json, load_yaml, parse_yaml

DOC = """\
name: rig
size: 0.25
count: 3
flag: true
nested:
  deep:
    value: 1.5
items:
  - {id: 1, pose: [0, 0, 0, 1, 0, 0, 0]}
  - id: 2
    pose: [0, 0, 0, 2, 0, 0, 0]
"""


def _err(fn) -> VisposeError:
    with pytest.raises(VisposeError) as exc:
        fn()
    return exc.value


def test_error_names_file_line_and_key(tmp_path):
    p = tmp_path / "doc.yaml"
    p.write_text(DOC)
    doc = load_yaml(p)
    assert doc["nested"]["deep"]["value"].float() == 1.5
    e = _err(lambda: doc["nested"]["deep"]["value"].int())
    assert (e.path, e.line, e.key) == (str(p), 7, "nested.deep.value")
    assert str(e) == f"{p}:7: nested.deep.value: expected an integer, got 1.5"
    e = _err(lambda: doc["items"][1]["pose"].pose7())
    assert (e.line, e.key) == (11, "items[1].pose") and "not of unit length (norm 2)" in e.message
    e = _err(lambda: doc["nested"]["deep"]["missing"].str())  # absent: the line of its mapping (deep:)
    assert (e.line, e.key, e.message) == (6, "nested.deep.missing", "missing key")
    e = _err(lambda: doc["absent"]["below"].float())  # below an absent key
    assert (e.key, e.message) == ("absent.below", "missing key")
    e = _err(lambda: doc.only({"name", "size", "count", "flag", "nested"}))
    assert (e.key, e.line, e.message) == ("items", 8, "unknown key 'items'")
    assert [i["id"].int() for i in doc["items"]] == [1, 2]
    assert doc["items"][0]["pose"].pose7().shape == (4, 4)


def test_defaults_optional_and_containers():
    doc = Keyed({"a": None, "b": {"x": 1}, "c": [1, 2]}, "mem.json")
    assert doc["a"].float(2.0) == 2.0 and doc["zz"].str(None) is None and doc["a"].optional() is None
    assert doc["b"].optional() is not None and "x" in doc["b"] and "y" not in doc["b"]
    assert list(doc["b"].map()) == ["x"] and [k for k, _ in doc["b"].items()] == ["x"]
    assert [v.int() for v in doc["c"]] == [1, 2] and list(doc["zz"]) == []
    assert _err(lambda: doc["c"]["x"]).message == "expected a mapping, got a list of 2"
    assert _err(lambda: doc["b"].list(what="list of objects")).message == "expected list of objects, got a mapping"
    assert _err(lambda: doc["c"].list(min_len=3, max_len=3)).message == "expected a list of 3 entries, got 2"
    assert doc["b"]["x"].line is None  # JSON-like data: no lines
    assert str(_err(lambda: doc["b"]["x"].str())) == "mem.json: b.x: expected a string, got 1"


@pytest.mark.parametrize(
    ("value", "call", "problem"),
    [
        (True, lambda k: k.float(), "expected a number, got true (a boolean)"),
        (False, lambda k: k.int(), "expected an integer, got false (a boolean)"),
        (1, lambda k: k.bool(), "expected true or false, got 1"),
        (float("nan"), lambda k: k.float(), "expected a finite number, got nan"),
        (float("inf"), lambda k: k.float(positive=True), "expected a finite number, got inf"),
        ("0.5", lambda k: k.float(), "expected a number, got '0.5'"),
        ("1_000", lambda k: k.float(strings=True), "expected a number, got '1_000'"),
        ("1_000", lambda k: k.int(strings=True), "expected an integer, got '1_000'"),
        (" 5", lambda k: k.int(strings=True), "expected an integer, got ' 5'"),
        ("nan", lambda k: k.float(strings=True), "expected a number, got 'nan'"),
        ("0x10", lambda k: k.int(strings=True), "expected an integer, got '0x10'"),
        (1.0, lambda k: k.int(), "expected an integer, got 1.0"),
        (-1, lambda k: k.int(min=0), "expected an integer >= 0, got -1"),
        (0, lambda k: k.float(positive=True), "expected a positive number, got 0"),
        (7, lambda k: k.float(min=0, max=5), "expected a number >= 0 and <= 5, got 7"),
        ([1, True, 3], lambda k: k.floats(3), "expected numbers, got true (a boolean) at position 1"),
        ([1, float("nan")], lambda k: k.floats(), "contains NaN or infinite values (nan at position 1)"),
        ([1, 2], lambda k: k.floats((3, 4)), "needs 3 or 4 values, got 2"),
        (
            [0, 0, 0, True, 0, 0, 0],
            lambda k: k.pose7(),
            "bad pose: expected numbers, got true (a boolean) at position 3",
        ),
        ([0, 0, float("inf"), 1, 0, 0, 0], lambda k: k.pose7(), "bad pose: NaN or infinite value at position 2"),
        ([0, 0, 0, 0, 0, 0, 0], lambda k: k.pose7(), "bad pose: quaternion has zero norm"),
        ([0, 0, 0, 1], lambda k: k.pose7(), "bad pose: expected 7 numbers x, y, z, qw, qx, qy, qz, got a list of 4"),
        ("x", lambda k: k.str(choices=("a", "b")), "expected one of a, b, got 'x'"),
        ("a\x00b", lambda k: k.str(), "text contains a NUL character"),
    ],
)
def test_strict_by_default(value, call, problem):
    e = _err(lambda: call(Keyed({"k": value}, "f.yaml")["k"]))
    assert e.message == problem and e.key == "k"


def test_strings_when_allowed_are_plain_digits():
    assert Keyed("12", key="id").int(strings=True) == 12
    assert Keyed("-1.5e3", key="x").float(strings=True) == -1500.0
    assert Keyed([[1, 0], [0, 1]], key="m").floats(4, flatten=True).tolist() == [1, 0, 0, 1]


def test_renamed_and_key_views_keep_the_file_lines():
    doc = parse_yaml("bodies:\n  - lab:\n      type: board\ntag_sizes:\n  x1: 0.1\n", "t.yaml")
    ((name, body),) = doc["bodies"][0].map().items()
    e = _err(lambda: body.renamed(f"bodies.{name}")["type"].str(choices=("simple",)))
    assert (e.key, e.line) == ("bodies.lab.type", 3)
    (entry,) = doc["tag_sizes"].map().values()
    e = _err(lambda: entry.name_view().int(strings=True))
    assert (e.key, e.line, e.message) == ("tag_sizes.x1", 5, "expected an integer, got 'x1'")


def test_aliases_and_alias_bombs_are_refused_before_composing():
    bomb = "a: &a [1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
        f"{c}: &{c} [{', '.join(['*' + p] * 8)}]\n" for p, c in zip("abcdefg", "bcdefgh")
    )
    for text in ("base: &b {k: 1, j: 2}\nm:\n  <<: *b\n  k: x\n", bomb):  # our writers never emit aliases
        with pytest.raises(VisposeError, match=r"YAML aliases are not accepted \(\*[ab]\)"):
            parse_yaml(text)
    assert parse_yaml("a: &a 1\n")["a"].int() == 1  # an anchor alone is harmless


def test_json_views_name_the_key_without_line(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"objects": [{"id": "one"}]}))
    e = _err(lambda: load_json(p)["objects"][0]["id"].int())
    assert str(e) == f"{p}: objects[0].id: expected an integer, got 'one'"


def test_save_yaml_pairs_with_load_yaml(tmp_path):
    p = tmp_path / "sub" / "out.yaml"
    data = {"b": np.float64(0.5), "a": np.arange(3), "t": (1, 2), "n": None, "s": "ü"}
    save_yaml(p, data, header="# made by a test\n")
    text = p.read_text()
    assert text.startswith("# made by a test\nb: 0.5\na:\n") and "ü" in text
    assert load_yaml(p).value == {"b": 0.5, "a": [0, 1, 2], "t": [1, 2], "n": None, "s": "ü"}
    save_yaml(p, {"x": [1, 2]}, flow=None)
    assert p.read_text() == "x: [1, 2]\n"
    with pytest.raises(
        yaml.representer.RepresenterError
    ):  # a value YAML cannot write: the old file stays, no temporary left
        save_yaml(p, {"x": object()})
    assert p.read_text() == "x: [1, 2]\n" and sorted(os.listdir(p.parent)) == ["out.yaml"]


def test_converted_loaders_refuse_booleans_and_nan(tmp_path):
    from vispose.models import load_registry
    from vispose.project import load_objects_yaml
    from vispose.tagslam.config import load_tags_config

    tags = tmp_path / "tags.yaml"
    tags.write_text("default_tag_size: true\nanchor: {id: 0}\n")
    assert str(_err(lambda: load_tags_config(tags))) == (
        f"{tags}:1: default_tag_size: expected a number, got true (a boolean)"
    )
    tags.write_text("default_tag_size: 0.1\nanchor: {id: 0}\nknown_tags:\n  3: {pose: [0, 0, .nan, 1, 0, 0, 0]}\n")
    assert _err(lambda: load_tags_config(tags)).line == 4
    models = tmp_path / "models.yaml"
    (tmp_path / "m.ply").write_text("")
    models.write_text("models:\n  m:\n    file: m.ply\n    diameter: true\n")
    e = _err(lambda: load_registry(models))
    assert (e.key, e.line) == ("models.m.diameter", 4) and "boolean" in e.message
    objects = tmp_path / "objects.yaml"
    objects.write_text("objects:\n  - {id: true, model: m, world_T_obj: [0, 0, 0, 1, 0, 0, 0]}\n")
    e = _err(lambda: load_objects_yaml(objects))
    assert (e.key, e.line) == ("objects[0].id", 2) and "boolean" in e.message


def test_coco_reader_checks_every_pose7_field(tmp_path):
    from fuzz_loaders import COCO_SEED

    from vispose.export.coco_read import dataset_from_dict

    data = json.loads(COCO_SEED)
    data["images"][0]["world_T_cam"] = [0, 0, 0, 2, 0, 0, 0]
    e = _err(lambda: dataset_from_dict(data, "a.json"))
    assert e.key == "images[0].world_T_cam" and "not of unit length" in e.message
    data["images"][0]["world_T_cam"] = [0, 0, 0, 1, 0, 0, 0]
    del data["annotations"][0]["cam_R_m2c"]  # the pose7 is read where cam_R_m2c/cam_t_m2c are absent
    data["annotations"][0]["pose"] = [0, 0, True, 1, 0, 0, 0]
    e = _err(lambda: dataset_from_dict(data, "a.json"))
    assert e.key == "annotations[0].pose" and "boolean" in e.message


def test_yaml_1_2_floats_without_a_dot_or_an_exponent_sign_are_numbers(tmp_path) -> None:
    """``1e-4``, ``5e1``, ``1.0e12`` (as yaml-cpp, ROS 2 and hand-written TagSLAM / Kalibr files
    write them) are numbers, as ``1.0e-4`` is; quoted, or not a number, they stay text."""
    from vispose.io_utils import parse_yaml

    data = parse_yaml("a: 1e-4\nb: 5e1\nc: 1.0e12\nd: -3E+2\ne: '1e-4'\nf: cam1e5\ng: 1e\nh: 12\n")
    assert data == {"a": 1e-4, "b": 50.0, "c": 1e12, "d": -300.0, "e": "1e-4", "f": "cam1e5", "g": "1e", "h": 12}
    (tmp_path / "t.yaml").write_text(
        "tagslam_parameters:\n  max_subgraph_error: 5e1\nbody_defaults:\n  position_noise: 5e-2\n"
        "  rotation_noise: 1e-2\nbodies:\n - lab:\n     is_static: true\n     default_tag_size: 2.25e-1\n"
        "     type: simple\n"
    )
    from vispose.tagslam.tagslam_config import load_tagslam_config

    cfg = load_tagslam_config(tmp_path / "t.yaml")
    assert cfg.max_subgraph_error == 50.0
