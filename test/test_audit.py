"""``human-limits audit`` on real rosbag2 recordings that the tests write with rosbags, MCAP and sqlite3 alike.

Each recording holds a sequence of poses whose verdicts the test knows from the library (the network through
the same map), in a pattern with a known longest invalid stretch; the audit's numbers must be those. ROS4HRI
body topics are read with the ROS4HRI model expanded from ../shared/models (those tests skip without it), a
second URDF human (test/data/isb_human.urdf) by its own joint names. Broken input ends with one line, exit 2.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from isb_human import ISB_LINKS, ISB_URDF
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from human_limits_ros import cli
from human_limits_ros.audit import longest_stretch
from human_limits_ros.joint_map import JointMap
from human_limits_ros.limbs import LIMBS
from human_limits_ros.model import load_limb_model
from human_limits_ros.testing import console_script
from human_limits_ros.urdf_joints import JOINT_STATE, urdf_joint_map

pytestmark = pytest.mark.timeout(300)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
PERIOD = 1 / 30  # s: a tracker at 30 Hz
PATTERN = [(True, 10), (False, 5), (True, 10), (False, 20), (True, 14), (False, 1)]  # (valid, frames) runs
LONGEST = 20 * PERIOD  # the 20 invalid frames, to the valid frame after them


def joint_state(names, positions, stamp_ns: int):
    kinds = TYPESTORE.types
    header = kinds["std_msgs/msg/Header"](stamp=kinds["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                          nanosec=stamp_ns % 10**9), frame_id="")  # fmt: skip
    message = kinds[JOINT_STATE](header=header, name=list(names), position=np.asarray(positions, dtype=float),
                                 velocity=np.zeros(0), effort=np.zeros(0))  # fmt: skip
    return TYPESTORE.serialize_cdr(message, JOINT_STATE)


def write_recording(path: Path, storage: str, topics: dict[str, list[tuple[list[str], np.ndarray]]],
                    others: tuple[str, ...] = ()) -> Path:  # fmt: skip
    """A recording with JointState topics (frames of names and positions, PERIOD apart) and, for each of
    ``others``, a std_msgs/String topic."""
    with Writer(path, version=9, storage_plugin=STORAGES[storage]) as writer:
        for topic, frames in topics.items():
            connection = writer.add_connection(topic, JOINT_STATE, typestore=TYPESTORE)
            for index, (names, positions) in enumerate(frames):
                stamp = round((1.0 + index * PERIOD) * 1e9)
                writer.write(connection, stamp, joint_state(names, positions, stamp))
        for topic in others:
            connection = writer.add_connection(topic, "std_msgs/msg/String", typestore=TYPESTORE)
            text = TYPESTORE.types["std_msgs/msg/String"](data="hello")
            writer.write(connection, 10**9, TYPESTORE.serialize_cdr(text, "std_msgs/msg/String"))
    return path


def patterned(joint_map: JointMap, model, pool: np.ndarray) -> np.ndarray:
    """Joint values (frames, n_joints) following PATTERN: valid and invalid poses of ``pool`` by the library."""
    valid = joint_map.judge(model, pool).valid
    good, bad = pool[valid], pool[~valid]
    assert len(good) >= 34 and len(bad) >= 26, "the pool needs valid and invalid poses"
    taken = {True: iter(good), False: iter(bad)}
    return np.stack([next(taken[is_valid]) for is_valid, count in PATTERN for _ in range(count)])


def expected_stats(joint_map: JointMap, model, values: np.ndarray) -> dict:
    judged = joint_map.judge(model, values)
    worst = float(judged.value.min())
    return {"frames": len(values), "invalid_share": float((~judged.valid).mean()),
            "unsafe_share": float((~judged.safe).mean()), "outside_box_share": float((~judged.in_box).mean()),
            "min_c_deg": math.degrees(worst),
            "worst_violation_deg": math.degrees(worst) if worst < 0 else None}  # fmt: skip


def run(capsys, *args: str) -> tuple[int, str, str]:
    status = cli.main(["audit", *map(str, args)])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def check_limb(report: dict, expected: dict) -> None:
    for key, value in expected.items():
        assert report[key] == (value if value is None else pytest.approx(value, rel=1e-9, abs=1e-9)), key
    assert report["longest_invalid_s"] == pytest.approx(LONGEST, abs=1e-6)


@pytest.fixture(scope="module")
def models(networks):
    return {limb: load_limb_model(limb, networks) for limb in LIMBS}


@pytest.mark.parametrize("storage", sorted(STORAGES))
def test_native_joint_names_are_audited_per_limb(tmp_path, storage, networks, models, capsys):
    arm, leg = LIMBS["left_arm"], LIMBS["right_leg"]
    joint_map = JointMap.build(list(LIMBS))
    rng = np.random.default_rng(1)
    arm_values = patterned(joint_map, models["left_arm"], arm.sample_box(3000, rng))
    leg_values = patterned(joint_map, models["right_leg"], leg.sample_box(3000, rng))
    names = [*arm.dof_names, "head_pan", *leg.dof_names]
    frames = [(names, np.concatenate([a, [0.3], g])) for a, g in zip(arm_values, leg_values, strict=True)]
    nan_frame = np.concatenate([arm_values[0], [0.0], leg_values[0]])
    nan_frame[0] = np.nan  # a broken frame of the arm: left out, the leg of the same frame still judged
    frames_with_nan = [*frames[:5], (names, nan_frame), *frames[5:]]  # within the first valid run
    recording = write_recording(tmp_path / storage, storage, {"/joint_states": frames_with_nan}, others=("/chatter",))
    status, out, err = run(capsys, recording, "--json", "--network-directory", networks)
    assert status == 0, err
    report = json.loads(out)
    assert report["storage"] == storage and list(report["topics"]) == ["/joint_states"]  # the String topic is not
    topic = report["topics"]["/joint_states"]
    assert topic["body"] is None and topic["messages"] == len(frames) + 1
    assert "1 frames hold NaN or inf" in topic["dropped"]["left_arm"]
    assert set(topic["limbs"]) == {"left_arm", "right_leg"}
    check_limb(topic["limbs"]["left_arm"], expected_stats(joint_map, models["left_arm"], arm_values))
    leg_seen = np.vstack([leg_values[:5], leg_values[:1], leg_values[5:]])  # the leg of the broken frame too
    check_limb(topic["limbs"]["right_leg"], expected_stats(joint_map, models["right_leg"], leg_seen))

    status, out, _ = run(capsys, recording, "--network-directory", networks, "--plot", tmp_path / "c.png")
    assert status == 0
    assert "left_arm" in out and f"{LONGEST:.3f} s" in out and "1 frames hold NaN or inf" in out
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_frames_outside_the_box_are_counted_as_such(tmp_path, networks, models, capsys):
    """Frames outside the training box are invalid whatever C says there, and the share is its own column: a
    topic could read "invalid 100 %" beside "worst C < 0: none" with nothing saying why."""
    arm = LIMBS["left_arm"]
    beyond = arm.neutral.copy()
    beyond[2] = arm.upper[2] + 0.2  # left_shoulder_y beyond its box
    frames = [(list(arm.dof_names), pose) for pose in [arm.neutral] * 10 + [beyond] * 5]
    recording = write_recording(tmp_path / "mcap", "mcap", {"/joint_states": frames})
    status, out, err = run(capsys, recording, "--json", "--network-directory", networks)
    assert status == 0, err
    stats = json.loads(out)["topics"]["/joint_states"]["limbs"]["left_arm"]
    assert stats["outside_box_share"] == pytest.approx(1 / 3) and stats["invalid_share"] == pytest.approx(1 / 3)
    status, out, _ = run(capsys, recording, "--network-directory", networks)
    header, row = out.splitlines()[2:4]
    cells = row.split()
    assert "out of box" in header and cells[:3] == ["left_arm", "15", "33.3%"] and cells[4] == "33.3%"


def test_an_id_without_a_urdf_is_refused(tmp_path, capsys):
    """--links without --urdf was refused, --id let through unused."""
    recording = broken(tmp_path, "mcap", "fine")
    status, out, err = run(capsys, recording, "--id", "b1")
    assert status == 2 and not out and "--id needs --urdf" in err, err


def test_frames_that_name_a_joint_twice_are_left_out_with_the_reason(tmp_path, networks, capsys):
    """The node refuses such a message (duplicate joint names); judging either copy would make the report depend
    on their order."""
    arm = LIMBS["left_arm"]
    names = list(arm.dof_names)
    twice = [*names, names[-1]]
    frames = [(names, arm.neutral)] * 10 + [(twice, np.append(arm.neutral, arm.upper[-1]))] * 3
    recording = write_recording(tmp_path / "mcap", "mcap", {"/joint_states": frames})
    status, out, err = run(capsys, recording, "--json", "--network-directory", networks)
    assert status == 0, err
    topic = json.loads(out)["topics"]["/joint_states"]
    assert topic["dropped"]["left_arm"] == f"3 frames name {names[-1]} more than once"
    assert topic["limbs"]["left_arm"]["frames"] == 10


def test_a_second_urdf_human_is_audited_by_its_own_joint_names(tmp_path, networks, models, capsys):
    isb, links = ISB_URDF, ISB_LINKS
    joint_map = urdf_joint_map(isb, links, list(LIMBS))
    limb_map = joint_map.maps["left_leg"]
    rng = np.random.default_rng(2)
    pool = rng.uniform(limb_map.lower, limb_map.upper, size=(3000, limb_map.n_joints))
    values = patterned(joint_map, models["left_leg"], pool)
    recording = write_recording(tmp_path / "isb", "mcap",
                                {"/isb/joint_states": [(joint_map.names("left_leg"), v) for v in values]})
    status, out, err = run(capsys, recording, "--urdf", isb, "--links", links, "--json", "--network-directory",
                           networks)  # fmt: skip
    assert status == 0, err
    check_limb(json.loads(out)["topics"]["/isb/joint_states"]["limbs"]["left_leg"],
               expected_stats(joint_map, models["left_leg"], values))  # fmt: skip


@pytest.mark.parametrize("storage", sorted(STORAGES))
def test_ros4hri_bodies_are_audited_with_the_map_of_their_id(tmp_path, storage, ros4hri_urdf, networks, models):
    urdf = tmp_path / "human_b1.urdf"
    urdf.write_text(ros4hri_urdf)
    body_map = urdf_joint_map(urdf, None, list(LIMBS), "b1")
    rng = np.random.default_rng(3)
    topics, expected = {}, {}
    for body_id in ("alice", "bob"):
        renamed = body_map.for_body(body_id)
        limb_map = body_map.maps["right_arm"]
        values = patterned(renamed, models["right_arm"], rng.uniform(limb_map.lower, limb_map.upper, (3000, 4)))
        names = [*renamed.names("right_arm"), f"waist_{body_id}"]
        topics[f"/humans/bodies/{body_id}/joint_states"] = [(names, [*v, 0.1]) for v in values]
        expected[body_id] = expected_stats(renamed, models["right_arm"], values)
    recording = write_recording(tmp_path / storage, storage, topics)
    command = [console_script("human-limits"), "audit", str(recording), "--urdf", str(urdf), "--id", "b1", "--json",
               "--network-directory", str(networks)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)  # the console script, end to end
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)["topics"]
    for body_id, stats in expected.items():
        topic = report[f"/humans/bodies/{body_id}/joint_states"]
        assert topic["body"] == body_id and list(topic["limbs"]) == ["right_arm"]
        check_limb(topic["limbs"]["right_arm"], stats)


def test_a_ros4hri_topic_without_the_urdf_is_refused(tmp_path, capsys):
    arm = LIMBS["left_arm"]
    recording = write_recording(tmp_path / "r", "mcap",
                                {"/humans/bodies/alice/joint_states": [(list(arm.dof_names), arm.neutral)]})
    status, out, err = run(capsys, recording)
    assert status == 2 and not out
    assert err.count("\n") == 1 and "is a ROS4HRI body's: its joints need the body's URDF (--urdf FILE" in err


def broken(tmp_path: Path, storage: str, how: str) -> Path:
    arm = LIMBS["left_arm"]
    frames = {"/joint_states": [(list(arm.dof_names), arm.neutral)] * 5}
    if how == "empty":
        return write_recording(tmp_path / how, storage, {"/joint_states": []})
    if how == "malformed":  # every message with fewer positions than names
        return write_recording(tmp_path / how, storage, {"/joint_states": [(list(arm.dof_names), arm.neutral[:2])] * 5})
    if how == "text":  # a file of another kind where the recording should be
        (tmp_path / "notes.txt").write_text("not a recording\n")
        return tmp_path / "notes.txt"
    recording = write_recording(tmp_path / how, storage, frames, others=("/chatter",))
    if how == "corrupt":
        (data,) = [p for p in recording.iterdir() if p.suffix in (".mcap", ".db3")]
        data.write_bytes(b"\x00garbage" * 64)
    return recording


@pytest.mark.parametrize("storage", sorted(STORAGES))
@pytest.mark.parametrize(
    ("how", "arguments", "message"),
    [
        ("corrupt", (), "not a readable rosbag2 recording"),
        ("empty", (), "the recording holds no sensor_msgs/msg/JointState message"),
        ("malformed", (), "none of its 5 sensor_msgs/msg/JointState messages has as many positions as names"),
        ("text", (), "notes.txt: not a readable rosbag2 recording (ReaderError: Unrecognized storage format"),
        ("fine", ("--topic", "/chatter"), "/chatter is a std_msgs/msg/String, not a sensor_msgs/msg/JointState"),
        ("fine", ("--topic", "/nowhere"), "no topic /nowhere (its topics: /chatter, /joint_states)"),
        ("missing", (), "no such recording"),
        ("fine", ("--links", "x.yaml"), "--links needs --urdf"),
    ],
)
def test_broken_input_ends_with_one_line_and_exit_2(tmp_path, capsys, storage, how, arguments, message):
    recording = tmp_path / "nothing" if how == "missing" else broken(tmp_path, storage, how)
    status, out, err = run(capsys, recording, *arguments)
    assert status == 2 and not out
    assert err.count("\n") == 1 and err.startswith("human-limits audit: ") and message in err, err


def test_a_topic_all_malformed_beside_a_good_one_is_reported(tmp_path, capsys):
    """Only when no chosen topic holds a well-formed message is the audit refused; a broken topic beside a good
    one is reported with its messages left out."""
    arm = LIMBS["left_arm"]
    names = list(arm.dof_names)
    recording = write_recording(tmp_path / "r", "mcap", {"/good": [(names, arm.neutral)] * 3,
                                                         "/broken": [(names, arm.neutral[:3])] * 4})  # fmt: skip
    status, out, err = run(capsys, recording, "--json")
    assert status == 0, err
    topics = json.loads(out)["topics"]
    assert topics["/broken"]["malformed"] == 4 and topics["/broken"]["limbs"] == {}
    assert topics["/good"]["limbs"]["left_arm"]["frames"] == 3
    status, out, err = run(capsys, recording, "--topic", "/broken")
    assert status == 2 and not out and "none of its 4 sensor_msgs/msg/JointState messages" in err


def isb_links_with(tmp_path: Path, body_axes: str) -> Path:
    links = tmp_path / "links.yaml"
    links.write_text(ISB_LINKS.read_text().replace("body_axes: {forward: x, left: -z, up: y}", body_axes))
    return links


@pytest.mark.parametrize(
    ("links", "message"),
    [
        ("folder", "links file {links} not found"),
        ("binary", "--urdf/--links: {links}: not a readable links configuration ('utf-8' codec can't decode"),
        ("/proc/self/mem", "--urdf/--links: {links}: not a readable links configuration ([Errno 5]"),  # read fails
        ("body_axes: x", "{links}: body_axes must map forward, left and up each to an axis like 'x'"),
        ("body_axes: {forward: x, left: -z, up: [0, 1]}", "{links}: body_axes: up must be 3 finite numbers"),
    ],
)  # fmt: skip
def test_unreadable_links_files_end_with_one_line_and_exit_2(tmp_path, capsys, links, message):
    """A links file that is a folder, is not text, fails to read, or whose body_axes is not a mapping of axes:
    one line, exit 2 (an AttributeError or OSError went through as a traceback)."""
    recording = broken(tmp_path, "mcap", "fine")
    if links == "folder":
        path = tmp_path / "links"
        path.mkdir()
    elif links == "binary":
        path = tmp_path / "links.yaml"
        path.write_bytes(b"\xff\xfe\x00links" * 8)
    elif links.startswith("body_axes"):
        path = isb_links_with(tmp_path, links)
    else:
        path = Path(links)
    status, out, err = run(capsys, recording, "--urdf", ISB_URDF, "--links", path)
    assert status == 2 and not out
    assert err.count("\n") == 1 and message.format(urdf=ISB_URDF, links=path) in err, err


def test_the_documented_vector_body_axes_audit_as_their_axis_names(tmp_path, networks, capsys):
    """docs/urdf.md's 3-vector form of body_axes: the same numbers as the names it spells."""
    arm = LIMBS["left_arm"]
    joint_map = urdf_joint_map(ISB_URDF, ISB_LINKS, list(LIMBS))
    values = np.random.default_rng(5).uniform(joint_map.maps["left_arm"].lower, joint_map.maps["left_arm"].upper,
                                              (20, joint_map.maps["left_arm"].n_joints))  # fmt: skip
    recording = write_recording(tmp_path / "r", "mcap",
                                {"/isb/joint_states": [(joint_map.names("left_arm"), v) for v in values]})
    vectors = isb_links_with(tmp_path, "body_axes: {forward: [1, 0, 0], left: [0, 0, -1], up: [0, 1.0, 0]}")
    reports = []
    for links in (ISB_LINKS, vectors):
        status, out, err = run(capsys, recording, "--urdf", ISB_URDF, "--links", links, "--json", "--network-directory",
                               networks)  # fmt: skip
        assert status == 0, err
        reports.append(json.loads(out)["topics"]["/isb/joint_states"]["limbs"][arm.name])
    assert reports[0] == reports[1] and reports[0]["frames"] == 20


@pytest.mark.parametrize("how", ["a file", "card a folder", "card not text"])
def test_unreadable_networks_end_with_one_line_and_exit_2(tmp_path, networks, capsys, how):
    """load_limb_model says what is wrong with these (it once let an OSError or UnicodeDecodeError through)."""
    recording = broken(tmp_path, "mcap", "fine")
    directory = tmp_path / "networks"
    if how == "a file":
        directory.write_text("not networks\n")
    else:
        shutil.copytree(networks, directory)
        card = directory / "left_arm.json"
        card.unlink()
        if how == "card a folder":
            card.mkdir()
        else:
            card.write_bytes(b"\xff\xfe\x00" * 8)
    status, out, err = run(capsys, recording, "--network-directory", directory)
    assert status == 2 and not out
    said = {"a file": "cannot be read (Not a directory)", "card a folder": "cannot be read (Is a directory)",
            "card not text": "not a valid model card"}
    assert err.count("\n") == 1 and f"{directory / 'left_arm.json'}" in err and said[how] in err, err


@pytest.mark.parametrize(
    ("plot", "message"),
    [
        ("folder", "--plot {plot}: a folder, not a file to draw into"),  # matplotlib wrote {plot}.png beside it
        ("missing/c.png", "--plot {plot}: no folder {parent}"),
        ("c.xyz", "--plot {plot}: name a file of an image format matplotlib writes (.avif, .eps"),
        ("c.pgf", "--plot {plot}: name a file of an image format"),  # LaTeX's: savefig needs a TeX installation
        ("c", "--plot {plot}: name a file of an image format"),  # matplotlib would write c.png instead
    ],
)
def test_a_plot_file_that_cannot_be_written_is_refused_before_the_audit(tmp_path, capsys, plot, message):
    recording = broken(tmp_path, "mcap", "fine")
    output = tmp_path / plot
    if plot == "folder":
        output.mkdir()
    status, out, err = run(capsys, recording, "--plot", output)
    assert status == 2 and not out  # refused before the audit's work, not after it
    assert err.count("\n") == 1 and message.format(plot=output, parent=output.parent) in err, err
    assert not (tmp_path / "folder.png").exists() and not (tmp_path / "c.png").exists()


def test_a_plot_that_fails_to_be_written_ends_with_one_line_and_exit_2(tmp_path, networks, capsys):
    """A name that passes the checks but cannot be opened (a link into a folder that is not there): the report
    is printed, then one line and exit 2 instead of the traceback of savefig's FileNotFoundError."""
    recording = broken(tmp_path, "mcap", "fine")
    output = tmp_path / "c.png"
    output.symlink_to(tmp_path / "nowhere" / "c.png")
    status, out, err = run(capsys, recording, "--plot", output, "--network-directory", networks)
    assert status == 2 and "left_arm" in out
    assert err.count("\n") == 1 and err.startswith(f"human-limits audit: --plot {output}: not written ("), err


def test_a_reader_that_leaves_ends_the_audit_quietly(tmp_path, networks):
    """``human-limits audit REC | head``: a reader gone before the report is printed is no traceback."""
    recording = broken(tmp_path, "mcap", "fine")
    pipeline = (f"{console_script('human-limits')} audit {recording} --network-directory {networks} | true; "
                f"exit ${{PIPESTATUS[0]}}")  # fmt: skip
    done = subprocess.run(["bash", "-c", pipeline], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stderr == "", done.stderr


def test_longest_stretch_runs_to_the_next_valid_frame():
    times = np.arange(8) * 10**9  # ns, a frame a second
    assert longest_stretch(times, np.array([0, 1, 1, 0, 1, 0, 0, 0], bool)) == 2.0
    assert longest_stretch(times, np.array([0, 0, 0, 0, 0, 1, 1, 1], bool)) == 2.0  # to its last frame at the end
    assert longest_stretch(times, np.zeros(8, bool)) == 0.0
    assert longest_stretch(times, np.ones(8, bool)) == 7.0
