"""Nothing unsafe: no unsafe deserialisation anywhere in the packages, and paths written inside
dataset files stay below their root unless the user allows otherwise."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest
from paths import ROOT

from vispose.errors import VisposeError
from vispose.io_utils import resolve_inside

PACKAGES = ("vispose", "uwhandles")


def _sources() -> list[Path]:
    files = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]
    assert len(files) > 20
    return files


# text patterns (a grep): each is unsafe wherever it appears in code
UNSAFE_TEXT = {
    "yaml.load( (use yaml.safe_load)": re.compile(r"\byaml\.load\s*\("),
    "yaml.unsafe_load / full_load": re.compile(r"\byaml\.(unsafe_load|full_load|load_all)\s*\("),
    "an unsafe YAML Loader": re.compile(r"Loader\s*=\s*(yaml\.)?(Unsafe|Full)?Loader\b"),
    "import pickle / dill / shelve": re.compile(r"^\s*(import|from)\s+(pickle|cPickle|dill|shelve|marshal)\b", re.M),
    "np.load(allow_pickle=True)": re.compile(r"allow_pickle\s*=\s*True"),
}


def _code_only(text: str) -> str:
    """The source without comments and docstrings/strings (a docstring may name a bad call)."""
    out = []
    tree = ast.parse(text)
    strings = {
        (n.lineno, n.col_offset)
        for n in ast.walk(tree)
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and hasattr(n, "lineno")
    }
    lines = text.splitlines()
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and (node.lineno, node.col_offset) in strings:
            for ln in range(node.lineno - 1, (node.end_lineno or node.lineno)):
                lines[ln] = ""
    for line in lines:
        out.append(line.split("#", 1)[0])
    return "\n".join(out)


def test_no_unsafe_loading_in_the_packages():
    problems = []
    for path in _sources():
        text = path.read_text(encoding="utf-8")
        code = _code_only(text)
        for what, pattern in UNSAFE_TEXT.items():
            for m in pattern.finditer(code):
                problems.append(f"{path.relative_to(ROOT)}:{code[: m.start()].count(chr(10)) + 1}: {what}")
        for node in ast.walk(ast.parse(text)):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            if isinstance(f, ast.Name) and f.id in ("eval", "exec", "__import__"):
                problems.append(f"{path.relative_to(ROOT)}:{node.lineno}: builtin {f.id}()")
            if isinstance(f, ast.Attribute) and f.attr == "load" and isinstance(f.value, ast.Name):
                if f.value.id == "torch":
                    safe = any(
                        k.arg == "weights_only" and isinstance(k.value, ast.Constant) and k.value.value is True
                        for k in node.keywords
                    )
                    if not safe:
                        problems.append(f"{path.relative_to(ROOT)}:{node.lineno}: torch.load without weights_only=True")
                if f.value.id in ("pickle", "dill", "joblib", "marshal"):
                    problems.append(f"{path.relative_to(ROOT)}:{node.lineno}: {f.value.id}.load")
    assert not problems, "\n".join(problems)


def test_the_scan_finds_what_it_must():
    """The scanner itself: each unsafe form is caught, the safe forms are not."""
    bad = (
        "import pickle\nimport yaml, torch\nyaml.load(t)\nyaml.load(t, Loader=yaml.FullLoader)\n"
        "torch.load(p)\ntorch.load(p, weights_only=False)\neval('1')\nnp.load(p, allow_pickle=True)\n"
    )
    good = (
        '"""yaml.load( in a docstring"""\nyaml.safe_load(t)  # yaml.load(\ntorch.load(p, weights_only=True)\nm.eval()\n'
    )
    code = _code_only(bad)
    hits = [w for w, p in UNSAFE_TEXT.items() if p.search(code)]
    assert len(hits) == 4
    calls = [n for n in ast.walk(ast.parse(bad)) if isinstance(n, ast.Call)]
    torch_unsafe = [
        c
        for c in calls
        if isinstance(c.func, ast.Attribute)
        and c.func.attr == "load"
        and getattr(c.func.value, "id", "") == "torch"
        and not any(k.arg == "weights_only" and getattr(k.value, "value", None) is True for k in c.keywords)
    ]
    assert len(torch_unsafe) == 2
    assert not [w for w, p in UNSAFE_TEXT.items() if p.search(_code_only(good))]


def test_yaml_loaders_refuse_python_tags(tmp_path):
    """A YAML file asking for a Python object is an error, not an object (safe loading)."""
    from vispose.camera.files import load_camera
    from vispose.keyed import load_yaml

    p = tmp_path / "camchain.yaml"
    p.write_text("cam0: !!python/object/apply:os.system ['touch " + str(tmp_path / "PWNED") + "']\n")
    for load in (load_yaml, load_camera):
        with pytest.raises(VisposeError, match=r"camchain\.yaml"):
            load(p)
    assert not (tmp_path / "PWNED").exists()


# ---------------------------------------------------------------------------------------------
# paths inside dataset files
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("rel", ["../outside.png", "a/../../outside.png", "/etc/passwd", "a/\x00b"])
def test_resolve_inside_refuses_escapes(tmp_path, rel):
    root = tmp_path / "dataset"
    root.mkdir()
    with pytest.raises(VisposeError, match=r"outside its dataset root|NUL"):
        resolve_inside(root, rel)


def test_resolve_inside_follows_symlinks_and_allows_when_asked(tmp_path):
    root = tmp_path / "dataset"
    (root / "images").mkdir(parents=True)
    (tmp_path / "elsewhere").mkdir()
    (root / "link").symlink_to(tmp_path / "elsewhere")
    assert resolve_inside(root, "images/000000.png") == (root / "images" / "000000.png").resolve()
    with pytest.raises(VisposeError, match="outside"):
        resolve_inside(root, "link/x.png")  # a symlink out of the root is an escape too
    assert resolve_inside(root, "../elsewhere/x.png", allow_outside=True) == (tmp_path / "elsewhere" / "x.png")


def _project_text(images_path: str) -> str:
    import json

    from fuzz_loaders import PROJECT_SEED

    data = json.loads(PROJECT_SEED)
    data["inputs"]["images"]["path"] = images_path
    return json.dumps(data)


def test_project_input_paths_stay_inside(tmp_path):
    from vispose.project import load_project

    p = tmp_path / "scene.vispose.json"
    for escape in ("../../../../etc", "/etc"):
        p.write_text(_project_text(escape))
        with pytest.raises(VisposeError, match=r"scene\.vispose\.json.*outside"):
            load_project(p, verify="skip")
        assert load_project(p, verify="skip", allow_outside=True).inputs.images.path == Path("/etc")


def test_coco_file_names_stay_inside(tmp_path):
    import json

    from fuzz_loaders import COCO_SEED

    from uwhandles.dataset.crops import CropOptions, plan_jobs
    from vispose.export.coco_read import dataset_from_dict

    data = json.loads(COCO_SEED)
    data["images"][0]["file_name"] = "../../outside.png"
    ds = dataset_from_dict(data, tmp_path / "annotations.json")
    with pytest.raises(VisposeError, match=r"file_name '\.\./\.\./outside\.png' points outside"):
        plan_jobs(ds, tmp_path / "images", tmp_path / "crops", CropOptions())
    jobs = plan_jobs(ds, tmp_path / "images", tmp_path / "crops", CropOptions(allow_outside=True))
    assert any(Path(j.image_path) == (tmp_path.parent / "outside.png").resolve() for j in jobs)


def test_mesh_face_budget_is_the_default(tmp_path):
    """``vispose.models.MAX_FACES`` applies to every mesh load unless a caller lowers it."""
    import inspect

    import trimesh

    from vispose.models import MAX_FACES, load_mesh

    assert inspect.signature(load_mesh).parameters["max_faces"].default == MAX_FACES
    sphere = trimesh.creation.icosphere(subdivisions=2)
    path = tmp_path / "sphere.ply"
    sphere.export(path)
    assert len(load_mesh(path).faces) == len(sphere.faces) <= MAX_FACES
    with pytest.raises(VisposeError, match=rf"sphere\.ply.*{len(sphere.faces)} faces, more than the limit"):
        load_mesh(path, max_faces=len(sphere.faces) - 1)
    assert np.isfinite(load_mesh(path).vertices).all()


@pytest.mark.parametrize("where", ["absolute", "climbing"])
def test_project_object_model_files_stay_inside(tmp_path, capsys, where):
    """An object's ``model`` given as a mesh path obeys the root rule of every other input:
    ``vispose export`` refuses it (one line, exit 2, nothing written) unless --allow-outside."""
    import json
    import shutil

    from hardening_fixtures import write_tiny_scene

    from vispose.cli import main as vispose_main
    from vispose.project import load_project

    scene = write_tiny_scene(tmp_path / "scene", frames=2, objects=1)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(scene.root / "box.ply", elsewhere / "box.ply")
    model = str(elsewhere / "box.ply") if where == "absolute" else "../elsewhere/box.ply"
    data = json.loads(scene.project_path.read_text())
    data["objects"][0]["model"] = data["categories"][0]["name"] = model
    scene.project_path.write_text(json.dumps(data))
    out = scene.root / "annotations.json"
    assert vispose_main(["export", str(scene.project_path), "-o", str(out), "--no-verify", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "objects[0].model" in err and "outside" in err and "--allow-outside" in err, err
    assert not out.exists()
    loaded = load_project(scene.project_path, verify="skip", allow_outside=True).instances[1].model
    assert Path(loaded) == (elsewhere / "box.ply").absolute()
    # a mesh path inside the project's folder is fine
    data["objects"][0]["model"] = data["categories"][0]["name"] = "box.ply"
    scene.project_path.write_text(json.dumps(data))
    assert Path(load_project(scene.project_path, verify="skip").instances[1].model) == scene.root / "box.ply"


def test_relative_model_files_are_relative_to_the_project(tmp_path, monkeypatch, capsys):
    """A model written as a relative mesh path (``models/box.ply``) is relative to the project
    file's folder, whatever the working folder: export finds it (the COCO category is named by
    the file's stem, not a path of this machine), a save keeps it relative, and a project saved
    into another folder (``cull -o``) is rewritten to point at the same file."""
    import json
    import shutil

    from hardening_fixtures import write_tiny_scene

    from vispose.cli import main as vispose_main
    from vispose.project import load_project

    scene = write_tiny_scene(tmp_path / "scene", frames=2, objects=1)
    (scene.root / "models").mkdir()
    shutil.move(scene.root / "box.ply", scene.root / "models" / "box.ply")
    data = json.loads(scene.project_path.read_text())
    data["objects"][0]["model"] = data["categories"][0]["name"] = "models/box.ply"
    scene.project_path.write_text(json.dumps(data))
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # nothing named models/box.ply here
    out = scene.root / "annotations.json"
    assert vispose_main(["export", str(scene.project_path), "-o", str(out), "--no-verify", "-q"]) == 0, (
        capsys.readouterr().err
    )
    coco = json.loads(out.read_text())
    assert [c["name"] for c in coco["categories"]] == ["box"]
    assert (out.parent / coco["categories"][0]["model_file"]).resolve() == (scene.root / "models" / "box.ply").resolve()
    # saved again where it is: still relative, byte for byte the same model text
    from vispose.project import save_project

    save_project(load_project(scene.project_path, verify="skip"), scene.project_path)
    again = json.loads(scene.project_path.read_text())
    assert again["objects"][0]["model"] == again["categories"][0]["name"] == "models/box.ply"
    # saved into another folder: rewritten relative to the new file, the same mesh
    moved = tmp_path / "other" / "p.vispose.json"
    save_project(load_project(scene.project_path, verify="skip"), moved)
    text = json.loads(moved.read_text())["objects"][0]["model"]
    assert (moved.parent / text).resolve() == (scene.root / "models" / "box.ply").resolve()
    # an object map's relative mesh path is relative to the object map
    from vispose.project import load_objects_yaml

    (scene.root / "objects.yaml").write_text(
        "objects:\n  - {id: 1, model: models/box.ply, world_T_obj: [0, 0, 1, 1, 0, 0, 0]}\n"
    )
    [entry] = load_objects_yaml(scene.root / "objects.yaml")
    assert Path(entry["model"]) == scene.root / "models" / "box.ply"
