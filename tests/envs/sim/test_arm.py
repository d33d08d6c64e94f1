"""Tests of torchreps.envs.sim.arm: the model file, its limits and pytorch-kinematics FK."""

import math

import mujoco
import numpy as np
import pytest
import pytorch_kinematics.mjcf as pk_mjcf
import torch
from torch.testing import assert_close

from torchreps.envs.sim import _pk_compat
from torchreps.envs.sim.arm import (
    JOINT_NAMES,
    MODEL_PATH,
    POSITION_LIMITS,
    TOOL_SITE,
    VELOCITY_LIMITS,
    Kinematics,
    arm_spec,
)

IIWA14_OFFSETS = [0.1575, 0.2025, 0.2045, 0.2155, 0.1845, 0.2155, 0.081]
IIWA14_AXES = ["z", "y", "z", "y", "z", "y", "z"]


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(MODEL_PATH))


@pytest.fixture(scope="module")
def kin():
    return Kinematics()


def _random_q(n, seed):
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 7, generator=gen, dtype=torch.float64)
    return (2 * u - 1) * POSITION_LIMITS


def test_model_matches_iiwa14(model):
    assert (model.nq, model.nv, model.nu) == (7, 7, 14)
    assert model.opt.timestep == pytest.approx(0.002)
    unit = {"y": [0, 1, 0], "z": [0, 0, 1]}
    for i, name in enumerate(JOINT_NAMES):
        jnt = model.joint(name)
        body = model.body(int(jnt.bodyid[0]))
        assert body.name == f"link{i + 1}"
        np.testing.assert_allclose(body.pos, [0, 0, IIWA14_OFFSETS[i]], atol=1e-12)
        np.testing.assert_allclose(body.quat, [1, 0, 0, 0], atol=1e-12)
        np.testing.assert_allclose(jnt.axis, unit[IIWA14_AXES[i]], atol=1e-12)
        np.testing.assert_allclose(jnt.range, [-POSITION_LIMITS[i], POSITION_LIMITS[i]], atol=1e-5)
        assert model.body_gravcomp[body.id] == 1.0
    deg = math.pi / 180
    expected_pos = torch.tensor([170, 120, 170, 120, 170, 120, 175.0], dtype=torch.float64) * deg
    expected_vel = torch.tensor([85, 85, 100, 75, 130, 135, 135.0], dtype=torch.float64) * deg
    assert_close(POSITION_LIMITS, expected_pos)
    assert_close(VELOCITY_LIMITS, expected_vel)
    # Actuators: ctrl = [q_des (7), qd_des (7)] with matching limits.
    for i in range(7):
        assert model.actuator(i).name == f"pos{i + 1}"
        assert model.actuator(7 + i).name == f"vel{i + 1}"
        assert model.actuator_trnid[i, 0] == model.actuator_trnid[7 + i, 0] == i
    np.testing.assert_allclose(model.actuator_ctrlrange[7:, 1], VELOCITY_LIMITS, atol=1e-5)
    np.testing.assert_allclose(model.actuator_ctrlrange[:7], model.jnt_range, atol=1e-12)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TOOL_SITE) >= 0


def test_arm_spec_is_fresh():
    a, b = arm_spec(), arm_spec()
    a.body("link7").add_body(name="stick").add_geom(size=[0.02, 0.3, 0])
    assert a.compile().nbody == b.compile().nbody + 1


def test_pk_joint_type_workaround():
    """Fails if pytorch-kinematics can no longer read the joint types MuJoCo returns."""
    m = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    raw_type = m.joint(0).type[0]  # what pytorch-kinematics looks up (np.int32)
    table = _pk_compat.patch_joint_type_map()
    assert table[raw_type] == "revolute"
    assert pk_mjcf.JOINT_TYPE_MAP[raw_type] == "revolute"
    assert table[mujoco.mjtJoint.mjJNT_SLIDE] == "prismatic"
    chain = _pk_compat.build_serial_chain(MODEL_PATH, TOOL_SITE)
    joints = chain.get_joints()
    assert [j.name for j in joints] == list(JOINT_NAMES)
    assert all(j.joint_type == "revolute" for j in joints)


def test_forward_kinematics_matches_mujoco(model, kin):
    data = mujoco.MjData(model)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TOOL_SITE)
    q = _random_q(64, seed=0)
    pose = kin.forward(q)
    jac = kin.jacobian(q)
    assert pose.shape == (64, 4, 4) and jac.shape == (64, 6, 7)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for i in range(q.shape[0]):
        data.qpos[:] = q[i].numpy()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jacp, jacr, sid)
        pos = torch.from_numpy(data.site_xpos[sid].copy())
        assert_close(pose[i, :3, 3], pos, atol=1e-6, rtol=0)
        rot = torch.from_numpy(data.site_xmat[sid].reshape(3, 3).copy())
        assert_close(pose[i, :3, :3], rot, atol=1e-6, rtol=0)
        assert_close(jac[i, :3], torch.from_numpy(jacp.copy()), atol=1e-6, rtol=0)
        assert_close(jac[i, 3:], torch.from_numpy(jacr.copy()), atol=1e-6, rtol=0)
    assert_close(pose[:, 3], torch.tensor([0, 0, 0, 1.0], dtype=torch.float64).expand(64, 4))


def test_zero_configuration_height(kin):
    """Arm straight up: the flange is 1.306 m above the base (iiwa 14 R820)."""
    p = kin.position(torch.zeros(7))
    expected = torch.tensor([0.0, 0.0, sum(IIWA14_OFFSETS) + 0.045], dtype=torch.float64)
    torch.testing.assert_close(p, expected)


def test_trajectory_batching_and_gradient(kin):
    q = _random_q(2 * 5, seed=1).reshape(2, 5, 7)
    pose = kin.forward(q)
    assert pose.shape == (2, 5, 4, 4)
    assert_close(pose[1, 3], kin.forward(q[1, 3]))
    # Autograd through FK reproduces the translational Jacobian.
    q0 = q[0, 0].clone().requires_grad_()
    rows = [torch.autograd.grad(kin.position(q0)[k], q0)[0] for k in range(3)]
    assert_close(torch.stack(rows), kin.jacobian(q0)[:3], atol=1e-9, rtol=1e-7)


def test_float32_and_device(kin):
    device = "cuda" if torch.cuda.is_available() else "cpu"
    kin32 = Kinematics(dtype=torch.float32, device=device)
    q = _random_q(8, seed=2)
    out = kin32.forward(q.float())
    assert out.dtype == torch.float32 and out.device.type == device
    assert_close(out.cpu().double(), kin.forward(q), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="q"):
        kin.forward(torch.zeros(6))
