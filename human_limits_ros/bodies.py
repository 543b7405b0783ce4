"""ROS4HRI's tracked bodies judged live: /humans/bodies/<id>/joint_states in, .../joint_limits out.

Every ``bodies.discovery_period`` the node looks in the ROS graph for topics /humans/bodies/<id>/joint_states
of type sensor_msgs/msg/JointState that have a publisher (there is no hri_msgs among the wheels: bodies are
found by name and type). A new body gets a subscription (reliable unless a publisher is best effort) and its
publishers; a body whose topic has no publisher left is dropped, its subscription and publishers destroyed.
A body's joints are the URDF's renamed for its id (``UrdfJointMap.for_body``). A worker thread judges the
messages that have come since its last batch, of all bodies at once, one library call per limb
(``JointMap.judge``: bodies share the URDF's geometry), and answers each with a ``BodyLimits`` of its
header, in arrival order. With ``bodies.project`` the state projected to each limb's safety margin
(``joint_map.project_joints``) follows on joint_states_valid, unless a limb's projection falls short. A
malformed message is dropped with a throttled warning. docs/urdf.md.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from sensor_msgs.msg import JointState

from human_limits_ros.msg import BodyLimits

from .joint_map import JointMap, project_joints
from .messages import float_array, limb_check
from .model import LimbModel
from .parameters import BodySettings
from .urdf_joints import BODY_TOPIC, JOINT_STATE, body_topic

DEPTH = 10
WARNING_PERIOD = 5.0  # s between warnings about dropped messages


@dataclass
class _Body:
    joint_map: JointMap  # the URDF's joints renamed for this body
    subscription: Subscription | None
    limits: Publisher
    valid_states: Publisher | None
    lock: threading.Lock  # a message's handling against the body being dropped
    dropped: int = 0  # messages dropped as malformed
    active: bool = True


class Bodies:
    """The tracked bodies of the ROS graph, each judged as its messages come (see the module's docstring)."""

    def __init__(self, node: Node, settings: BodySettings, models: Mapping[str, LimbModel]) -> None:
        self._node = node
        self._models = models
        self._project = settings.project
        self.bodies: dict[str, _Body] = {}
        self._joint_map = node.settings.joint_map  # the URDF's, for judging: every body has its geometry
        self._queue: list[tuple[str, _Body, JointState]] = []  # messages not judged yet, in arrival order
        self._ready = threading.Condition()
        self._stopped = False
        self._worker = threading.Thread(target=self._work, name="human_limits_bodies", daemon=True)
        self._worker.start()
        self._timer = node.create_timer(settings.discovery_period, self.discover,
                                        callback_group=MutuallyExclusiveCallbackGroup())  # fmt: skip

    def discover(self) -> None:
        """Add the bodies that appeared in the graph, drop those whose topic lost its publishers."""
        found = {}
        for topic, types in self._node.get_topic_names_and_types():
            match = BODY_TOPIC.match(topic)
            if match and JOINT_STATE in types:
                publishers = [info for info in self._node.get_publishers_info_by_topic(topic)
                              if info.topic_type == JOINT_STATE]  # fmt: skip
                if publishers:
                    best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in publishers)
                    found[match[1]] = ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE
        for body_id in sorted(set(self.bodies) - set(found)):
            self._drop(body_id)
        for body_id in sorted(set(found) - set(self.bodies)):
            self._add(body_id, found[body_id])

    def _add(self, body_id: str, reliability: ReliabilityPolicy) -> None:
        node = self._node
        joint_map = node.settings.joint_map.for_body(body_id)
        body = _Body(
            joint_map=joint_map, subscription=None,
            limits=node.create_publisher(BodyLimits, body_topic(body_id, "joint_limits"), DEPTH),
            valid_states=(node.create_publisher(JointState, body_topic(body_id, "joint_states_valid"), DEPTH)
                          if self._project else None),
            lock=threading.Lock(),
        )  # fmt: skip
        body.subscription = node.create_subscription(
            JointState, body_topic(body_id), lambda message: self._on_message(body_id, body, message),
            QoSProfile(depth=DEPTH, reliability=reliability), callback_group=MutuallyExclusiveCallbackGroup(),
        )  # fmt: skip
        self.bodies[body_id] = body
        node.get_logger().info(f"body {body_id}: tracking {body_topic(body_id)} "
                               f"(joints {', '.join(joint_map.names(joint_map.limbs[0]))}, ...)")  # fmt: skip

    def _drop(self, body_id: str) -> None:
        body = self.bodies.pop(body_id)
        with body.lock:
            body.active = False
            self._node.destroy_subscription(body.subscription)
            self._node.destroy_publisher(body.limits)
            if body.valid_states is not None:
                self._node.destroy_publisher(body.valid_states)
        self._node.get_logger().info(f"body {body_id}: dropped ({body_topic(body_id)} has no publisher left)")

    def _on_message(self, body_id: str, body: _Body, message: JointState) -> None:
        with self._ready:
            self._queue.append((body_id, body, message))
            self._ready.notify()

    def _work(self) -> None:
        """Judge whatever messages have come since the last batch, all bodies at once (the worker's thread)."""
        while True:
            with self._ready:
                self._ready.wait_for(lambda: self._queue or self._stopped)
                if self._stopped:
                    return
                batch, self._queue = self._queue, []
            try:
                self._judge(batch)
            except Exception:  # the worker must outlive a bad batch (a shutdown race, a bug): logged
                if not self._node.context.ok():
                    return
                self._node.get_logger().error("judging tracked bodies failed", exc_info=True,
                                              throttle_duration_sec=WARNING_PERIOD)  # fmt: skip

    def _judge(self, batch: list[tuple[str, _Body, JointState]]) -> None:
        """Split every message by its body's names (a malformed one is dropped with a warning), judge each limb's
        poses of all of them in one call, answer each message."""
        settings = self._node.settings.bodies
        items, values = [], []
        for body_id, body, message in batch:
            try:
                values.append(body.joint_map.split(message.name, message.position))
                items.append((body_id, body, message))
            except ValueError as error:
                body.dropped += 1
                self._node.get_logger().warning(
                    f"{body_topic(body_id)}: message dropped ({body.dropped} so far): {error}",
                    throttle_duration_sec=WARNING_PERIOD,
                )  # fmt: skip
        rows = {limb: [i for i, found in enumerate(values) if limb in found] for limb in self._joint_map.limbs}
        judged = {limb: self._joint_map.judge(self._models[limb], np.stack([values[i][limb] for i in indices]),
                                              settings.with_gradient)
                  for limb, indices in rows.items() if indices}  # fmt: skip
        row_of = {limb: {item: row for row, item in enumerate(indices)} for limb, indices in rows.items()}
        projected = self._projections(values, rows) if self._project else None
        for i, (body_id, body, message) in enumerate(items):
            checks = [limb_check(judged[limb], body.joint_map.names(limb), v, row_of[limb][i])
                      for limb, v in values[i].items()]  # fmt: skip
            answer = BodyLimits(header=message.header, body_id=body_id, limbs=checks,
                                valid=all(c.valid for c in checks), safe=all(c.safe for c in checks))  # fmt: skip
            with body.lock:
                if not body.active:
                    continue
                body.limits.publish(answer)
                if projected is not None:
                    self._publish_projection(body_id, body, message, projected[i])

    def _projections(self, values: list[dict], rows: dict[str, list[int]]) -> list[dict | str]:
        """Per message, its limbs' projected joint values, or the names of the limbs whose projection fell short."""
        out: list[dict] = [{} for _ in values]
        short: list[list[str]] = [[] for _ in values]
        for limb, indices in rows.items():
            if not indices:
                continue
            model = self._models[limb]
            projection = project_joints(model, self._joint_map, np.stack([values[i][limb] for i in indices]),
                                        model.default_margin)  # fmt: skip
            for row, i in enumerate(indices):
                out[i][limb] = projection.values[row]
                if not projection.success[row]:
                    short[i].append(limb)
        return [", ".join(limbs) if limbs else projected for projected, limbs in zip(out, short, strict=True)]

    def _publish_projection(self, body_id: str, body: _Body, message: JointState, projected: dict | str) -> None:
        if isinstance(projected, str):
            self._node.get_logger().warning(
                f"{body_topic(body_id, 'joint_states_valid')}: not published: no pose at the safety margin found "
                f"near the given one for {projected}", throttle_duration_sec=WARNING_PERIOD,
            )  # fmt: skip
            return
        body.valid_states.publish(JointState(
            header=message.header, name=list(message.name), velocity=message.velocity, effort=message.effort,
            position=float_array(body.joint_map.replace(message.name, message.position, projected)),
        ))  # fmt: skip

    def stop(self) -> None:
        self._node.destroy_timer(self._timer)
        with self._ready:
            self._stopped = True
            self._ready.notify()
        self._worker.join(timeout=2.0)
