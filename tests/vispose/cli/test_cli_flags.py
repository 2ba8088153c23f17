"""One set of flags: every command of ``vispose`` and ``uwhandles`` spells the shared flags the
same way (``--camera``/``--camera-name``, ``-o/--output``, ``--models``, ``--workers``), the
spellings they replaced still parse to the same value (hidden from ``--help``), and values may
start with a minus sign."""

from __future__ import annotations

import argparse
import re

import pytest

from vispose.cli.framework import DEFAULT_WORKERS, build_parser

CLIS = {"vispose": "vispose.cli", "uwhandles": "uwhandles.cli"}


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _commands() -> dict[str, tuple[str, argparse.ArgumentParser]]:
    """command name -> (program, its parser), both CLIs (a command may move between them)."""
    found: dict[str, tuple[str, argparse.ArgumentParser]] = {}
    for prog, package in CLIS.items():
        for name, sub in _subparsers(build_parser(prog, package, "")).items():
            found[name] = (prog, sub)
    return found


COMMANDS = _commands()


def _parser(command: str) -> argparse.ArgumentParser:
    words = command.split()
    parser = COMMANDS[words[0]][1]
    for w in words[1:]:
        parser = _subparsers(parser)[w]
    return parser


def _parse(command: str, argv: list[str]) -> dict[str, object]:
    prog = COMMANDS[command.split()[0]][0]
    ns = build_parser(prog, CLIS[prog], "").parse_args([*command.split(), *argv])
    return {k: v for k, v in vars(ns).items() if k != "_run"}


#: the smallest argument list each command parses (the shared flags among them)
BASE = {
    "annotate": [],
    "camera-info": ["cal.yaml"],
    "contact-sheet": ["a.json", "--images", "imgs", "-o", "sheet.png"],
    "cull": ["a.json", "-o", "c.json"],
    "demo": [],
    "detect": ["imgs"],
    "export": ["p.vispose.json", "-o", "a.json"],
    "perspective": ["f.png", "--camera", "cal.yaml", "--pixel", "1,2", "-o", "v.png"],
    "project new": ["--images", "imgs", "--camera", "cal.yaml", "--poses", "p.csv", "-o", "p.vispose.json"],
    "project info": ["p.vispose.json"],
    "project rehash": ["p.vispose.json"],
    "project place": ["p.vispose.json", "--object", "1", "--points", "clicks.csv"],
    "project refine": ["p.vispose.json"],
    "project lock": ["p.vispose.json", "--object", "1"],
    "project unlock": ["p.vispose.json", "--object", "1"],
    "render": ["--camera", "cal.yaml", "--model", "m", "--T-cam-obj", "0,0,1,1,0,0,0", "-o", "o.png"],
    "tagslam": ["--images", "imgs", "--camera", "cal.yaml", "--tags", "t.yaml", "-o", "slam"],
    "baseline": ["--train", "t.json", "--gt", "g.json", "-o", "p.json"],
    "crops": ["a.json", "--images", "imgs", "-o", "crops"],
    "eval": ["--gt", "g.json", "--pred", "p.json"],
    "merge": ["a.json", "b.json", "-o", "m.json"],
    "predict": ["a.json", "--checkpoint", "c.pt", "--images", "imgs", "-o", "p.json"],
    "split": ["a.json", "--train", "s1", "-o", "splits"],
    "stats": ["a.json"],
    "study": ["--train", "t.json", "--test", "x.json", "--images", "imgs", "-o", "study"],
    "synth": ["out"],
    "train": [],
}

#: the shared flags each command has: flag -> dest ("OUT"/"FILE": a positional of that dest)
FLAGS: dict[str, dict[str, str]] = {
    "annotate": {"--camera": "camera", "--camera-name": "camera_name", "--models": "models", "-o": "output"},
    "camera-info": {"FILE": "camera", "--camera-name": "camera_name"},
    "contact-sheet": {"-o": "output", "--models": "models"},
    "cull": {"-o": "output"},
    "demo": {"-o": "output", "--workers": "workers"},
    "detect": {"--camera": "camera", "--camera-name": "camera_name", "-o": "output", "--workers": "workers"},
    "export": {"-o": "output", "--workers": "workers"},
    "perspective": {"--camera": "camera", "--camera-name": "camera_name", "-o": "output"},
    "project new": {
        "--camera": "camera",
        "--camera-name": "camera_name",
        "--models": "models",
        "-o": "output",
        "--project-name": "project_name",
    },
    "project info": {},
    "project rehash": {},
    "project place": {"-o": "output"},
    "project refine": {"-o": "output"},
    "project lock": {},
    "project unlock": {},
    "render": {"--camera": "camera", "--camera-name": "camera_name", "--models": "models", "-o": "output"},
    "tagslam": {"--camera": "camera", "--camera-name": "camera_name", "-o": "output", "--workers": "workers"},
    "baseline": {"-o": "output"},
    "crops": {"-o": "output", "--workers": "workers"},
    "eval": {"--models": "models", "-o": "output"},
    "merge": {"-o": "output"},
    "predict": {"-o": "output"},
    "split": {"-o": "output"},
    "stats": {},
    "study": {"-o": "output", "--models": "models"},
    "synth": {"OUT": "output", "-o": "output", "--camera": "camera", "--camera-name": "camera_name"},
    "train": {"-o": "output"},
}

#: (command, old spelling, new spelling, value): the old one stays a hidden alias for one release
ALIASES = [
    ("camera-info", "--name", "--camera-name", "fisheye"),
    ("perspective", "--name", "--camera-name", "fisheye"),
    ("project new", "--name", "--project-name", "seq01"),
    ("render", "--registry", "--models", "models.yaml"),
    ("demo", "--out", "--output", "demo-out"),
    ("crops", "--out", "--output", "crops-out"),
    ("eval", "--out", "--output", "results"),
    ("predict", "--out", "--output", "pred.json"),
    ("split", "--out", "--output", "splits-out"),
    ("study", "--out", "--output", "study-out"),
    ("train", "--out", "--output", "runs/x"),
]


def _without_output(argv: list[str]) -> list[str]:
    if "-o" not in argv:
        return list(argv)
    i = argv.index("-o")
    return argv[:i] + argv[i + 2 :]


def _shows(text: str, flag: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", text) is not None


def test_every_command_is_in_the_tables():
    names = (set(COMMANDS) - {"project"}) | {f"project {a}" for a in _subparsers(COMMANDS["project"][1])}
    assert names == set(BASE) == set(FLAGS), "add new commands to BASE and FLAGS"


@pytest.mark.parametrize("command", sorted(FLAGS))
def test_shared_flags_exist_with_one_dest(command):
    parser = _parser(command)
    options = parser._option_string_actions
    positionals = {a.dest: a for a in parser._actions if not a.option_strings}
    for flag, dest in FLAGS[command].items():
        if flag.isupper():
            assert dest in positionals, f"{command}: positional {flag}"
            continue
        assert flag in options, f"{command}: {flag} missing"
        assert options[flag].dest == dest
        assert options[flag].help is not argparse.SUPPRESS
    if "-o" in FLAGS[command]:
        assert options["--output"] is options["-o"], f"{command}: -o and --output are one flag"
    assert _parse(command, BASE[command])  # the base list parses


#: commands whose own ``--name`` names what they make (not the old spelling of --camera-name or
#: --project-name): ``project place --model`` names the new instance
OWN_NAME = {"project place"}


@pytest.mark.parametrize("command", sorted(FLAGS))
def test_no_visible_old_spelling_and_one_workers_default(command):
    parser = _parser(command)
    visible = {s: a for s, a in parser._option_string_actions.items() if a.help is not argparse.SUPPRESS}
    old_spellings = {"--out", "--registry"} | (set() if command in OWN_NAME else {"--name"})
    assert not old_spellings & set(visible), f"{command} still shows an old spelling"
    if command in OWN_NAME:  # and it is not an alias of a shared flag
        assert visible["--name"].dest == "name" and visible["--name"].option_strings == ["--name"]
    text = parser.format_help()
    for action in set(visible.values()):
        if action.dest == "output":
            assert {"-o", "--output"} <= set(action.option_strings)
        if action.dest == "models":
            assert action.option_strings == ["--models"]
        if action.dest == "camera_name":
            assert action.option_strings == ["--camera-name"]
        if action.dest == "workers":
            assert action.default == DEFAULT_WORKERS
            assert f"default {DEFAULT_WORKERS}" in " ".join(text.split())
    for old in sorted(old_spellings):
        assert not _shows(text, old), f"{command} --help shows {old}"


@pytest.mark.parametrize(("command", "old", "new", "value"), ALIASES)
def test_old_spelling_parses_to_the_same_dest(command, old, new, value):
    base = _without_output(BASE[command]) if new == "--output" else BASE[command]
    with_new = _parse(command, [*base, new, value])
    with_old = _parse(command, [*base, old, value])
    assert with_old == with_new
    dest = _parser(command)._option_string_actions[new].dest
    assert with_old[dest] == value or str(with_old[dest]) == value
    assert not _shows(_parser(command).format_help(), old)


def test_required_output_takes_either_spelling_and_names_the_new_one(capsys):
    base = _without_output(BASE["crops"])
    with pytest.raises(SystemExit):
        _parse("crops", base)
    err = capsys.readouterr().err
    assert "-o/--output" in err and not _shows(err, "--out")
    with pytest.raises(SystemExit):  # two spellings of one flag: refused, not silently one of them
        _parse("crops", [*base, "-o", "a", "--out", "b"])


def test_synth_output_positional_or_flag(capsys):
    assert _parse("synth", ["seq"])["output"] == "seq"
    assert _parse("synth", ["-o", "seq", "--frames", "3"])["output"] == "seq"
    for argv in ([], ["a", "-o", "b"]):
        with pytest.raises(SystemExit):
            _parse("synth", argv)
    assert "OUT" in capsys.readouterr().err


def test_demo_output_default_is_kept():
    assert _parse("demo", [])["output"] == "vispose-demo"


def test_negative_first_value_of_comma_lists():
    pose = [-0.7, 0.1, 0.5, 1.0, 0.0, 0.0, 0.0]
    args = _parse(
        "render",
        ["--camera", "c.yaml", "--model", "m", "--T-cam-obj", "-0.7,0.1,0.5,1,0,0,0", "-o", "o.png"],
    )
    assert args["poses"] == [pose]
    args = _parse(
        "render",
        ["--camera", "c.yaml", "--model", "a", "--T-cam-obj", "-.5,0,1,1,0,0,0", "--model", "b"]
        + ["--T-cam-obj", "-1e-1,-2,3,1,0,0,0", "-o", "o.png"],
    )
    assert args["poses"] == [[-0.5, 0, 1, 1, 0, 0, 0], [-0.1, -2, 3, 1, 0, 0, 0]]
    base = ["f.png", "--camera", "c.yaml", "-o", "v.png"]
    assert _parse("perspective", [*base, "--direction", "-1,0,0.5"])["direction"] == [-1.0, 0.0, 0.5]
    assert _parse("perspective", [*base, "--pixel", "-3,4"])["pixel"] == [-3.0, 4.0]


def test_negative_pose_reaches_the_command(tmp_path, capsys):
    """Not argparse's "expected one argument": the command runs and reports the missing camera."""
    from vispose.cli import main

    missing = tmp_path / "missing.yaml"
    argv = ["render", "--camera", str(missing), "--model", "m", "--T-cam-obj", "-0.7,0.1,0.5,1,0,0,0"]
    assert main([*argv, "-o", str(tmp_path / "o.png")]) == 2
    err = capsys.readouterr().err
    assert "expected one argument" not in err and "missing.yaml" in err
