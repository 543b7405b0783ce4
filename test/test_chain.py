"""The vectorised forward kinematics of a revolute chain (human_limits_ros.chain) against pinocchio's own."""

import numpy as np
import pinocchio as pin
import pytest

from human_limits_ros.chain import RevoluteChain


def words(values) -> str:
    return " ".join(map(str, values))


def random_chain(seed: int) -> tuple[pin.Model, list[int]]:
    """A URDF chain of four joints of every kind from_urdf accepts (revolute and continuous, on a frame axis
    and off it) at random origins, read by pinocchio, and the frames of the root link, a middle one and the
    last."""
    rng = np.random.default_rng(seed)
    kinds = [("revolute", (1.0, 0.0, 0.0)), ("revolute", (0.0, 0.6, 0.8)), ("continuous", (0.0, 0.0, 1.0)),
             ("continuous", (0.48, 0.6, 0.64))]  # fmt: skip
    joints = "".join(
        f'<joint name="joint{k}" type="{kind}"><parent link="link{k}"/><child link="link{k + 1}"/>'
        f'<origin xyz="{words(rng.uniform(-0.3, 0.3, 3))}" rpy="{words(rng.uniform(-3.0, 3.0, 3))}"/>'
        f'<axis xyz="{words(axis)}"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>'
        for k, (kind, axis) in enumerate(kinds)
    )
    links = "".join(f'<link name="link{k}"/>' for k in range(len(kinds) + 1))
    model = pin.buildModelFromXML(f'<robot name="chain">{links}{joints}</robot>')
    assert [joint.shortname() for joint in model.joints[1:]] == [
        "JointModelRX", "JointModelRevoluteUnaligned", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned"]
    return model, [model.getFrameId(f"link{k}", pin.FrameType.BODY) for k in (0, 2, 4)]


def configuration(model: pin.Model, angles: np.ndarray) -> np.ndarray:
    """pinocchio's configuration vector for joint angles: (cos, sin) for the unbounded joints."""
    entries = [[a] if model.joints[k + 1].nq == 1 else [np.cos(a), np.sin(a)] for k, a in enumerate(angles)]
    return np.concatenate(entries)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_points_and_derivatives_are_pinocchios(seed):
    model, frames = random_chain(seed)
    chain = RevoluteChain.from_model(model, frames)
    angles = np.random.default_rng(seed).uniform(-4.0, 4.0, size=(50, model.njoints - 1))
    points, derivative = chain.points(angles, jacobian=True)
    data = model.createData()
    for pose, values in enumerate(angles):
        pin.computeJointJacobians(model, data, configuration(model, values))
        pin.updateFramePlacements(model, data)
        for k, frame in enumerate(frames):
            np.testing.assert_allclose(points[pose, k], data.oMf[frame].translation, atol=1e-12)
            jacobian = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
            np.testing.assert_allclose(derivative[pose, k], jacobian, atol=1e-12)
    alone, none = chain.points(angles)
    assert none is None
    np.testing.assert_array_equal(alone, points)


def test_a_branching_model_is_refused():
    model = pin.Model()
    first = model.addJoint(0, pin.JointModelRX(), pin.SE3.Identity(), "first")
    model.addJoint(first, pin.JointModelRY(), pin.SE3.Identity(), "second")
    model.addJoint(first, pin.JointModelRZ(), pin.SE3.Identity(), "sibling")
    with pytest.raises(ValueError, match="not a serial chain"):
        RevoluteChain.from_model(model, [])
