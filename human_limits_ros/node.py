"""The ``human_limits`` node: the library's learned joint limits as ROS 2 services, and a real-time simulator.

A thin adapter: messages are converted (``joint_map``, ``messages``) and handed to the library;
nothing here computes limits. Parameters (``parameters``) are validated into an immutable snapshot at
start and on every change; a callback reads the snapshot current when it starts, so a change never
tears a request. Services ``~/check_pose``, ``~/check_batch``, ``~/project_pose``, ``~/solve_ik`` run
any number at once (a reentrant group on a multi-threaded executor); bad input is answered with
success=false and a message naming the problem. With ``simulate.enabled`` the simulation
(``simulation``) publishes joint_states. Every message uses the names of the joint mapping
(``joints.<limb>``), so a robot with remapped names only ever sees its own URDF names.

Run: ``human_limits_node --ros-args --params-file config/human_limits.yaml``.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from human_limits_ros.msg import LimbCheck
from human_limits_ros.srv import CheckBatch, CheckPose, ProjectPose, SolveIK

from .ik import solve_ik
from .limbs import get_limb
from .messages import describe_checks, float_array, limb_check, radians_and_degrees
from .model import LimbModel, ModelError, load_limb_model, valid
from .parameters import PARAMETERS, PARAMETERS_BY_NAME, Settings
from .projection import check_margin, project_to_valid
from .simulation import Simulation

NODE_NAME = "human_limits"
EXECUTOR_THREADS = 4


def answers_bad_input(handler: Callable) -> Callable:
    """Service callback wrapper: a ValueError becomes success=false with its message; the node keeps serving.

    Any other exception is a bug: logged with its traceback and answered as an internal error, so
    that a request never takes the executor down.
    """

    @functools.wraps(handler)
    def callback(self: HumanLimitsNode, request, response):
        try:
            handler(self, self.settings, request, response)
        except ValueError as error:
            response.success, response.message = False, str(error)
        except Exception as error:  # see the docstring
            self.get_logger().error(f"{handler.__name__} failed on a request", exc_info=True)
            response.success, response.message = False, f"internal error: {type(error).__name__}: {error}"
        return response

    return callback


def requested_margin(margin: Sequence[float], model: LimbModel) -> float:
    """A request's optional margin (radians; empty = the limb's safety margin), checked: ValueError if it is not
    finite or means nothing (projection.MARGIN_RANGE)."""
    return check_margin(margin[0] if len(margin) else model.default_margin)


class StartupError(RuntimeError):
    """The node cannot start: a bad parameter or network. Printed as one line."""


class HumanLimitsNode(Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        try:
            values = {spec.name: self.declare_parameter(spec.name, spec.default, spec.declared()).value
                      for spec in PARAMETERS}  # fmt: skip
            self.settings = Settings.from_parameters(values)
        except (ParameterException, ValueError) as error:
            raise StartupError(str(error)) from None
        try:
            self.models = {limb: load_limb_model(limb, self.settings.network_directory)
                           for limb in self.settings.joint_map.limbs}  # fmt: skip
        except ModelError as error:
            raise StartupError(str(error)) from None
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        services = ReentrantCallbackGroup()  # pure functions of the request: any number may run at once
        self.create_service(CheckPose, "~/check_pose", self._check_pose, callback_group=services)
        self.create_service(CheckBatch, "~/check_batch", self._check_batch, callback_group=services)
        self.create_service(ProjectPose, "~/project_pose", self._project_pose, callback_group=services)
        self.create_service(SolveIK, "~/solve_ik", self._solve_ik, callback_group=services)
        try:
            simulation = self.settings.simulation
            self.simulation = Simulation(self, simulation, self.models) if simulation else None
        except (ValueError, RuntimeError) as error:  # the simulator refuses a network (e.g. no valid pose)
            raise StartupError(f"simulator: {error}") from None
        served = ", ".join(self.settings.joint_map.limbs)
        simulated = ", ".join(self.settings.simulation.limbs) if self.settings.simulation else "nothing"
        self.get_logger().info(f"serving {served}; simulating {simulated}")

    # -- parameters -----------------------------------------------------------------------------------
    def describe_parameter(self, name: str) -> ParameterDescriptor:
        """The declared descriptor with the parameter's range (DescribeParameters answers with it). The range is
        not declared: rclpy would check it before the node's own check and refuse in words of its own."""
        descriptor = super().describe_parameter(name)
        spec = PARAMETERS_BY_NAME.get(name)
        return spec.described(descriptor) if spec is not None else descriptor

    def _parameter_values(self, changes: Sequence[Parameter] = ()) -> dict[str, Any]:
        values = {name: self.get_parameter(name).value for name in PARAMETERS_BY_NAME}
        values.update({change.name: change.value for change in changes if change.name in PARAMETERS_BY_NAME})
        return values

    def _validate_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        try:
            Settings.from_parameters(self._parameter_values(changes))
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, _changes: list[Parameter]) -> None:
        self.settings = Settings.from_parameters(self._parameter_values())
        if self.simulation:
            self.simulation.configure(self.settings.simulation)

    # -- services -------------------------------------------------------------------------------------
    def _model(self, settings: Settings, limb: str) -> LimbModel:
        get_limb(limb)  # an unknown name gets the limb table's message
        if limb not in self.models:
            raise ValueError(f"limb {limb!r} is not served by this node; served: {', '.join(settings.joint_map.limbs)}")
        return self.models[limb]

    def _limb_checks(self, settings: Settings, poses: Mapping[str, np.ndarray], with_gradient: bool) -> list[LimbCheck]:
        return [limb_check(self.models[limb], settings.joint_map.names(limb), q, with_gradient)
                for limb, q in poses.items()]  # fmt: skip

    @answers_bad_input
    def _check_pose(self, settings: Settings, request: CheckPose.Request, response: CheckPose.Response) -> None:
        poses = settings.joint_map.split(request.state.name, request.state.position)
        response.limbs = self._limb_checks(settings, poses, request.with_gradient)
        response.valid = all(check.valid for check in response.limbs)
        response.safe = all(check.safe for check in response.limbs)
        response.success, response.message = True, describe_checks(response.limbs)

    @answers_bad_input
    def _check_batch(self, settings: Settings, request: CheckBatch.Request, response: CheckBatch.Response) -> None:
        model = self._model(settings, request.limb)
        n_dof = model.spec.n_dof
        positions = np.asarray(request.positions, dtype=float)  # array.array: one copy through the buffer protocol
        if positions.size == 0 or positions.size % n_dof:
            raise ValueError(f"{model.name}: positions must hold N x {n_dof} values (N >= 1, row-major), "
                             f"got {positions.size}")  # fmt: skip
        count = positions.size // n_dof
        if count > settings.max_batch_size:
            raise ValueError(f"batch of {count} poses exceeds max_batch_size = {settings.max_batch_size}")
        poses = positions.reshape(count, n_dof)
        values, gradients = model.evaluate(poses, gradient=request.with_gradient)
        in_box = model.spec.in_box(poses)
        valid_poses = valid(in_box, values)
        response.joint_names = list(settings.joint_map.names(model.name))
        response.values = float_array(values)
        response.in_box = in_box.tolist()
        response.valid = valid_poses.tolist()
        response.safety_margin = model.default_margin
        response.safe = (in_box & (values >= model.default_margin)).tolist()
        if request.with_gradient:
            response.gradients = float_array(gradients)
        response.success = True
        response.message = f"{count} poses: {int(valid_poses.sum())} valid, {int((~in_box).sum())} outside the box"

    @answers_bad_input
    def _project_pose(self, settings: Settings, request: ProjectPose.Request, response: ProjectPose.Response) -> None:
        state = request.state
        poses = settings.joint_map.split(state.name, state.position)
        margins = {limb: requested_margin(request.margin, self.models[limb]) for limb in poses}
        projections = {limb: project_to_valid(self.models[limb], q[None], margins[limb]) for limb, q in poses.items()}
        projected = {limb: projection.positions[0] for limb, projection in projections.items()}
        response.projected = JointState(
            header=state.header, name=list(state.name), velocity=state.velocity, effort=state.effort,
            position=float_array(settings.joint_map.replace(state.name, state.position, projected)),
        )  # fmt: skip
        response.limbs = self._limb_checks(settings, projected, with_gradient=False)
        response.distance = float(np.sqrt(sum(projection.distance[0] ** 2 for projection in projections.values())))
        failed = [limb for limb, projection in projections.items() if not projection.success[0]]
        response.success = not failed
        response.message = (
            "no pose at the margin found near the given one for "
            + ", ".join(f"{limb} (C >= {radians_and_degrees(margins[limb])})" for limb in failed) + "; "
            if failed else f"moved {response.distance:.4f} rad ({np.degrees(response.distance):.2f}°); "
        ) + describe_checks(response.limbs)  # fmt: skip

    @answers_bad_input
    def _solve_ik(self, settings: Settings, request: SolveIK.Request, response: SolveIK.Response) -> None:
        model = self._model(settings, request.limb)
        spec = model.spec
        target = np.array([[request.target.x, request.target.y, request.target.z]])
        if not np.all(np.isfinite(target)):
            raise ValueError(f"target must be finite, got {target[0].tolist()}")
        initial = None
        if len(request.initial_positions):
            initial = np.asarray(request.initial_positions, dtype=float)
            if initial.shape != (spec.n_dof,):
                names = ", ".join(settings.joint_map.names(spec.name))
                raise ValueError(f"{spec.name}: initial_positions must hold {spec.n_dof} values ({names}) or none, "
                                 f"got {initial.size}")  # fmt: skip
            initial = initial[None]
        margin = requested_margin(request.margin, model)
        solution = solve_ik(
            model, target, initial, enforce_limits=request.enforce_limits, lengths=settings.bone_lengths[spec.name],
            margin=margin, restarts=settings.ik_restarts,
        )  # fmt: skip
        response.margin = margin if request.enforce_limits else 0.0
        response.joint_names = list(settings.joint_map.names(spec.name))
        response.positions = float_array(solution.positions[0])
        response.reach_error = float(solution.reach_error[0])
        response.value = float(solution.value[0])
        response.valid = bool(solution.valid[0])
        reached = response.reach_error <= settings.ik_tolerance
        response.success = reached and (response.value >= margin or not request.enforce_limits)
        validity = "valid" if response.valid else "outside the learned limits"
        response.message = (
            f"{spec.end_effector} within {response.reach_error * 1000:.1f} mm of the target" if reached
            else f"target not reached: the closest {'valid ' if request.enforce_limits else ''}pose found "
                 f"leaves the {spec.end_effector} {response.reach_error:.3f} m away"
        ) + f"; pose {validity} (C = {radians_and_degrees(response.value)})"  # fmt: skip

    def destroy_node(self) -> None:
        if self.simulation:
            self.simulation.stop()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``human_limits_node``: spin until interrupted; exit 1 with one line if it cannot start."""
    try:
        rclpy.init(args=args)
    except Exception as error:  # rcl reports bad --ros-args (e.g. an unparsable params file) as RCLError
        print(f"{NODE_NAME}: cannot start: {error}".splitlines()[0], file=sys.stderr)
        return 1
    node = None
    executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
    try:
        node = HumanLimitsNode()
        executor.add_node(node)
        executor.spin()
    except StartupError as error:
        print(f"{NODE_NAME}: cannot start: {error}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
