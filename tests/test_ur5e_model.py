"""The UR5e model against the Universal Robots DH parameters and data sheet."""

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from soma_drake.models.paths import UR5E_URL, add_package

# UR5e DH (Universal Robots): d1, a2, a3, d4, d5, d6 and the link twists.
D = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
A = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
ALPHA = [np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]
JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
          "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
MASSES = {"base": 4.0, "shoulder_link": 3.761, "upper_arm_link": 8.058, "forearm_link": 2.846,
          "wrist_1_link": 1.37, "wrist_2_link": 1.3, "wrist_3_link": 0.365}


def dh_forward(q) -> np.ndarray:
    """X_base_tool0 by the standard DH product of Rz(q) Tz(d) Tx(a) Rx(alpha)."""
    X = np.eye(4)
    for qi, d, a, alpha in zip(q, D, A, ALPHA):
        cq, sq, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        X = X @ np.array([[cq, -sq * ca, sq * sa, a * cq],
                          [sq, cq * ca, -cq * sa, a * sq],
                          [0, sa, ca, d],
                          [0, 0, 0, 1]])
    return X


@pytest.fixture(scope="module")
def arm():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = add_package(Parser(plant))
    (instance,) = parser.AddModels(url=UR5E_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", instance))
    plant.Finalize()
    diagram = builder.Build()
    return diagram, plant, scene_graph, instance


def test_tool0_at_zero_matches_ur_controller(arm):
    diagram, plant, _, _ = arm
    context = plant.CreateDefaultContext()
    X = plant.GetFrameByName("tool0").CalcPoseInWorld(context)
    np.testing.assert_allclose(X.translation(), [-0.8172, -0.2329, 0.0628], atol=1e-9)
    np.testing.assert_allclose(X.GetAsMatrix4(), dh_forward(np.zeros(6)), atol=1e-9)


def test_forward_kinematics_matches_dh_at_random_configurations(arm):
    _, plant, _, instance = arm
    context = plant.CreateDefaultContext()
    tool0 = plant.GetFrameByName("tool0")
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, 6)
        plant.SetPositions(context, instance, q)
        np.testing.assert_allclose(tool0.CalcPoseInWorld(context).GetAsMatrix4(), dh_forward(q), atol=1e-9)


def test_joint_order_and_limits(arm):
    _, plant, _, instance = arm
    for i, name in enumerate(JOINTS):
        joint = plant.GetJointByName(name, instance)
        assert joint.position_start() == i
        np.testing.assert_allclose(joint.velocity_upper_limits(), [np.pi])  # 180 deg/s
        np.testing.assert_allclose(joint.velocity_lower_limits(), [-np.pi])
        limit = np.pi if name == "elbow_joint" else 2 * np.pi
        np.testing.assert_allclose(joint.position_upper_limits(), [limit], rtol=1e-6)
        np.testing.assert_allclose(joint.position_lower_limits(), [-limit], rtol=1e-6)
    efforts = [plant.GetJointActuatorByName(f"{n}_motor").effort_limit() for n in JOINTS]
    assert efforts == [150, 150, 150, 28, 28, 28]


def test_published_masses(arm):
    _, plant, _, instance = arm
    for name, mass in MASSES.items():
        assert plant.GetBodyByName(name, instance).default_mass() == pytest.approx(mass)


def test_every_moving_link_has_primitive_collision_and_visual_geometry(arm):
    _, plant, scene_graph, instance = arm
    inspector = scene_graph.model_inspector()
    for name in MASSES:
        body = plant.GetBodyByName(name, instance)
        collisions = plant.GetCollisionGeometriesForBody(body)
        assert collisions, name
        for g in collisions:
            assert inspector.GetShape(g).__class__.__name__ in ("Cylinder", "Capsule", "Sphere", "Box")
        visuals = plant.GetVisualGeometriesForBody(body)
        assert len(visuals) >= len(collisions)


def test_collision_geometry_covers_the_arm_length(arm):
    """The links' collision cylinders reach from the base to the flange: points on the
    upper-arm tube (offset 0.138 m along the shoulder axis), on the forearm tube (back
    near the base plane, UR's zig-zag) and just inside the flange lie in some geometry."""
    diagram, plant, scene_graph, instance = arm
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    for p in ([-0.2125, -0.138, 0.1625], [-0.62, -0.007, 0.1625], [-0.8172, -0.22, 0.0628]):
        distances = query.ComputeSignedDistanceToPoint(np.array(p), threshold=0.0)
        assert distances and min(d.distance for d in distances) < 0, p


def test_no_self_collision_in_a_typical_working_pose(arm):
    diagram, plant, scene_graph, instance = arm
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), instance,
                       [-0.65, -2.37, 2.14, -1.34, -1.5708, -0.65])
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    assert not query.ComputePointPairPenetration()
