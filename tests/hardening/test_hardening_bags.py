"""Bags as they come (issue #25 §2): each crafted bad bag, written with rosbags here, is one line
naming the bag and the problem, exit status 2, no traceback; a bz2 bomb is stopped at its first
bytes or at the size cap and a kill leaves no temporary; the bounds of tag SLAM's inputs (§3)."""

from __future__ import annotations

import bz2
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import APRILTAG_MSG, ARRAY_MSG, array_message, typestore, write_bag, write_problem

from vispose.cli import main as cli_main
from vispose.errors import VisposeError
from vispose.tagslam.bag import load_bag_detections

TOPICS, NAMES = ["/cam0/tags", "/cam1/tags"], ["cam0", "cam1"]
ROS1_MAGIC = b"#ROSBAG V2.0\n"  # the first bytes of every ROS1 bag (rosbag format 2.0)


@pytest.fixture(scope="module")
def problem(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    folder = tmp_path_factory.mktemp("bags")
    return folder, write_problem(folder, n_stamps=6)


def _args(folder: Path, bag: Path, out: Path, *extra: str) -> list[str]:
    return [
        "tagslam",
        "--tagslam-config",
        str(folder / "tagslam.yaml"),
        "--cameras",
        str(folder / "cameras.yaml"),
        "--bag",
        str(bag),
        "-o",
        str(out),
        *extra,
    ]


def _one_line(capfd: pytest.CaptureFixture[str], argv: list[str], pattern: str) -> str:
    """Run ``vispose`` in this process: exit status 2 and one line on stderr matching ``pattern``."""
    assert cli_main(argv) == 2
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert re.search(pattern, err[0]), err[0]
    return err[0]


def _subprocess(argv: list[str], tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    full_env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), **env}
    return subprocess.run(
        [sys.executable, "-m", "vispose", *argv], capture_output=True, text=True, timeout=300, env=full_env
    )


def _raw_bag(path: Path, msgtype: str, raws: list[bytes], defs: dict[str, str] | None = None) -> Path:
    """A ROS1 bag with ``raws`` (serialized messages, any bytes) on /cam0/tags as ``msgtype``;
    ``defs``: the bag's own message definitions (ROS msg text) in place of the usual ones."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = typestore()
    if defs is not None:
        store = get_typestore(Stores.ROS1_NOETIC)
        for name, text in defs.items():
            store.register(get_types_from_msg(text, name))
    with Writer(path) as w:
        conn = w.add_connection("/cam0/tags", msgtype, typestore=store)
        for k, raw in enumerate(raws):
            w.write(conn, 1_600_000_000_000_000_000 + k, raw)
    return path


def _corner_message(tags: list[tuple[int, np.ndarray]], family: str = "tag36h11") -> bytes:
    store = typestore()
    T = store.types
    P = T["geometry_msgs/msg/Point"]
    dets = [
        T["apriltag_msgs/msg/Apriltag"](
            id=t,
            family=family,
            hamming=0,
            border=1,
            bits=6,
            center=P(x=0.0, y=0.0, z=0.0),
            corners=[P(x=float(u), y=float(v), z=0.0) for u, v in uv],
        )
        for t, uv in tags
    ]
    msg = array_message(store, "ros1", 1_600_000_000_000_000_000, "cam0", dets)
    return bytes(store.serialize_ros1(msg, "apriltag_msgs/msg/ApriltagArrayStamped"))


SQUARE = np.array([[100.0, 100.0], [140.0, 100.0], [140.0, 140.0], [100.0, 140.0]])


# -- the bz2 bomb --------------------------------------------------------------------------------


def test_a_bz2_bomb_is_refused_at_its_first_bytes(problem, tmp_path: Path, capfd) -> None:
    folder, _ = problem
    bomb = tmp_path / "tag_detections.bag.bz2"
    bomb.write_bytes(bz2.compress(bytes(256 << 20)))  # 256 MB of zeros in a few hundred bytes
    assert bomb.stat().st_size < 1000
    t0 = time.perf_counter()
    _one_line(
        capfd, _args(folder, bomb, tmp_path / "out"), r"tag_detections\.bag\.bz2: not a ROS1 bag: it decompresses"
    )
    assert time.perf_counter() - t0 < 5.0  # was: all of it decompressed first


def test_a_bz2_bag_over_the_cap_is_refused_and_the_flag_raises_it(problem, tmp_path: Path, capfd) -> None:
    folder, _ = problem
    bomb = tmp_path / "big.bag.bz2"
    bomb.write_bytes(bz2.compress(ROS1_MAGIC + bytes(24 << 20)))
    line = _one_line(
        capfd, _args(folder, bomb, tmp_path / "out", "--max-bag-mb", "8"), r"decompresses to more than 8 MB"
    )
    assert "--max-bag-mb" in line
    with pytest.raises(VisposeError, match="not a readable ROS1 bag"):  # under the cap: read, and not a bag
        load_bag_detections(bomb, TOPICS, NAMES, max_bytes=32 << 20)


@pytest.mark.parametrize("fmt", ["BZ2", "LZ4"])
def test_a_chunk_compressed_inside_the_bag_is_capped_too(tmp_path: Path, fmt: str) -> None:
    from rosbags.rosbag1 import Writer

    bag = tmp_path / "chunks.bag"
    store = typestore()
    writer = Writer(bag)
    writer.set_compression(getattr(Writer.CompressionFormat, fmt))
    with writer as w:
        conn = w.add_connection("/cam0/tags", "apriltag_msgs/msg/ApriltagArrayStamped", typestore=store)
        big = [(t, SQUARE) for t in range(500)]  # one message of ~ 60 kB in one compressed chunk
        w.write(conn, 1_600_000_000_000_000_000, _corner_message(big, family=""))
    assert len(load_bag_detections(bag, TOPICS[:1], NAMES[:1])) == 500
    with pytest.raises(VisposeError, match="a chunk of the bag decompresses to more than"):
        load_bag_detections(bag, TOPICS[:1], NAMES[:1], max_bytes=10_000)


def test_a_killed_decompression_leaves_no_temporary(problem, tmp_path: Path) -> None:
    """SIGKILL while a bag far over the in-memory size is being decompressed: $TMPDIR is empty
    (the spill file never had a name); the old reader left a .vispose-bag-*.bag of the size so far."""
    folder, _ = problem
    one = bz2.compress(bytes(16 << 20))
    bomb = tmp_path / "slow.bag.bz2"
    bomb.write_bytes(bz2.compress(ROS1_MAGIC) + one * 200)  # 3.2 GB in 200 bz2 streams
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), "TMPDIR": str(tmp)}
    argv = [sys.executable, "-m", "vispose", *_args(folder, bomb, tmp_path / "out", "--max-bag-mb", "100000")]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not _spilled(proc.pid, tmp):
            time.sleep(0.05)
        assert _spilled(proc.pid, tmp), "the decompression never reached the disk"
        assert list(tmp.iterdir()) == []  # even while it runs, nothing named
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert list(tmp.iterdir()) == []


def _spilled(pid: int, tmp: Path) -> bool:
    """Whether process ``pid`` holds a file open under ``tmp`` (named or unlinked)."""
    try:
        targets = [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")]
    except OSError:
        return False
    return any(t.startswith(str(tmp)) for t in targets) or bool(list(tmp.iterdir()))


# -- what is in the bag -------------------------------------------------------------------------


def test_a_topic_of_another_type_is_named_with_what_is_supported(problem, tmp_path: Path, capfd) -> None:
    folder, _ = problem
    store = typestore()
    raw = bytes(store.serialize_ros1(store.types["std_msgs/msg/String"](data="hello"), "std_msgs/msg/String"))
    bag = _raw_bag(tmp_path / "string.bag", "std_msgs/msg/String", [raw])
    line = _one_line(
        capfd,
        _args(folder, bag, tmp_path / "out", "--camera-name", "cam0"),
        r"string\.bag: topic /cam0/tags carries std_msgs/String",
    )
    assert "apriltag_msgs/ApriltagArrayStamped" in line and "apriltag_ros/AprilTagDetectionArray" in line


@pytest.mark.parametrize(
    ("what", "cut", "pattern"),
    [
        ("short", lambda raw: raw[:10], r"message 1 on /cam0/tags \(apriltag_msgs/msg/ApriltagArrayStamped\) cannot"),
        (
            "huge array count",
            lambda raw: raw[:20] + b"\xff\xff\xff\x7f" + raw[24:],
            r"message 1 on /cam0/tags .* cannot be read",
        ),
        ("garbage", lambda raw: bytes(range(256)) * 3, r"message 1 on /cam0/tags .* cannot be read"),
    ],
)
def test_a_message_that_cannot_be_decoded_is_named(problem, tmp_path: Path, capfd, what, cut, pattern) -> None:
    folder, _ = problem
    raw = _corner_message([(3, SQUARE)])
    bag = _raw_bag(tmp_path / "bad.bag", "apriltag_msgs/msg/ApriltagArrayStamped", [raw, cut(raw)])
    _one_line(
        capfd, _args(folder, bag, tmp_path / "out", "--camera-name", "cam0"), pattern.replace("message 1", "message 2")
    )


@pytest.mark.parametrize(
    ("tag", "family", "pattern"),
    [
        (-5, "tag36h11", r"tag id -5 is outside tag36h11 \(0\.\.586\)"),
        (2**31 - 1, "tag36h11", r"tag id 2147483647 is outside tag36h11"),
        (587, "tag36h11", r"tag id 587 is outside tag36h11"),
        (70000, "", r"tag id 70000 is outside every AprilTag family \(0\.\.65534\)"),
    ],
)
def test_tag_ids_are_checked_against_the_family(problem, tmp_path: Path, capfd, tag, family, pattern) -> None:
    folder, _ = problem
    bag = _raw_bag(
        tmp_path / "ids.bag", "apriltag_msgs/msg/ApriltagArrayStamped", [_corner_message([(tag, SQUARE)], family)]
    )
    _one_line(
        capfd,
        _args(folder, bag, tmp_path / "out", "--camera-name", "cam0"),
        r"ids\.bag: message 1 on /cam0/tags .*" + pattern,
    )


def test_a_bag_whose_own_definition_has_other_array_sizes_is_named(problem, tmp_path: Path, capfd) -> None:
    """The bag's own definition says ``Point[] corners`` and a tag has 3 of them."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    folder, _ = problem
    defs = {
        "apriltag_msgs/msg/Apriltag": APRILTAG_MSG.replace("Point[4] corners", "Point[] corners"),
        "apriltag_msgs/msg/ApriltagArrayStamped": ARRAY_MSG,
    }
    store = get_typestore(Stores.ROS1_NOETIC)
    for name, text in defs.items():
        store.register(get_types_from_msg(text, name))
    T = store.types
    P = T["geometry_msgs/msg/Point"]
    tag = T["apriltag_msgs/msg/Apriltag"](
        id=3, family="tag36h11", hamming=0, border=1, bits=6, center=P(x=0.0, y=0.0, z=0.0),
        corners=[P(x=1.0, y=2.0, z=0.0)] * 3,
    )  # fmt: skip
    msg = array_message(store, "ros1", 1_600_000_000_000_000_000, "cam0", [tag])
    raw = bytes(store.serialize_ros1(msg, "apriltag_msgs/msg/ApriltagArrayStamped"))
    bag = _raw_bag(tmp_path / "three.bag", "apriltag_msgs/msg/ApriltagArrayStamped", [raw], defs)
    _one_line(
        capfd,
        _args(folder, bag, tmp_path / "out", "--camera-name", "cam0"),
        r"message 1 on /cam0/tags .* tag 3 has 3 corners, expected 4",
    )


def test_a_damaged_bag_is_one_error_whatever_the_damage(problem, tmp_path: Path) -> None:
    """Bytes of a real bag overwritten at random, 60 times (index, chunk headers, messages): each
    either reads or is one VisposeError naming the bag; no other exception escapes."""
    folder, _ = problem
    good = (folder / "tag_detections.bag").read_bytes()
    rng = np.random.default_rng(25)
    outcomes = {"read": 0, "refused": 0}
    for k in range(60):
        data = bytearray(good)
        for at in rng.integers(13, len(data), size=int(rng.integers(1, 8))):
            data[at] = int(rng.integers(0, 256))
        bag = tmp_path / f"damaged{k}.bag"
        bag.write_bytes(bytes(data))
        try:
            load_bag_detections(bag, TOPICS, NAMES)
            outcomes["read"] += 1
        except VisposeError as exc:
            assert str(bag) in str(exc) and "\n" not in str(exc)
            outcomes["refused"] += 1
    assert outcomes["refused"] > 0, outcomes


def test_a_truncated_bag_is_one_error(problem, tmp_path: Path, capfd) -> None:
    folder, _ = problem
    good = (folder / "tag_detections.bag").read_bytes()
    bag = tmp_path / "cut.bag"
    bag.write_bytes(good[: len(good) // 2])
    _one_line(
        capfd,
        _args(folder, bag, tmp_path / "out", "--camera-name", "cam0"),
        r"cut\.bag: (not a readable ROS1 bag|damaged bag)",
    )


def test_repeated_messages_are_kept_once_and_counted(tmp_path: Path) -> None:
    """A merged bag: each message twice. The old reader passed both copies on and the solver
    dropped every detection as 'seen twice in one image'."""
    once, twice = tmp_path / "once", tmp_path / "twice"
    write_problem(once, n_stamps=4)
    write_problem(twice, n_stamps=4, repeat=2)
    a = load_bag_detections(once / "tag_detections.bag", TOPICS, NAMES)
    b = load_bag_detections(twice / "tag_detections.bag", TOPICS, NAMES)
    assert len(b) == len(a) > 0 and np.array_equal(a.corners_uv, b.corners_uv) and np.array_equal(a.tag, b.tag)
    assert b.read == 2 * len(a) and b.line().startswith(f"bag: {2 * len(a)} tag detections read, {len(a)} repeated")
    assert b.read == len(b) + sum(n for _, n in b.dropped)


def test_nan_corners_are_counted_without_a_numpy_warning(problem, tmp_path: Path) -> None:
    """NaN and infinite corners: dropped, counted in the summary, nothing on stderr (the solve
    runs with every RuntimeWarning an error)."""
    folder, truth = problem
    messages = [list(m) for m in truth["messages"]]
    t, uv, T_, size = messages[0][2][0]
    messages[0][2] = [(t, np.full((4, 2), np.nan), T_, size), *messages[0][2][1:]]
    t, uv, T_, size = messages[1][2][0]
    messages[1][2] = [(t, uv + np.array([np.inf, 0.0]), T_, size), *messages[1][2][1:]]
    bag = tmp_path / "nan.bag"
    write_bag(bag, "ros1", [tuple(m) for m in messages])
    argv = [
        "-W",
        "error::RuntimeWarning",
        "-m",
        "vispose",
        *_args(folder, bag, tmp_path / "out", "--camera-poses", str(folder / "camera_poses.yaml")),
    ]
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    proc = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert "2 with non-finite corners" in proc.stdout


# -- the bounds of tag SLAM's inputs (§3) ---------------------------------------------------------


def test_two_cameras_on_one_topic_are_refused(problem, tmp_path: Path, capfd) -> None:
    folder, _ = problem
    cams = tmp_path / "cameras.yaml"
    cams.write_text((folder / "cameras.yaml").read_text().replace("/cam1/tags", "/cam0/tags"))
    argv = _args(folder, folder / "tag_detections.bag", tmp_path / "out")
    argv[argv.index("--cameras") + 1] = str(cams)
    _one_line(capfd, argv, r"cameras cam0 and cam1 share tagtopic /cam0/tags")


def test_thousands_of_cameras_are_refused_at_once(problem, tmp_path: Path, capfd) -> None:
    folder, _ = problem
    entry = (folder / "cameras.yaml").read_text().split("cam1:")[0].split("cam0:")[1]
    cams = tmp_path / "cameras.yaml"
    cams.write_text("".join(f"cam{i}:{entry}" for i in range(2000)))
    argv = _args(folder, folder / "tag_detections.bag", tmp_path / "out")
    argv[argv.index("--cameras") + 1] = str(cams)
    t0 = time.perf_counter()
    _one_line(capfd, argv, r"cameras\.yaml: 2000 cameras: a rig of more than 64 is not supported")
    assert time.perf_counter() - t0 < 30  # was: minutes loading every camera, then an unusable rig


def test_a_drop_rms_below_the_scatter_is_refused(problem, tmp_path: Path, capfd) -> None:
    folder, _ = problem
    argv = _args(folder, folder / "tag_detections.bag", tmp_path / "out", "--robust", "--drop-rms", "1e-9")
    _one_line(capfd, argv, r"--drop-rms 1e-09 px would reject \d+ of \d+ observations \(corner RMS")


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        (
            "1000000000000000000000000000000",
            r"id: expected an integer >= 0 and <= 65534, got 1000000000000000000000000000000",
        ),
        ("1.0e+30", r"id: expected an integer"),
        ("65535", r"id: expected an integer >= 0 and <= 65534, got 65535"),
    ],
)
def test_tag_ids_in_tagslam_yaml_are_bounded(problem, tmp_path: Path, capfd, value, pattern) -> None:
    folder, _ = problem
    cfg = tmp_path / "tagslam.yaml"
    cfg.write_text((folder / "tagslam.yaml").read_text().replace("- id: 0", f"- id: {value}"))
    argv = _args(folder, folder / "tag_detections.bag", tmp_path / "out")
    argv[argv.index("--tagslam-config") + 1] = str(cfg)
    _one_line(capfd, argv, r"tagslam\.yaml:\d+: bodies\[0\]\.room\.tags\[0\]\." + pattern)


def test_a_board_past_the_last_id_is_refused(problem, tmp_path: Path, capfd) -> None:
    folder, _ = problem
    cfg = tmp_path / "tagslam.yaml"
    cfg.write_text((folder / "tagslam.yaml").read_text().replace("tag_rows: 2", "tag_rows: 1000000000"))
    argv = _args(folder, folder / "tag_detections.bag", tmp_path / "out")
    argv[argv.index("--tagslam-config") + 1] = str(cfg)
    _one_line(capfd, argv, r"tag_rows: a board of 1000000000 x 2 tags from id 10 runs past id 65534")


def test_the_bag_errors_through_a_real_subprocess(problem, tmp_path: Path) -> None:
    """One case end to end as users run it: exit status 2, one line, no traceback."""
    folder, _ = problem
    bomb = tmp_path / "x.bag.bz2"
    bomb.write_bytes(bz2.compress(bytes(1 << 20)))
    proc = _subprocess(_args(folder, bomb, tmp_path / "out"), tmp_path)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "not a ROS1 bag" in lines[0], proc.stderr


@pytest.mark.parametrize(
    ("what", "damage"),
    [
        ("garbage metadata.yaml", lambda bag: (bag / "metadata.yaml").write_text("{[")),
        ("database missing", lambda bag: [p.unlink() for p in bag.glob("*.db3")]),
        ("database cut", lambda bag: [p.write_bytes(p.read_bytes()[:3000]) for p in bag.glob("*.db3")]),
    ],
)
def test_a_damaged_ros2_bag_folder_is_one_error(tmp_path: Path, what, damage) -> None:
    write_problem(tmp_path, n_stamps=2, kind="ros2")
    bag = tmp_path / "tag_detections"
    damage(bag)
    with pytest.raises(VisposeError, match=r"tag_detections: not a readable ROS2 bag: ") as exc:
        load_bag_detections(bag, TOPICS, NAMES)
    assert "\n" not in str(exc.value)
