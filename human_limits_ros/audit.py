"""``human-limits audit RECORDING``: the learned limits' verdict on a rosbag2 recording, offline (docs/urdf.md).

Reads a recording (MCAP or sqlite3) with ``rosbags``, and for every sensor_msgs/msg/JointState topic, or
those named, reports per body and limb: frames, share invalid, share unsafe, share outside the training box
(invalid whatever C says), the worst violation (the most negative C, degrees) and the longest invalid
stretch (seconds of the recording's time, from a stretch's first invalid frame to the next valid one).
ROS4HRI body topics (/humans/bodies/<id>/joint_states) are read with the URDF's map renamed for <id>, other
topics with the URDF's own names (--urdf) or the limbs' own names.
Vectorised: one deserialisation per message, then per topic and limb one map and one network evaluation of
all its frames. No node, no ROS graph. A recording that cannot be read, holds no JointState, or none with as
many positions as names, a named topic that is missing or of another type, a URDF, links file or network
directory that cannot be read and a --plot file that cannot be written end the audit with one line and exit
status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from tqdm import tqdm

from .joint_map import JointMap, repeated_names
from .limbs import LIMBS
from .model import LimbModel, ModelError, load_limb_model
from .urdf import one_line
from .urdf_joints import BODY_TOPIC, JOINT_STATE, UrdfJointMap, urdf_joint_map

EXIT_AUDIT_FAILED = 2
PROGRESS_FROM = 20_000  # messages: a progress bar (on a terminal) for recordings at least this long


class AuditError(RuntimeError):
    """The audit cannot go on: one line for people."""


@dataclass
class LimbStats:
    frames: int
    invalid_share: float
    unsafe_share: float
    outside_box_share: float  # frames outside the training box: invalid, whatever C there says
    worst_violation_deg: float | None  # the most negative C in degrees; None if no frame has C < 0
    min_c_deg: float
    longest_invalid_s: float
    safety_margin_deg: float


@dataclass
class TopicReport:
    topic: str
    body: str | None  # the ROS4HRI body id, if the topic is a body's
    messages: int
    malformed: int  # messages with fewer or more positions than names, left out
    dropped: dict[str, str] = field(default_factory=dict)  # limb -> why some of its frames were not judged
    limbs: dict[str, LimbStats] = field(default_factory=dict)
    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)  # limb -> (t s, C)


@dataclass
class Frames:
    """A topic's messages: log times (ns) and, per distinct list of joint names, the rows' indices and values."""

    times: np.ndarray
    groups: dict[tuple[str, ...], tuple[list[int], list[np.ndarray]]]
    malformed: int  # messages left out: fewer or more positions than names


def recording_folder(path: Path) -> Path:
    """The recording's folder: the path itself, or the folder of a .mcap/.db3 file given instead."""
    if path.is_file() and (path.parent / "metadata.yaml").is_file():
        return path.parent
    if not path.exists():
        raise AuditError(f"{path}: no such recording")
    return path


def read_joint_states(path: Path, topics: Sequence[str]) -> tuple[dict[str, Frames], str]:
    """Every JointState topic's frames (or the named topics'), and the storage's name."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    try:
        with Reader(recording_folder(path)) as reader:
            kinds = {connection.topic: connection.msgtype for connection in reader.connections}
            if topics:
                for topic in topics:
                    if topic not in kinds:
                        raise AuditError(f"{path}: no topic {topic} (its topics: {', '.join(sorted(kinds)) or 'none'})")
                    if kinds[topic] != JOINT_STATE:
                        raise AuditError(f"{path}: {topic} is a {kinds[topic]}, not a {JOINT_STATE}")
            chosen = list(topics) or sorted(topic for topic, kind in kinds.items() if kind == JOINT_STATE)
            if not chosen:
                raise AuditError(f"{path}: no {JOINT_STATE} topic in the recording")
            connections = [c for c in reader.connections if c.topic in chosen]
            count = sum(c.msgcount for c in connections)
            if count == 0:
                raise AuditError(f"{path}: the recording holds no {JOINT_STATE} message")
            times: dict[str, list[int]] = {topic: [] for topic in chosen}
            groups: dict[str, dict] = {topic: {} for topic in chosen}
            malformed = dict.fromkeys(chosen, 0)
            bar = tqdm(total=count, unit="msg", file=sys.stderr, disable=None if count >= PROGRESS_FROM else True,
                       desc="reading")  # fmt: skip
            with bar:
                for connection, stamp, raw in reader.messages(connections=connections):
                    message = typestore.deserialize_cdr(raw, connection.msgtype)
                    bar.update()
                    if len(message.position) != len(message.name):
                        malformed[connection.topic] += 1
                        continue
                    index = len(times[connection.topic])
                    times[connection.topic].append(stamp)
                    rows = groups[connection.topic].setdefault(tuple(message.name), ([], []))
                    rows[0].append(index)
                    rows[1].append(np.asarray(message.position, dtype=float))
            if not any(times.values()):
                raise AuditError(f"{path}: none of its {count} {JOINT_STATE} messages has as many positions as "
                                 f"names")  # fmt: skip
    except AuditError:
        raise
    except Exception as error:  # rosbags raises many kinds on a broken file (ReaderError, sqlite, mcap, KeyError)
        raise AuditError(f"{path}: not a readable rosbag2 recording ({type(error).__name__}: "
                         f"{one_line(error)})") from None  # fmt: skip
    frames = {topic: Frames(np.asarray(times[topic], dtype=np.int64), groups[topic], malformed[topic])
              for topic in chosen}  # fmt: skip
    return frames, storage_of(recording_folder(path))


def storage_of(folder: Path) -> str:
    """The storage plugin's name in the recording's metadata.yaml (rosbag2's format): mcap or sqlite3."""
    try:
        metadata = yaml.safe_load((folder / "metadata.yaml").read_text())
        return str(metadata["rosbag2_bagfile_information"]["storage_identifier"])
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return ""


def limb_frames(joint_map: JointMap, limb: str, frames: Frames) -> tuple[np.ndarray, np.ndarray, str]:
    """The limb's frames: their indices into the topic's messages, their joint values (F, n_joints), and why
    others were left out ("" if none was)."""
    names = joint_map.names(limb)
    indices, values, reasons = [], [], []
    for group_names, (rows, positions) in frames.groups.items():
        column = {name: i for i, name in enumerate(group_names)}
        present = [name in column for name in names]
        if not any(present):
            continue
        repeated = [name for name in repeated_names(group_names) if name in names]
        if repeated:  # the node refuses such a message too (JointMap.split)
            reasons.append(f"{len(rows)} frames name {', '.join(repeated)} more than once")
            continue
        if not all(present):
            missing = [name for name, here in zip(names, present, strict=True) if not here]
            reasons.append(f"{len(rows)} frames lack {', '.join(missing)}")
            continue
        picked = np.stack(positions)[:, [column[name] for name in names]]
        finite = np.all(np.isfinite(picked), axis=1)
        if not finite.all():
            reasons.append(f"{int((~finite).sum())} frames hold NaN or inf")
        indices.append(np.asarray(rows)[finite])
        values.append(picked[finite])
    if not indices:
        return np.zeros(0, dtype=int), np.zeros((0, len(names))), "; ".join(reasons)
    order = np.argsort(np.concatenate(indices), kind="stable")
    return np.concatenate(indices)[order], np.concatenate(values)[order], "; ".join(reasons)


def longest_stretch(times: np.ndarray, invalid: np.ndarray) -> float:
    """Seconds of the longest run of invalid frames: from its first frame to the next valid one (or to its own
    last frame, where the recording ends in it). ``times`` in ns, ascending."""
    if not invalid.any():
        return 0.0
    edges = np.diff(np.concatenate([[0], invalid.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # stop: the first valid frame after
    ends = np.where(stops < len(times), times[np.minimum(stops, len(times) - 1)], times[stops - 1])
    return float(np.max(ends - times[starts])) * 1e-9


def audit_topic(topic: str, frames: Frames, joint_map: JointMap, models: Mapping[str, LimbModel],
                start: int) -> TopicReport:  # fmt: skip
    """One topic's report; ``start``: the recording's first log time (ns), the plot's zero."""
    match = BODY_TOPIC.match(topic)
    report = TopicReport(topic=topic, body=match[1] if match else None, messages=len(frames.times) + frames.malformed,
                         malformed=frames.malformed)  # fmt: skip
    for limb in joint_map.limbs:
        indices, values, dropped = limb_frames(joint_map, limb, frames)
        if dropped:
            report.dropped[limb] = dropped
        if not len(indices):
            continue
        model = models[limb]
        judged = joint_map.judge(model, values)
        invalid, unsafe = ~judged.valid, ~judged.safe
        times = frames.times[indices]
        worst = float(judged.value.min())
        report.limbs[limb] = LimbStats(
            frames=len(indices), invalid_share=float(invalid.mean()), unsafe_share=float(unsafe.mean()),
            outside_box_share=float((~judged.in_box).mean()),
            worst_violation_deg=math.degrees(worst) if worst < 0 else None, min_c_deg=math.degrees(worst),
            longest_invalid_s=longest_stretch(times, invalid), safety_margin_deg=math.degrees(judged.margin),
        )  # fmt: skip
        report.series[limb] = ((times - start) * 1e-9, judged.value)
    return report


def topic_map(topic: str, urdf_map: UrdfJointMap | None) -> JointMap:
    """How a topic's joints are read: a ROS4HRI body's with the URDF renamed for it, others by the URDF's own
    names or, without a URDF, the limbs' own names."""
    match = BODY_TOPIC.match(topic)
    if urdf_map is None:
        if match:
            raise AuditError(f"{topic} is a ROS4HRI body's: its joints need the body's URDF (--urdf FILE, expanded "
                             f"with xacro, and --id ID, the id it was expanded with)")  # fmt: skip
        return JointMap.build(list(LIMBS))
    if match:
        try:
            return urdf_map.for_body(match[1])
        except ValueError as error:
            raise AuditError(f"{topic}: {error} (--id)") from None
    return urdf_map


def audit(path: Path, topics: Sequence[str] = (), urdf: str | None = None, links: str | None = None,
          body_id: str = "", network_directory: str | None = None) -> tuple[list[TopicReport], str]:  # fmt: skip
    """The reports of a recording's JointState topics, and its storage's name; AuditError of one line."""
    urdf_map = None
    if urdf:
        try:
            urdf_map = urdf_joint_map(urdf, links, list(LIMBS), body_id)
        except (OSError, UnicodeDecodeError) as error:  # a file there but unreadable (permission, I/O, not text)
            files = f"--urdf {urdf} --links {links}" if links else f"--urdf {urdf} (ROS4HRI's links)"
            raise AuditError(f"{files}: not readable ({type(error).__name__}: {one_line(error)})") from None
        except ValueError as error:
            raise AuditError(f"--urdf/--links: {one_line(error)}") from None
    elif links:
        raise AuditError("--links needs --urdf (the URDF whose links it names)")
    elif body_id:
        raise AuditError("--id needs --urdf (the id the URDF was expanded with)")
    frames, storage = read_joint_states(path, topics)
    maps = {topic: topic_map(topic, urdf_map) for topic in frames}
    try:
        models = {limb: load_limb_model(limb, network_directory) for limb in LIMBS}
    except ModelError as error:
        raise AuditError(str(error)) from None
    start = min(int(f.times[0]) for f in frames.values() if len(f.times))
    return [audit_topic(topic, frames[topic], maps[topic], models, start) for topic in frames], storage


# ---------------------------------------------------------------------------------------------------------
# Output.


def as_json(path: Path, storage: str, reports: Sequence[TopicReport]) -> str:
    topics = {report.topic: {"body": report.body, "messages": report.messages, "malformed": report.malformed,
                             "dropped": report.dropped,
                             "limbs": {limb: asdict(stats) for limb, stats in report.limbs.items()}}
              for report in reports}  # fmt: skip
    return json.dumps({"recording": str(path), "storage": storage, "topics": topics}, indent=2)


def as_text(path: Path, storage: str, reports: Sequence[TopicReport]) -> str:
    lines = [f"{path} ({storage or 'rosbag2'}): {len(reports)} JointState topic(s)"]
    for report in reports:
        body = f", body {report.body}" if report.body else ""
        lines.append(f"{report.topic} ({report.messages} messages{body})")
        if not report.limbs:
            lines.append("  no frame holds the joints of a limb")
        else:
            lines.append(f"  {'limb':<10} {'frames':>8} {'invalid':>8} {'unsafe':>8} {'out of box':>10} "
                         f"{'worst C < 0':>12} {'longest invalid':>16}")  # fmt: skip
        for limb, stats in report.limbs.items():
            worst = "none" if stats.worst_violation_deg is None else f"{stats.worst_violation_deg:+.2f}°"
            lines.append(f"  {limb:<10} {stats.frames:>8} {stats.invalid_share:>8.1%} {stats.unsafe_share:>8.1%} "
                         f"{stats.outside_box_share:>10.1%} {worst:>12} "
                         f"{stats.longest_invalid_s:>14.3f} s")  # fmt: skip
        lines += [f"  {limb}: not judged: {why}" for limb, why in report.dropped.items()]
        if report.malformed:
            lines.append(f"  {report.malformed} messages left out: their positions do not match their names")
    return "\n".join(lines)


def check_plot_file(output: Path) -> None:
    """AuditError unless --plot names a file matplotlib can write, in a folder that exists: said before the
    audit's work rather than after it (matplotlib would write a folder's name + .png beside it)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    # pgf is LaTeX's: matplotlib needs a TeX installation to write it
    formats = sorted(set(FigureCanvasAgg.get_supported_filetypes()) - {"pgf"})
    if output.is_dir():
        raise AuditError(f"--plot {output}: a folder, not a file to draw into")
    if not output.parent.is_dir():
        raise AuditError(f"--plot {output}: no folder {output.parent}")
    if output.suffix[1:].lower() not in formats:
        raise AuditError(f"--plot {output}: name a file of an image format matplotlib writes "
                         f"({', '.join('.' + kind for kind in formats)})")  # fmt: skip


def plot(reports: Sequence[TopicReport], output: Path) -> None:
    """C (degrees) over the recording's time, one panel per limb, one line per topic."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    limbs = [limb for limb in LIMBS if any(limb in report.series for report in reports)]
    figure, axes = plt.subplots(max(1, len(limbs)), 1, figsize=(10, 2.4 * max(1, len(limbs))), sharex=True,
                                squeeze=False)  # fmt: skip
    for axis, limb in zip(axes[:, 0], limbs, strict=False):
        margin = 0.0
        for report in reports:
            if limb in report.series:
                seconds, value = report.series[limb]
                axis.plot(seconds, np.degrees(value), linewidth=0.8, label=report.body or report.topic)
                margin = report.limbs[limb].safety_margin_deg
        axis.axhline(0.0, color="red", linewidth=0.8)
        if margin:
            axis.axhline(margin, color="orange", linewidth=0.8, linestyle="--")
        axis.set_ylabel(f"{limb}\nC (°)")
        axis.legend(loc="upper right", fontsize="small")
    axes[-1, 0].set_xlabel("recording time (s)")
    figure.suptitle("C over time: below the red line invalid, below the dashed one unsafe")
    figure.tight_layout()
    figure.savefig(output, dpi=100)
    plt.close(figure)


def run_audit(args: argparse.Namespace) -> int:
    try:
        if args.plot:
            check_plot_file(args.plot)
        reports, storage = audit(args.recording, args.topic, args.urdf, args.links, args.id, args.network_directory)
    except AuditError as error:
        print(f"human-limits audit: {error}", file=sys.stderr)
        return EXIT_AUDIT_FAILED
    print(as_json(args.recording, storage, reports) if args.json else as_text(args.recording, storage, reports))
    sys.stdout.flush()  # here, where the CLI stops quietly if the reader left (a pipe), not at exit
    if args.plot:
        try:
            plot(reports, args.plot)
        except (OSError, RuntimeError) as error:  # checked before, but a file can still fail to be written
            print(f"human-limits audit: --plot {args.plot}: not written ({one_line(error)})", file=sys.stderr)
            return EXIT_AUDIT_FAILED
    return 0
