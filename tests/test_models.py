"""Generated models: Soma blocks (frame B, mass, collision cubes) and the grippers
(grasp frame and finger geometry exactly as GripperConfig documents them)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, DiscreteContactApproximation, MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from soma_drake.core.grippers import ONE_DOF, TWO_DOF
from soma_drake.core.pieces import DEFAULT_UNIT, SOMA, Piece
from soma_drake.core.poses import block_pose, cell_centres
from soma_drake.errors import PieceError
from soma_drake.models.blocks import (SIDE_CLEARANCE, WOOD_DENSITY, add_block, add_blocks, block_body,
                                      block_mass_properties, block_sdf, vertical_axis)
from soma_drake.models.grippers import (CAMERA_AIM_HEIGHT, X_FG, X_GM, add_gripper, finger_joint_names,
                                       gripper_sdf, tilt_joint_names)
from soma_drake.models.paths import TABLE_URL, add_package
from soma_drake.perception.camera_models import D405_Z_NEAR


def _plant_with_scene_graph(time_step=0.0):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
    return builder, plant, scene_graph


# ---- blocks -------------------------------------------------------------------------
@pytest.mark.parametrize("piece", list(SOMA), ids=lambda p: p.name)
def test_block_collision_boxes_cover_exactly_the_cells_of_frame_B(piece):
    builder, plant, scene_graph = _plant_with_scene_graph()
    instance = add_block(plant, piece)
    plant.Finalize()
    body = block_body(plant, instance)
    inspector = scene_graph.model_inspector()
    geometries = plant.GetCollisionGeometriesForBody(body)
    assert len(geometries) == {"V": 2, "L": 2, "T": 2, "Z": 2, "A": 2, "B": 3, "P": 3}[piece.name]
    u, clearance = DEFAULT_UNIT, SIDE_CLEARANCE
    cells = {tuple(c) for c in piece.cells}
    covered = []
    for g in geometries:
        p, box = inspector.GetPoseInFrame(g).translation(), inspector.GetShape(g)
        size = np.array([box.width(), box.depth(), box.height()])
        # whole cells along each axis, less the side clearance on the vertical (x, y) faces,
        # a hair lower than whole cells along z_B (the default up axis)
        n = np.round(size / u).astype(int)
        np.testing.assert_allclose(size[:2], n[:2] * u - 2 * clearance, atol=1e-12)
        assert size[2] == pytest.approx(n[2] * u, rel=0.005)
        lo = np.round((p - n * u / 2) / u).astype(int)
        covered += [(x, y, z) for x in range(lo[0], lo[0] + n[0]) for y in range(lo[1], lo[1] + n[1])
                    for z in range(lo[2], lo[2] + n[2])]
        props = inspector.GetProximityProperties(g)
        assert props.GetProperty("material", "coulomb_friction").static_friction() > 0.4
    assert sorted(covered) == sorted(cells)  # every cell once, nothing outside the piece


@pytest.mark.parametrize("piece", list(SOMA), ids=lambda p: p.name)
def test_block_mass_is_solid_wood(piece):
    plant = MultibodyPlant(0.0)
    body = block_body(plant, add_block(plant, piece))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    assert body.default_mass() == pytest.approx(WOOD_DENSITY * DEFAULT_UNIT ** 3 * piece.size)
    M = body.CalcSpatialInertiaInBodyFrame(context)
    np.testing.assert_allclose(M.get_com(), cell_centres(piece, np.eye(4)).mean(axis=0), atol=1e-12)
    assert M.IsPhysicallyValid()


def test_block_inertia_of_a_single_cube_is_textbook():
    cube = Piece("cube", ((0, 0, 0),))
    m, p, I = block_mass_properties(cube, 0.03, 1000.0)
    assert m == pytest.approx(0.027)
    np.testing.assert_allclose(p, [0.015] * 3)
    np.testing.assert_allclose(I, np.eye(3) * m * 0.03 ** 2 / 6)


def test_block_sdf_options_and_errors():
    text = block_sdf(SOMA["T"], 0.03, color=(0.1, 0.2, 0.3), model_name="tee", static=True)
    assert "<model name='tee'>" in text and "0.1 0.2 0.3 1" in text and "<static>true</static>" in text
    assert text.count("<collision") == 2 and text.count("<visual") == 4
    with pytest.raises(PieceError, match="unit"):
        block_sdf(SOMA["T"], 0.0)


def test_add_blocks_places_free_and_fixed_blocks_at_X_TB():
    plant = MultibodyPlant(0.0)
    X_WT = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.1, -0.2, 0.05])
    poses = [(SOMA["V"], block_pose(SOMA["V"], 5, 0.4, 0.0, 0.2)),
             (SOMA["V"], block_pose(SOMA["V"], 9, 0.5, 0.1, 1.0)),
             (SOMA["P"], block_pose(SOMA["P"], 1, 0.3, -0.1, 0.0))]
    free = add_blocks(plant, poses[:2], X_WT=X_WT)
    fixed = add_blocks(plant, poses[2:], fixed=True, name_prefix="target")
    plant.Finalize()
    assert [plant.GetModelInstanceName(i) for i in free + fixed] == ["block_V", "block_V_2", "target_P"]
    context = plant.CreateDefaultContext()
    for instance, (piece, X_TB), X_W in zip(free + fixed, poses, [X_WT, X_WT, RigidTransform()]):
        X_WB = block_body(plant, instance).EvalPoseInWorld(context)
        np.testing.assert_allclose(X_WB.GetAsMatrix4(), (X_W @ RigidTransform(X_TB)).GetAsMatrix4(), atol=1e-12)
    assert block_body(plant, free[0]).is_floating_base_body() and not block_body(plant, fixed[0]).is_floating_base_body()


def test_a_resting_block_stays_put_on_the_table():
    """Contact sanity: a Z block laid on the (rigid) table settles without sliding."""
    builder, plant, _ = _plant_with_scene_graph(0.002)
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    parser = add_package(Parser(plant))
    (table,) = parser.AddModels(url=TABLE_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("top", table))
    X_TB = block_pose(SOMA["Z"], 1, 0.4, 0.0, 0.3)
    (block,) = add_blocks(plant, [(SOMA["Z"], X_TB)])
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.5)
    pc = plant.GetMyContextFromRoot(simulator.get_context())
    X_WB = block_body(plant, block).EvalPoseInWorld(pc)
    assert np.linalg.norm(X_WB.translation() - X_TB[:3, 3]) < 1e-3
    assert np.allclose(X_WB.rotation().matrix(), X_TB[:3, :3], atol=1e-3)


# ---- grippers -----------------------------------------------------------------------
@pytest.fixture(params=[TWO_DOF, ONE_DOF], ids=lambda g: g.name)
def gripper(request):
    config = request.param
    builder, plant, scene_graph = _plant_with_scene_graph()
    instance = add_gripper(plant, config, parent_frame=plant.world_frame())
    plant.Finalize()
    diagram = builder.Build()
    return config, diagram, plant, scene_graph, instance


def test_grasp_frame_is_flange_height_below_tool0_with_z_towards_the_wrist(gripper):
    config, _, plant, _, instance = gripper
    context = plant.CreateDefaultContext()
    X_WG = plant.GetFrameByName("grasp", instance).CalcPoseInWorld(context)
    X_WF = plant.GetFrameByName("body", instance).CalcPoseInWorld(context)
    X_FG_model = X_WF.inverse() @ X_WG
    assert X_FG_model.IsNearlyEqualTo(X_FG(config), 1e-12)
    # z_G points from the grasp towards the flange, which is flange_height away.
    p_GF = X_FG_model.inverse().translation()
    np.testing.assert_allclose(p_GF, [0, 0, config.flange_height], atol=1e-12)


def test_camera_mount_clears_the_palm_and_aims_under_the_pads(gripper):
    """Frame camera_mount M: a proper rotation, optical centre outside the palm and no
    higher than its lower face, optical axis +z_M through the pregrasp cube centre."""
    config, _, plant, _, instance = gripper
    context = plant.CreateDefaultContext()
    X_WG = plant.GetFrameByName("grasp", instance).CalcPoseInWorld(context)
    X_WM = plant.GetFrameByName("camera_mount", instance).CalcPoseInWorld(context)
    X_GM_model = X_WG.inverse() @ X_WM
    assert X_GM_model.IsNearlyEqualTo(X_GM(config), 1e-12)
    R = X_GM_model.rotation().matrix()
    assert np.linalg.det(R) == pytest.approx(1.0)
    p = X_GM_model.translation()
    assert p[0] < -config.palm_size[0] / 2 and p[2] <= config.finger_length - config.pad_height / 2 + 1e-12
    aim = np.array([config.finger_offset, 0.0, -CAMERA_AIM_HEIGHT])
    along = R.T @ (aim - p)  # the aim point in M: on the optical axis, in front
    np.testing.assert_allclose(along[:2], 0.0, atol=1e-12)
    assert along[2] > D405_Z_NEAR  # beyond the wrist camera's minimum range


def _box_extent_in_G(plant, scene_graph, context, geometry, X_WG):
    inspector = scene_graph.model_inspector()
    shape = inspector.GetShape(geometry)
    X_WGeo = plant.EvalBodyPoseInWorld(context, plant.get_body(plant.GetBodyFromFrameId(
        inspector.GetFrameId(geometry)).index())) @ inspector.GetPoseInFrame(geometry)
    X_GGeo = X_WG.inverse() @ X_WGeo
    half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    pts = corners @ X_GGeo.rotation().matrix().T + X_GGeo.translation()
    return pts.min(axis=0), pts.max(axis=0)


@pytest.mark.parametrize("opening", [0.025, 0.05])
def test_finger_volumes_match_the_documented_convention(gripper, opening):
    """Each finger (body + pad) fills x in finger_offset ± width/2, |y| in
    [w/2, w/2 + thickness], z in [-pad_height/2, finger_length - pad_height/2]."""
    config, _, plant, scene_graph, instance = gripper
    context = plant.CreateDefaultContext()
    for name in finger_joint_names(config):
        plant.GetJointByName(name, instance).set_translation(context, opening / 2)
    X_WG = plant.GetFrameByName("grasp", instance).CalcPoseInWorld(context)
    for side, s in (("left", 1), ("right", -1)):
        bodies = [plant.GetBodyByName(f"{side}_finger", instance)]
        if config.can_tilt:
            bodies.append(plant.GetBodyByName(f"{side}_tip", instance))
        boxes = [_box_extent_in_G(plant, scene_graph, context, g, X_WG)
                 for b in bodies for g in plant.GetCollisionGeometriesForBody(b)]
        lo = np.min([b[0] for b in boxes], axis=0)
        hi = np.max([b[1] for b in boxes], axis=0)
        y_in, y_out = opening / 2, opening / 2 + config.finger_thickness
        np.testing.assert_allclose(lo, [config.finger_offset - config.finger_width / 2,
                                        y_in if s > 0 else -y_out, -config.pad_height / 2], atol=1e-9)
        np.testing.assert_allclose(hi, [config.finger_offset + config.finger_width / 2,
                                        y_out if s > 0 else -y_in,
                                        config.finger_length - config.pad_height / 2], atol=1e-9)


def test_palm_box_sits_above_the_fingers(gripper):
    config, _, plant, scene_graph, instance = gripper
    context = plant.CreateDefaultContext()
    X_WG = plant.GetFrameByName("grasp", instance).CalcPoseInWorld(context)
    (palm,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("body", instance))
    lo, hi = _box_extent_in_G(plant, scene_graph, context, palm, X_WG)
    z0 = config.finger_length - config.pad_height / 2
    np.testing.assert_allclose(lo, [-config.palm_size[0] / 2, -config.palm_size[1] / 2, z0], atol=1e-9)
    np.testing.assert_allclose(hi, [config.palm_size[0] / 2, config.palm_size[1] / 2, z0 + config.palm_size[2]],
                               atol=1e-9)


def test_joints_limits_and_mass_come_from_the_config(gripper):
    config, _, plant, _, instance = gripper
    for name in finger_joint_names(config):
        joint = plant.GetJointByName(name, instance)
        np.testing.assert_allclose(joint.position_lower_limits(), [config.min_opening / 2])
        np.testing.assert_allclose(joint.position_upper_limits(), [config.max_opening / 2])
        assert plant.GetJointActuatorByName(name, instance).effort_limit() == pytest.approx(config.max_force)
    assert len(tilt_joint_names(config)) == (2 if config.can_tilt else 0)
    for name in tilt_joint_names(config):
        np.testing.assert_allclose(plant.GetJointByName(name, instance).position_upper_limits(), [config.tilt_limit])
    total = sum(plant.get_body(b).default_mass() for b in plant.GetBodyIndices(instance))
    assert total == pytest.approx(config.mass)
    for index in plant.GetJointActuatorIndices(instance):
        assert plant.get_joint_actuator(index).has_controller()


def test_tilt_turns_the_pad_about_y_G_through_the_pad_centre():
    builder, plant, scene_graph = _plant_with_scene_graph()
    instance = add_gripper(plant, TWO_DOF, parent_frame=plant.world_frame())
    plant.Finalize()
    context = plant.CreateDefaultContext()
    X_WG = plant.GetFrameByName("grasp", instance).CalcPoseInWorld(context)
    for name in tilt_joint_names(TWO_DOF):
        plant.GetJointByName(name, instance).set_angle(context, 0.7)
    for side, s in (("left", 1), ("right", -1)):
        X_GP = X_WG.inverse() @ plant.GetBodyByName(f"{side}_tip", instance).EvalPoseInWorld(context)
        # The tip frame stays on the closing axis and has turned +0.7 rad about y_G.
        np.testing.assert_allclose(X_GP.translation()[[0, 2]], [TWO_DOF.finger_offset, 0.0], atol=1e-12)
        np.testing.assert_allclose(X_GP.rotation().matrix(), RotationMatrix.MakeYRotation(0.7).matrix(), atol=1e-12)


def test_gripper_sdf_names_its_model():
    assert "<model name='hand'>" in gripper_sdf(ONE_DOF, "hand")


@pytest.mark.parametrize("up_axis", [0, 1, 2])
def test_block_up_axis_keeps_the_full_height_along_it(up_axis):
    builder, plant, scene_graph = _plant_with_scene_graph()
    instance = add_block(plant, SOMA["A"], up_axis=up_axis)  # A: boxes of 2 cells along x_B and z_B
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    for g in plant.GetCollisionGeometriesForBody(block_body(plant, instance)):
        box = inspector.GetShape(g)
        size = np.array([box.width(), box.depth(), box.height()])
        cells = np.round(size / DEFAULT_UNIT)
        expected = cells * DEFAULT_UNIT - 2 * SIDE_CLEARANCE
        expected[up_axis] = cells[up_axis] * DEFAULT_UNIT - 0.002 * DEFAULT_UNIT
        np.testing.assert_allclose(size, expected, atol=1e-12)
    with pytest.raises(PieceError, match="up_axis"):
        block_sdf(SOMA["V"], up_axis=3)


def _rest_height(up_axes):
    """z of the block frame of a V standing on its side (x_B up) after 0.3 s on the table."""
    builder, plant, _ = _plant_with_scene_graph(0.002)
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    parser = add_package(Parser(plant))
    (table,) = parser.AddModels(url=TABLE_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("top", table))
    X_TB = RigidTransform(RotationMatrix.MakeYRotation(-np.pi / 2), [0.4, 0.0, 0.0])  # x_B = +z_W
    assert vertical_axis(X_TB) == 0
    (block,) = add_blocks(plant, [(SOMA["V"], X_TB)], up_axes=up_axes)
    plant.Finalize()
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.3)
    pc = plant.GetMyContextFromRoot(simulator.get_context())
    X_WB = block_body(plant, block).EvalPoseInWorld(pc)
    # the block's lowest nominal face: the cells' faces at x_B = 0 -> z_W = 0
    return X_WB.translation()[2] - X_TB.translation()[2]


def test_a_block_rests_at_its_nominal_height_on_the_face_normal_to_its_up_axis():
    """Standing on a side face (x_B vertical), a block with the default up axis (z_B) sinks
    by SIDE_CLEARANCE; with up_axis = the vertical one it sits at its nominal height."""
    assert _rest_height({"block_V": 0}) == pytest.approx(-0.001 * DEFAULT_UNIT, abs=5e-5)
    assert _rest_height(None) == pytest.approx(-SIDE_CLEARANCE, abs=5e-5)
