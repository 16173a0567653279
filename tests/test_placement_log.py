"""The per-move placement record: in-hand and world errors at each checkpoint of a carrying
move, and the later move that disturbed a placed block, read from a real Drake plant whose
block poses a script sets over time."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame
from pydrake.trajectories import PiecewisePolynomial

from soma_drake.core.pieces import SOMA
from soma_drake.models.blocks import add_blocks, block_body
from soma_drake.motion.timed_motion import Attachment, Phase, TimedMotion
from soma_drake.report.block_errors import piece_centres
from soma_drake.report.placement_log import PlacementLog, summarize
from soma_drake.systems.controller import ScheduledMotion

UNIT = 0.025
X_WG = RigidTransform(RotationMatrix.MakeXRotation(math.pi), [0.45, -0.2, 0.2])
PLANNED = {"block_L": RigidTransform([0.40, -0.20, 0.0]).GetAsMatrix4(),
           "block_V": RigidTransform(RotationMatrix.MakeZRotation(0.5), [0.45, -0.25, 0.0]).GetAsMatrix4()}


def carrying(label: str, block: str) -> TimedMotion:
    q = PiecewisePolynomial.FirstOrderHold([0.0, 4.0], np.zeros((6, 2)))
    w = PiecewisePolynomial.ZeroOrderHold([0.0, 4.0], [[0.05, 0.05]])
    X_GB = X_WG.inverse().GetAsMatrix4() @ PLANNED[block]
    phases = (Phase("close", 0.5, 1.0), Phase("lift", 1.0, 1.5), Phase("transit", 1.5, 2.0), Phase("lower", 2.0, 2.5),
              Phase("open", 2.5, 3.0), Phase("retreat", 3.0, 4.0))
    return TimedMotion(label, "place", 0, q, w, w, phases=phases,
                       attachments=(Attachment(block, block[-1], 1.0, 2.5, X_GB),))


def shifted(X: np.ndarray, dx_mm: float = 0.0, yaw_deg: float = 0.0) -> RigidTransform:
    X = RigidTransform(X) @ RigidTransform(RotationMatrix.MakeZRotation(math.radians(yaw_deg)))
    return RigidTransform(X.rotation(), X.translation() + [dx_mm * 1e-3, 0.0, 0.0])


def test_errors_per_checkpoint_and_the_move_that_pushed_a_placed_block():
    plant = MultibodyPlant(time_step=0.0)
    instances = add_blocks(plant, [(SOMA["L"], PLANNED["block_L"]), (SOMA["V"], PLANNED["block_V"])], unit=UNIT)
    frame = plant.AddFrame(FixedOffsetFrame("grasp", plant.world_frame(), X_WG))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    bodies = [block_body(plant, i) for i in instances]
    schedule = (ScheduledMotion(0, carrying("move 1 (place L)", "block_L"), 0.0),
                ScheduledMotion(1, carrying("move 2 (place V)", "block_V"), 4.0))
    log = PlacementLog(plant, frame, schedule, lambda q: X_WG, PLANNED,
                       piece_centres([SOMA["L"], SOMA["V"]], UNIT))
    for t in np.arange(0.005, 8.5, 0.01):  # recorded at the first sample past a checkpoint
        context.SetTime(t)
        # L: 0.3 mm off in the hand, 0.2 mm once let go, pushed to 0.8 mm during move 2;
        # V: turned by 1 deg after its release.
        dx = 0.3 if t < 2.52 else (0.2 if t < 5.0 else 0.8)
        plant.SetFreeBodyPose(context, bodies[0], shifted(PLANNED["block_L"], dx))
        plant.SetFreeBodyPose(context, bodies[1], shifted(PLANNED["block_V"], 0.0, 0.0 if t < 6.5 else 1.0))
        log.monitor(context)
    entries = log.finish(context)
    L, V = entries
    assert (L["piece"], V["piece"]) == ("L", "V")
    assert L["start"]["pickup_world_mm"] == pytest.approx(0.3, abs=1e-6)  # where it lay before the grasp
    assert L["closing"]["pickup_world_mm"] == pytest.approx(0.3, abs=1e-6)
    assert L["grasped"]["in_hand_mm"] == pytest.approx(0.3, abs=1e-6)
    assert L["lowering"]["in_hand_mm"] == pytest.approx(0.3, abs=1e-6)
    assert L["released"]["world_mm"] == pytest.approx(0.3, abs=1e-6)
    assert L["released"]["arm_mm"] == pytest.approx(0.0, abs=1e-9)
    assert L["opened"]["world_mm"] == pytest.approx(0.2, abs=1e-6)
    assert L["retreated"]["world_mm"] == pytest.approx(0.2, abs=1e-6)
    (push,) = L["disturbances"]
    assert push["label"] == "move 2 (place V)"
    assert push["jump_mm"] == pytest.approx(0.6, abs=1e-6) and push["world_mm"] == pytest.approx(0.8, abs=1e-6)
    assert L["final"]["world_mm"] == pytest.approx(0.8, abs=1e-6)
    assert V["retreated"]["world_deg"] == pytest.approx(1.0, abs=1e-6)
    assert V["final"]["world_deg"] == pytest.approx(1.0, abs=1e-6) and V["disturbances"] == []
    # turning about the block origin moves its centre: the error is taken at the centre
    c = piece_centres([SOMA["V"]], UNIT)["V"]
    assert V["final"]["world_mm"] == pytest.approx(1e3 * 2 * math.sin(math.radians(0.5)) * np.hypot(*c[:2]), rel=1e-6)
    lines = summarize(entries)
    assert len(lines) == 2 and "move 2 (place V): +0.60 mm" in lines[0].splitlines()[1]
