"""The frame tree of the system URDF (what /tf_static and /tf carry) against the arm model's own forward
kinematics, and the TFMessage bytes the recorder and live view send, written to a bag and read back by rosbags."""
import math

import numpy as np
import pytest
import torch
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.frames import RobotFrames, chain_pose
from probemde_core.arm.kinematics import actuators_to_joints, arm_kinematics
from probemde_core.arm.urdf import joint_names, system_urdf, tip_link
from probemde_core.wire.bag import BagWriter, message_definition
from probemde_core.wire.bag.tf import TF_STATIC_TOPIC, TF_TOPIC, TF_TYPE, TransformStream, tf_message_cdr
from probemde_core.errors import ProbeMDEError


@pytest.fixture(scope="module")
def arms():
    return load_arm_configs()


@pytest.fixture(scope="module")
def frames(arms):
    return RobotFrames(system_urdf(arms))


def test_transforms_place_every_tip_where_the_kinematics_puts_it(arms, frames):
    rng = np.random.default_rng(3)
    for arm in arms:
        kin = arm_kinematics(arm)
        actuators = torch.as_tensor(rng.uniform(kin.lower.numpy(), kin.upper.numpy(), size=(5, 4)))
        tips = kin.forward(actuators).numpy()
        for a, tip in zip(actuators, tips):
            q = actuators_to_joints(a[None], arm)[0].numpy()
            tf = frames.static() + frames.moving(dict(zip(joint_names(arm), q)))
            pose = chain_pose(tf, "camera_optical", tip_link(arm))
            np.testing.assert_allclose(pose[:3, 3], tip, atol=1e-9)
    assert sorted(frames.movable) == sorted(n for a in arms for n in joint_names(a))


def test_a_joint_state_moves_only_its_joints_and_bad_values_are_left_out(frames, arms):
    stream = TransformStream()
    assert stream.joint_state(["outer_rotation"], [0.1], 0) == []          # nothing before a description
    out = dict(stream.description(system_urdf(arms), 5))
    assert set(out) == {TF_STATIC_TOPIC, TF_TOPIC}
    (topic, data), = stream.joint_state(["outer_rotation", "nonsense", "left_outer_rotation"], [0.5, 1.0, math.nan],
                                        2_000_000_001)
    store = get_typestore(Stores.ROS2_JAZZY)
    msg = store.deserialize_cdr(data, TF_TYPE)
    (t,) = msg.transforms
    assert topic == TF_TOPIC and (t.header.frame_id, t.child_frame_id) == ("channel_exit", "outer_rotation_link")
    assert (t.header.stamp.sec, t.header.stamp.nanosec) == (2, 1)
    assert math.isclose(2 * math.atan2(t.transform.rotation.z, t.transform.rotation.w), 0.5)
    assert stream.joint_state(["outer_rotation"], [0.1, 0.2], 0) == []   # names and values disagree


@pytest.mark.parametrize("text, problem", [("<robot", "not valid URDF"),
                                           ('<robot><joint name="j" type="fixed"/></robot>', "lacks a parent"),
                                           ('<robot><joint name="j" type="revolute"><parent link="a"/><child '
                                            'link="b"/><origin xyz="0 nan 0"/></joint></robot>', "finite")])
def test_a_bad_robot_description_is_refused_with_the_reason(text, problem):
    with pytest.raises(ProbeMDEError, match=problem):
        TransformStream().description(text, 0)


def test_tf_messages_go_into_a_bag_that_rosbags_reads(tmp_path, frames):
    assert message_definition(TF_TYPE).startswith("geometry_msgs/TransformStamped[] transforms")
    writer = BagWriter(tmp_path / "bag")
    writer.add_message(TF_STATIC_TOPIC, TF_TYPE, tf_message_cdr(frames.static(), 10), 10)
    writer.close()
    with Reader(tmp_path / "bag") as bag:
        store = get_typestore(Stores.ROS2_JAZZY)
        (conn, _, raw), = list(bag.messages())
        msg = store.deserialize_cdr(raw, conn.msgtype)
    assert conn.topic == TF_STATIC_TOPIC and conn.msgtype == TF_TYPE
    assert {(t.header.frame_id, t.child_frame_id) for t in msg.transforms} == \
        {(f.parent, f.child) for f in frames.static()}
