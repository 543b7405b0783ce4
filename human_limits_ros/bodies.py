"""ROS4HRI's tracked bodies judged live: /humans/bodies/<id>/joint_states in, .../joint_limits out.

Every ``bodies.discovery_period`` the node looks in the ROS graph for topics /humans/bodies/<id>/joint_states
of type sensor_msgs/msg/JointState that have a publisher (there is no hri_msgs among the wheels: bodies are
found by name and type). A new body gets a subscription (reliable unless a publisher is best effort) and its
publishers; a body whose topic has no publisher left is dropped, its subscription and publishers destroyed.
A body's joints are the URDF's renamed for its id (``UrdfJointMap.for_body``); every message is judged by
the library (``JointMap.judge``) and answered with a ``BodyLimits`` of the same header. With
``bodies.project`` the state projected to each limb's safety margin (``joint_map.project_joints``) follows
on joint_states_valid, unless a limb's projection falls short. A malformed message is dropped with a
throttled warning. Each body's messages are handled in order, bodies side by side. docs/urdf.md.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass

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
from .urdf_joints import BODY_TOPIC, body_topic

JOINT_STATE = "sensor_msgs/msg/JointState"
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
        with body.lock:
            if not body.active:
                return
            joint_map, with_gradient = body.joint_map, self._node.settings.bodies.with_gradient
            try:
                values = joint_map.split(message.name, message.position)
                checks = [limb_check(joint_map.judge(self._models[limb], v[None], with_gradient),
                                     joint_map.names(limb), v) for limb, v in values.items()]  # fmt: skip
            except ValueError as error:
                body.dropped += 1
                self._node.get_logger().warning(
                    f"{body_topic(body_id)}: message dropped ({body.dropped} so far): {error}",
                    throttle_duration_sec=WARNING_PERIOD,
                )  # fmt: skip
                return
            body.limits.publish(BodyLimits(header=message.header, body_id=body_id, limbs=checks,
                                           valid=all(c.valid for c in checks), safe=all(c.safe for c in checks)))
            if body.valid_states is not None:
                self._publish_projection(body_id, body, message, values)

    def _publish_projection(self, body_id: str, body: _Body, message: JointState, values: Mapping) -> None:
        joint_map = body.joint_map
        projections = {limb: project_joints(self._models[limb], joint_map, v, self._models[limb].default_margin)
                       for limb, v in values.items()}  # fmt: skip
        short = [limb for limb, projection in projections.items() if not projection.success[0]]
        if short:
            self._node.get_logger().warning(
                f"{body_topic(body_id, 'joint_states_valid')}: not published: no pose at the safety margin found "
                f"near the given one for {', '.join(short)}", throttle_duration_sec=WARNING_PERIOD,
            )  # fmt: skip
            return
        projected = {limb: projection.values[0] for limb, projection in projections.items()}
        body.valid_states.publish(JointState(
            header=message.header, name=list(message.name), velocity=message.velocity, effort=message.effort,
            position=float_array(joint_map.replace(message.name, message.position, projected)),
        ))  # fmt: skip

    def stop(self) -> None:
        self._node.destroy_timer(self._timer)
