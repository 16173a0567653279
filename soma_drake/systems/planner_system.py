"""PlannerSystem: the closed loop's state machine -- perceive, plan, act, verify, recover.

A LeafSystem in the shape of the manipulation course's clutter-clearing planner: the
mode, the plan and what was handed to the controller live in abstract state; one periodic
unrestricted update does all the work (reading the blocks, planning, timing and checking
trajectories); the outputs only return what the state holds.

States (paper §4-§7 as a loop, issue 10):

  OBSERVE_TARGET  the target shape: given (the scenario's, by name or file), or observed
                  from an example assembly standing on the table (`target="observe"`,
                  paper §4.2): ground truth reads the cells of its blocks from the plant;
                  depth drives the arm with verified joint moves to a first top view
                  over where the example stands (`target_centre`), then to the views of
                  `views.target_poses` centred on what it saw (those out of reach
                  skipped; the first view kept as the top view when the example is
                  within 1 cm of where it was looked for), then, while the shape is undecided, to up to
                  `max_target_views` next-best views (`target_views.next_target_view`),
                  each a capture of `TriggeredPerception`'s target views and
                  `detect_target_shape` on them. The shape seen, turned onto the build
                  area's axes (the nearest quarter turn), is what the loop plans;
                  a shape not decided (incomplete, or no exact cover by the piece set)
                  ends in FAILED, saying why
  SURVEY_BLOCKS   find the loose blocks: ground truth reads their poses from the plant
                  (`body_poses` input, the arm stays home); depth drives the arm to the
                  overview pose and then above each block seen (survey_blocks' sequence;
                  with `relook` only above those the overview is unsure of, fused with
                  it: each block is looked at again before its pickup) with verified
                  joint moves, triggers a capture at each (`capture` output, read by
                  `TriggeredPerception`), fuses the close-ups' `detections`, and goes
                  back to the initial joints (with `relook`: stays, see EXECUTE); a
                  block seen lying tilted (6-DoF fit) is righted before the plan
  PLAN            `core.planner.plan_assembly` on the layout seen
  EXECUTE         move i: looks at the build (every placed block still in place?) and at
                  the block to pick (where the move's pickup expects it, 5 mm / 5 deg?),
                  else RECOVER (depth, `relook` on by default: first a verified joint move
                  over the block (`MoveMotions.look_joints`, or a close-up pose) and a
                  fresh wrist view of it, whose pose replaces the survey's; a block seen
                  lying tilted there is righted first, one not seen at all starts a fresh
                  survey); times the
                  move from where the arm's schedule ends over the scene as it is,
                  verifies it with Drake's collision checker and hands it to the
                  MotionController (`motions` output, a MotionBatch); waits for it to play
  VERIFY          once the move has played (the arm has retreated), looks at the block:
                  within 2 mm / 2 deg of the pose the move put it in (up to the piece's
                  symmetries), the next move; else RECOVER. Ground truth reads the
                  plant; depth takes a wrist view from where the move ended (and, when
                  the block is hidden there, from above it) and compares it with the
                  expected build (`perception.build_check`): a block seen out of place
                  is located in the same view (`perception.build_locate`; a fit the
                  check then finds in place): within the tolerance it is believed there
                  and the loop goes on, off by more it goes to RECOVER where it lies; one
                  the fit cannot explain goes to RECOVER unlocated; one the view cannot
                  see is recorded as unconfirmed
  RECOVER         depth, a block unlocated: first a fresh survey of the table (a block
                  knocked or dropped out of the build is found where it lies; one found
                  neither there nor in the build: FAILED, saying so); a block lying tilted
                  (a 6-DoF fit, `perception.tilted_pose`) is righted first (`core.righting`:
                  picked as it leans with the fingertips turned, put down on a face on a
                  free spot, 2-DOF gripper; else pressed or pushed over, a "plow" move, and
                  found by a fresh survey); then re-plans the rest from the partial build
                  (`core.partial_build`): correct pieces kept, the first misplaced one
                  re-placed where it lies after the blocks placed later are taken out onto
                  free spots, the loose ones planned from where they lie now (one lying in
                  the build area moved first, `plan_rest`); a block that
                  stays wrong after `max_recoveries_per_block` recoveries fails the run
  DONE / FAILED   the arm goes home; `status` says why a run failed

Transitions that need no wait run on within one update (PLAN right after the survey, the
next move right after a confirmed placement), so the loop adds almost no idle time.

Outputs: `motions` (MotionBatch) for the controller, `move` (MoveCommand: the move being
made, abstract) and `status` (PlannerStatus: state, move i of n, last error, recoveries),
`capture` (CaptureRequest: a new serial asks `TriggeredPerception` for a view).
Inputs: `controller_status` (ControllerStatus), `body_poses` (the plant's, for ground
truth), `detections` (perception's Detections), `target` (perception's TargetSeen) and
`capture_done` (the serial of the capture they answer).
"""

from __future__ import annotations

import dataclasses as dc
import logging
import math
import time
from typing import Mapping

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from soma_drake.core.layout import BlockPose, Layout
from soma_drake.core.partial_build import (ANGLE_TOLERANCE, POSITION_TOLERANCE, PlacementCheck, check_placement,
                                           planned_placements, pose_error,
                                           replan_from_partial, table_pose, tilt_from_flat)
from soma_drake.core.plan import AssemblyPlan, Move
from soma_drake.core.poses import same_from_above
from soma_drake.core.shapes import Shape
from soma_drake.errors import PlanningError, ShapeError, SomaError
from soma_drake.perception.results import Detections
from soma_drake.systems.controller import ControllerStatus, MotionBatch, _Immutable, _idle_status
from soma_drake.systems.move_motions import ArmEnd, MoveMotions, survey_joint_candidates, survey_joints
from soma_drake.systems.triggered_perception import CaptureRequest, TargetSeen

log = logging.getLogger(__name__)

STATES = ("OBSERVE_TARGET", "SURVEY_BLOCKS", "PLAN", "EXECUTE", "VERIFY", "RECOVER", "DONE", "FAILED")
PERCEPTION_MODES = ("ground_truth", "depth")
TARGET_MODES = ("given", "observe")
#: With `relook`, up to this many close-ups where the overview is unsure join the overview
#: in one fused set (TriggeredPerception keeps 8 views by default); more: every block's
#: close-up, without the overview.
_MAX_UNSURE_CLOSEUPS = 7
#: How many routed joint moves `_leave_view` may retrace.
_MAX_RETRACE = 8
#: The error a tip move ("plow") leaves for RECOVER: where the block fell, a fresh survey finds.
_TIPPED = "pushed over: where it lies now is for a fresh survey"


@dc.dataclass(frozen=True)
class MoveCommand(_Immutable):
    """The move being made (the `move` output): frames of the grasp frame G in the world."""

    index: int = -1  # into the moves made so far (-1: none)
    kind: str = ""  # place / regrasp / preposition / survey / home
    piece: str = ""
    pickup_X_WG: np.ndarray = dc.field(default_factory=lambda: np.eye(4))
    release_X_WG: np.ndarray = dc.field(default_factory=lambda: np.eye(4))
    pickup_tilt: float = 0.0
    release_tilt: float = 0.0
    opening: float = 0.0


@dc.dataclass(frozen=True)
class PlannerStatus(_Immutable):
    """What the planner is doing (the `status` output)."""

    state: str = "OBSERVE_TARGET"
    move_index: int = 0  # moves started so far
    n_moves: int = 0  # moves planned (grows with recoveries)
    blocks_placed: int = 0
    n_blocks: int = 0
    recoveries: int = 0
    error: str = ""

    @property
    def finished(self) -> bool:
        return self.state in ("DONE", "FAILED")


@dc.dataclass(frozen=True)
class _State(_Immutable):
    mode: str = "OBSERVE_TARGET"
    t_mode: float = 0.0
    plan: AssemblyPlan | None = None
    queue: tuple = ()  # moves still to make
    made: tuple = ()  # moves made (handed over), in order
    current: Move | None = None
    placed: tuple = ()  # pieces in the build, in order
    n_planned: int = 0
    emitted: int = 0  # motions handed to the controller so far
    batch: MotionBatch = MotionBatch()
    batch_time: float = -1.0  # simulation time the batch was made at
    end: ArmEnd | None = None
    wait_until: float = -1.0
    capture: CaptureRequest = CaptureRequest()
    survey: tuple | None = None  # (name, X_TC) survey poses still to visit
    survey_phase: str = ""
    survey_fresh: bool = False
    detections: Detections | None = None  # what the survey saw
    looked: int = -1  # the move (index) whose block was looked at again (relook)
    at_view: bool = False  # the arm ended the survey at a camera pose (relook: the first look goes from there)
    # The routed joint moves, newest last: (goal joints, the joints they came by from their
    # end back to their start); `_leave_view` retraces them in turn while each starts where
    # the one after it ended (a chain of camera moves since the arm left home).
    route_back: tuple = ()
    look_phase: str = ""
    check_phase: str = ""  # depth VERIFY: "", "wait", "still", "wait_again"
    final_phase: str = ""  # depth: the final look at the whole build: "", "still", "wait", "done"
    checks: tuple = ()  # build checks from the wrist view (dicts)
    resurvey: bool = False  # depth RECOVER: a fresh survey is under way, RECOVER follows it
    wrong: tuple = ()  # pieces the last build check saw out of place and could not locate
    located: tuple = ()  # (piece, X_TB): blocks in the build where a wrist view found them (depth),
                         # until a move takes them
    tilted: tuple = ()  # (piece, X_TB): loose blocks lying tilted (6-DoF fits), to be righted
    layout: Layout | None = None
    homed: bool = False
    timeline: tuple = ()  # (t, state, note)
    recoveries: tuple = ()  # dicts
    attempts: tuple = ()  # (piece, recoveries of it)
    tipped: str = ""  # the piece a tip move ("plow") just pushed over, until RECOVER has counted
    error: str = ""
    shape: Shape | None = None  # the target observed (None: the given one)
    target: dict | None = None  # what OBSERVE_TARGET saw (report.json's "target")
    target_tried: tuple = ()  # X_TC of the target views planned so far
    target_extra: int = 0  # next-best target views taken
    perception_s: float = 0.0  # wall time spent in perception and looks
    planning_s: float = 0.0  # wall time spent planning and re-planning
    motion_s: float = 0.0  # wall time timing and verifying motions
    min_clearance: float = math.inf


class PlannerSystem(LeafSystem):
    """The closed loop's planner state machine (see the module docstring).

    `block_bodies` maps each piece to the body index of its block in the station plant
    (the `body_poses` input is indexed by body; read in ground-truth mode only).
    `perception` is "ground_truth" (blocks from the plant) or "depth" (the loose blocks
    from the `detections` input after a survey, each placement confirmed by a build check
    of a wrist view, `perception.build_check`; the plant is never read)."""

    def __init__(self, scenario, block_bodies: Mapping[str, int], *, perception: str = "ground_truth",
                 strategy: str = "first", period: float = 0.02, settle: float = 0.0,
                 position_tolerance: float = POSITION_TOLERANCE, angle_tolerance: float = ANGLE_TOLERANCE,
                 pickup_tolerance: tuple[float, float] = (0.005, math.radians(5.0)),
                 max_recoveries_per_block: int = 2, X_GC: RigidTransform | None = None,
                 detection_timeout: float = 1.0, closeups: bool = True, closeup_height: float = 0.25,
                 relook: bool = True, target: str = "given", target_centre=None,
                 target_bodies: Mapping[str, int] | None = None, target_height: float = 0.30,
                 max_target_views: int = 4,
                 motions: MoveMotions | None = None):
        super().__init__()
        if perception not in PERCEPTION_MODES:
            raise PlanningError(f"PlannerSystem: perception {perception!r} is not one of {', '.join(PERCEPTION_MODES)}")
        if target not in TARGET_MODES:
            raise PlanningError(f"PlannerSystem: target {target!r} is not one of {', '.join(TARGET_MODES)}")
        if target == "observe" and perception == "depth" and target_centre is None:
            raise PlanningError("PlannerSystem: observing the target with depth needs target_centre, "
                                "the (x, y) where the example assembly stands")
        if target == "observe" and perception == "ground_truth" and not target_bodies:
            raise PlanningError("PlannerSystem: observing the target from the plant needs target_bodies, "
                                "the example assembly's block bodies")
        if perception == "depth" and X_GC is None:
            raise PlanningError("PlannerSystem: depth perception needs X_GC, the wrist camera on the gripper")
        self.scenario = scenario
        self.perception = perception
        self.strategy = strategy
        self.shape = scenario.shape()
        self.pieces = scenario.piece_set()
        self.unit = scenario.unit
        self.gripper = scenario.gripper_config()
        self._bodies = dict(block_bodies)
        self._settle = float(settle)
        self._tol = (float(position_tolerance), float(angle_tolerance))
        self._pickup_tol = (float(pickup_tolerance[0]), float(pickup_tolerance[1]))
        self._max_recoveries = int(max_recoveries_per_block)
        self._X_GC = X_GC
        self._detection_timeout = float(detection_timeout)
        self._closeups = bool(closeups)
        self._closeup_height = float(closeup_height)
        self._relook = bool(relook) and perception == "depth"
        self._centres = {p.name: (p.cells_array + 0.5).mean(axis=0) * self.unit for p in self.pieces}
        self.target_mode = target
        self._target_centre = None if target_centre is None else (float(target_centre[0]), float(target_centre[1]))
        self._target_bodies = dict(target_bodies or {})
        self._target_height = float(target_height)
        self._max_target_views = int(max_target_views)
        self.mm = motions or MoveMotions(scenario)

        self.DeclareAbstractInputPort("controller_status", AbstractValue.Make(_idle_status()))
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractInputPort("detections", AbstractValue.Make(Detections()))
        self.DeclareAbstractInputPort("capture_done", AbstractValue.Make(0))
        self.DeclareAbstractInputPort("views", AbstractValue.Make(()))
        self.DeclareAbstractInputPort("target", AbstractValue.Make(TargetSeen()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_State(end=self.mm.start())))
        on_state = {self.all_state_ticket()}
        self.DeclareAbstractOutputPort("motions", lambda: AbstractValue.Make(MotionBatch()),
                                       self._calc_motions, prerequisites_of_calc=on_state)
        self.DeclareAbstractOutputPort("move", lambda: AbstractValue.Make(MoveCommand()),
                                       self._calc_move, prerequisites_of_calc=on_state)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(PlannerStatus()),
                                       self._calc_status, prerequisites_of_calc=on_state)
        self.DeclareAbstractOutputPort("capture", lambda: AbstractValue.Make(CaptureRequest()),
                                       self._calc_capture, prerequisites_of_calc=on_state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    # ---- outputs: what the state holds ------------------------------------------------
    def _get(self, context) -> _State:
        return context.get_abstract_state(self._state).get_value()

    def _calc_motions(self, context, output):
        output.set_value(self._get(context).batch)

    def _calc_capture(self, context, output):
        output.set_value(self._get(context).capture)

    def _calc_move(self, context, output):
        s = self._get(context)
        m = s.current
        if m is None:
            output.set_value(MoveCommand())
            return
        output.set_value(MoveCommand(len(s.made) - 1, m.kind, m.piece, np.asarray(m.pickup_X_TG, float).copy(),
                                     np.asarray(m.release_X_TG, float).copy(), float(m.pickup_tilt),
                                     float(m.release_tilt), float(m.opening)))

    def _calc_status(self, context, output):
        output.set_value(self.status_of(self._get(context)))

    def status_of(self, s: _State) -> PlannerStatus:
        return PlannerStatus(s.mode, len(s.made), s.n_planned, len(s.placed), len(self.shape.pieces),
                             len(s.recoveries), s.error)

    def state(self, context) -> _State:
        """The planner's whole state (timeline, recoveries, plan) from its own context."""
        return self._get(context)

    # ---- what the planner sees ----------------------------------------------------------
    def _truth(self, context) -> dict[str, np.ndarray]:
        """piece -> X_TB of every block as the plant has it (the world is the table frame)."""
        poses = self.GetInputPort("body_poses").Eval(context)
        return {p: poses[i].GetAsMatrix4() for p, i in self._bodies.items()}

    def _loose_layout(self, scene: Mapping[str, np.ndarray], placed, base: Layout) -> Layout:
        blocks = [table_pose(self.pieces[p], X, self.unit) for p, X in scene.items() if p not in placed]
        return Layout(tuple(blocks), base.target_x, base.target_y, base.target_yaw, base.unit)

    def _scene(self, context, s: _State) -> dict[str, np.ndarray]:
        """piece -> X_TB the planner believes now: the plant's poses (ground truth), or the
        detected loose blocks and the placed ones where they were confirmed (depth)."""
        if self.perception == "ground_truth" or s.layout is None:
            return self._truth(context)
        scene = {b.piece: b.X_TB(self.pieces[b.piece], self.unit) for b in s.layout.blocks}
        if s.plan is not None:
            place = planned_placements(s.plan)
            for p in s.placed:  # placed blocks where the plan put them, as the wrist view confirmed
                scene[p] = np.asarray(place[p].release_X_TB, float)
        # Where a wrist view found a block in the build (placed, or waiting to be taken out
        # and put down again) and nothing has moved it since.
        scene.update(dict(s.located))
        return scene

    # ---- the update: one step of the state machine ---------------------------------------
    def _update(self, context, state):
        s = s0 = self._get(context)
        t = context.get_time()
        try:
            # Transitions that need no wait run on in the same update (PLAN right after the
            # survey, the next move right after a confirmed placement).
            new = self._step(context, s, t)
            for _ in range(8):
                if new.mode == s.mode or new.mode in ("DONE", "FAILED"):
                    break
                s = new  # a step that raises fails from the state it started in
                new = self._step(context, s, t)
        except SomaError as e:
            log.warning("planner: %s", e)
            new = self._go(s, "FAILED", t, str(e), error=str(e))
            new = self._home(context, new, t)
        if new is not s0:
            state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()

    def _go(self, s: _State, mode: str, t: float, note: str = "", **changes) -> _State:
        log.info("planner t=%.2f: %s -> %s %s", t, s.mode, mode, note)
        return dc.replace(s, mode=mode, t_mode=t, timeline=s.timeline + ((round(t, 4), mode, note),), **changes)

    def _controller_idle(self, context, s: _State) -> bool:
        """True once the controller has played every motion handed over. PlanningError
        when it refused a batch (its status says why)."""
        st: ControllerStatus = self.GetInputPort("controller_status").Eval(context)
        if st.error:
            raise PlanningError(f"controller refused the motions: {st.error}")
        return st.done and st.index >= s.emitted - 1

    def _hand_over(self, s: _State, motions, scene, t: float, without=()) -> _State:
        """Verifies `motions` against the scene (the pieces `without` left out) and hands
        them to the controller. The controller takes a batch at its first update after `t`,
        so batches made in one update (a chain of transitions) go out as one."""
        w = time.perf_counter()
        report = self.mm.verify(motions, scene, without=without)
        c = report.min_clearance
        end = self.mm.end_of(motions[-1])
        earlier = s.batch.motions if s.batch_time == t else ()
        batch = MotionBatch(s.batch.serial + 1, tuple(earlier) + tuple(motions))
        return dc.replace(s, batch=batch, batch_time=t, emitted=s.emitted + len(motions), end=end,
                          motion_s=s.motion_s + time.perf_counter() - w,
                          min_clearance=min(s.min_clearance, math.inf if c is None else c.distance))

    def _home(self, context, s: _State, t: float) -> _State:
        if s.homed or s.emitted == 0:  # home already, or never left it
            return dc.replace(s, homed=True)
        try:  # routed (a straight joint line home from a camera pose can fold the wrist), or retraced
            s = self._leave_view(dc.replace(s, at_view=True), t, self._scene(context, s), "home", "home",
                                 gripper=(s.end.opening, 0.0))
            return dc.replace(s, homed=True)
        except SomaError as e:
            log.warning("planner: go home: %s", e)
            return dc.replace(s, homed=True, error=s.error or f"go home: {e}")

    def _step(self, context, s: _State, t: float) -> _State:
        mode = s.mode
        if mode == "OBSERVE_TARGET":
            return self._observe(context, s, t)
        if mode == "SURVEY_BLOCKS":
            return self._survey(context, s, t)
        if mode == "PLAN":
            w = time.perf_counter()
            from soma_drake.core.planner import plan_assembly
            righting, layout = self._righting(s, s.layout)
            if any(m.kind == "plow" for m in righting):  # planned after the push and a fresh survey
                s = dc.replace(s, queue=righting, n_planned=len(righting), located=s.located + s.tilted, tilted=(),
                               planning_s=s.planning_s + time.perf_counter() - w)
                return self._go(s, "EXECUTE", t, "; ".join(f"{_tip_verb(m)} {m.piece} over first (lying tilted)"
                                                          for m in righting if m.kind == "plow"))
            plan = plan_assembly(self.target_shape(s), layout, self.gripper, strategy=self.strategy)
            dt = time.perf_counter() - w
            queue = righting + plan.moves
            s = dc.replace(s, plan=plan, queue=queue, n_planned=len(queue), planning_s=s.planning_s + dt,
                           located=s.located + s.tilted, tilted=())
            return self._go(s, "EXECUTE", t, f"{len(plan.moves)} moves ({plan.regrasps} re-grasps), "
                                             f"{1e3 * dt:.0f} ms")
        if mode == "EXECUTE":
            return self._execute(context, s, t)
        if mode == "VERIFY":
            return self._verify(context, s, t)
        if mode == "RECOVER":
            return self._recover(context, s, t)
        if mode in ("DONE", "FAILED"):
            return s
        raise PlanningError(f"planner: unknown state {mode!r}")

    # ---- OBSERVE_TARGET -----------------------------------------------------------------
    def target_shape(self, s: _State) -> Shape:
        """The shape the loop builds: the one observed, else the scenario's."""
        return s.shape if s.shape is not None else self.shape

    def _observe(self, context, s: _State, t: float) -> _State:
        try:
            return self._observe_step(context, s, t)
        except SomaError as e:  # FAILED, with what was tried in the report's target record
            info = {"source": "observed", "perception": self.perception, "error": str(e),
                    "true_shape": self.shape.name, "matches_true_shape": False,
                    "views": s.capture.serial, "planned_views": int(s.target_extra),
                    "observe_sim_time_s": round(t - s.t_mode, 6)}
            log.warning("planner: %s", e)
            return self._home(context, self._go(s, "FAILED", t, str(e), error=str(e), target=info), t)

    def _observe_step(self, context, s: _State, t: float) -> _State:
        if self.target_mode == "given":
            return self._go(s, "SURVEY_BLOCKS", t, f"target {self.shape.name} (given)",
                            target={"source": "given", "name": self.shape.name})
        if self.perception == "ground_truth":
            w = time.perf_counter()
            poses = self.GetInputPort("body_poses").Eval(context)
            from soma_drake.core.poses import cell_centres

            centres = np.concatenate([cell_centres(self.pieces[p], poses[i].GetAsMatrix4(), self.unit)
                                      for p, i in self._target_bodies.items()])
            R = poses[next(iter(self._target_bodies.values()))].rotation().matrix()
            col = min(range(3), key=lambda k: abs(R[2, k]))  # a block axis lying flat
            grid_yaw = math.atan2(R[1, col], R[0, col])
            return self._target_seen(s, t, centres, grid_yaw, w, views=0, note="from the plant")
        return self._observe_depth(context, s, t)

    def _observe_depth(self, context, s: _State, t: float) -> _State:
        """Target views with the wrist camera (see the module doc): phases move -> still ->
        wait, as the block survey's; `survey` holds the views still to take."""
        from soma_drake.perception.views import target_poses

        if s.survey is None:
            first = target_poses(self._target_centre, height=self._target_height)[0][1]
            s = dc.replace(s, survey=(("target_find", first),), survey_phase="move", survey_fresh=True)
        if s.survey_phase == "move":
            while s.survey:
                name, X_TC = s.survey[0]
                w = time.perf_counter()
                try:
                    return self._to_view(dc.replace(s, survey_phase="still"), f"target view {name}", X_TC, t)
                except PlanningError as e:
                    if name == "target_find":
                        x, y = self._target_centre
                        raise PlanningError(f"observe target: the first view over the example at ({x:.3f}, "
                                            f"{y:.3f}) m cannot be reached: {e}") from None
                    log.info("planner: target view %s skipped: %s", name, e)
                    s = dc.replace(s, survey=s.survey[1:], motion_s=s.motion_s + time.perf_counter() - w,
                                   timeline=s.timeline + ((round(t, 4), "OBSERVE_TARGET",
                                                           f"view {name} skipped: {e}"),))
            # Every view left was out of reach: detect on the views taken.
            request = CaptureRequest(s.capture.serial + 1, False, (), "target_detect", target=True, detect=True,
                                     view=False)
            return dc.replace(s, capture=request, survey=(), survey_phase="wait", wait_until=t)
        if s.survey_phase == "still":
            if not self._controller_idle(context, s):
                return s
            name = s.survey[0][0]
            last = len(s.survey) == 1  # the views of a set are detected together, at its last
            request = CaptureRequest(s.capture.serial + 1, s.survey_fresh, (), name, target=True, detect=last)
            return dc.replace(s, capture=request, survey_phase="wait", wait_until=t, survey_fresh=False,
                              survey=s.survey[1:])
        # wait for this capture
        if self.GetInputPort("capture_done").Eval(context) != s.capture.serial:
            if t - s.wait_until > self._detection_timeout:
                raise PlanningError(f"observe target: no answer {self._detection_timeout:.1f} s after capture "
                                    f"{s.capture.name!r}")
            return s
        if not s.capture.detect:
            return dc.replace(s, survey_phase="move")
        seen: TargetSeen = self.GetInputPort("target").Eval(context)
        if seen.serial != s.capture.serial:
            raise PlanningError(f"observe target: capture {s.capture.name!r} has no target detection "
                                "(is the perception's target output connected?)")
        s = dc.replace(s, perception_s=s.perception_s + seen.time_s)
        if seen.observation is None:
            raise PlanningError(f"observe target: {seen.error}")
        obs = seen.observation
        if s.capture.name == "target_find":  # centred on what it saw now: the survey's views
            poses = target_poses((obs.x, obs.y), obs.yaw, height=self._target_height)
            # Side by side (both tilts of a side, then the next side): shorter moves between them.
            poses = tuple(poses[:1] + sorted(poses[1:], key=lambda p: (p[0].rsplit("side", 1)[-1], p[0])))
            tried = tuple(np.asarray(X) for _, X in poses)
            # The first view is the top view when the example stands within 1 cm of where it was
            # looked for: it stays, the top view is not taken again.
            again = math.dist((obs.x, obs.y), self._target_centre) > 0.01
            return dc.replace(s, survey=poses if again else poses[1:], survey_phase="move", survey_fresh=again,
                              target_tried=tried)
        if s.survey:
            return dc.replace(s, survey_phase="move")
        if obs.exact:
            w = time.perf_counter()
            centres = obs.cell_centres_T(obs.shape.cells)
            return self._target_seen(s, t, centres, obs.yaw, w, views=seen.n_views, observation=obs)
        if s.target_extra >= self._max_target_views:
            raise PlanningError(f"observe target: shape not decided after {seen.n_views} views "
                                f"({s.target_extra} planned): {obs.message}")
        from soma_drake.perception.target_views import next_target_view

        tried = list(s.target_tried)
        while True:
            plan = next_target_view(obs, seen.intrinsics, self._target_height, exclude=tried)
            if plan is None:
                raise PlanningError(f"observe target: shape not decided after {seen.n_views} views, and no "
                                    f"reachable view would settle it: {obs.message}")
            tried.append(plan[1])
            try:
                survey_joints(self.mm, RigidTransform(np.asarray(plan[1], float)), self._X_GC, s.end.q)
                break
            except PlanningError as e:
                log.info("planner: target view %s out of reach: %s", plan[0], e)
        return dc.replace(s, survey=(plan,), survey_phase="move", target_tried=tuple(tried),
                          target_extra=s.target_extra + 1)

    def _to_view(self, s: _State, label: str, X_TC, t: float, scene=None, then=None) -> _State:
        """Hands over a verified joint move putting the wrist camera at X_TC (the first IK
        solution reached without collision over `scene`, `_route`, in the order of
        `survey_joint_candidates`, `then` the joints the arm goes to next if known).
        PlanningError when none is."""
        X = RigidTransform(np.asarray(X_TC, float))
        goals = list(survey_joint_candidates(self.mm, X, self._X_GC, s.end.q, then))[:4]
        return self._route(s, goals, label, t, scene)

    def _route(self, s: _State, goals, label: str, t: float, scene=None, gripper=None, kind: str = "survey") -> _State:
        """Hands over verified joint moves to the first of `goals` (joint vectors) reached
        without collision over `scene` (piece -> X_TB; default: the blocks where the scenario
        put them): straight, or by way of the initial joints or of the overview pose (a
        straight joint move between far-apart wrist poses can fold the gripper into the
        forearm); `gripper` (opening, tilt) is set on the last leg (`MoveMotions.joint_move`);
        the moves are of `kind` ("survey", or "home" for the last go-home). PlanningError
        (the first failure) when none is."""
        from soma_drake.perception.views import overview_pose

        w = time.perf_counter()
        vias = [None] + [self.mm.q_home] * any(np.abs(np.asarray(q) - self.mm.q_home).max() > 1e-9 for q in goals)
        try:
            if self._X_GC is not None:  # no wrist camera (ground truth): no overview pose
                vias.append(survey_joints(self.mm, RigidTransform(overview_pose()), self._X_GC, self.mm.q_home))
        except PlanningError:
            pass
        first = None
        for q in goals:
            for via in vias:
                route = [q] if via is None else [via, q]
                motions = self._joint_moves(s.end, route, label, gripper, kind)
                try:
                    back = tuple(np.asarray(q_, float).copy() for q_ in reversed([s.end.q] + route[:-1]))
                    chain = (s.route_back + ((np.asarray(q, float).copy(), back),))[-_MAX_RETRACE:]
                    return self._hand_over(dc.replace(s, motion_s=s.motion_s + time.perf_counter() - w,
                                                      route_back=chain), motions, scene or {}, t)
                except PlanningError as e:
                    first = first or e
        if first is None:
            raise PlanningError(f"{label}: no joint goal to move to")
        raise first

    def _joint_moves(self, end: ArmEnd, route, label: str, gripper=None, kind: str = "survey") -> list:
        """Joint moves from `end` through the joints of `route` in turn ("(via)" on all but
        the last leg, which sets `gripper`, see `MoveMotions.joint_move`); not yet verified."""
        motions = []
        for k, q in enumerate(route):
            last = k == len(route) - 1
            motions.append(self.mm.joint_move(q, end, kind=kind, label=label + ("" if last else " (via)"),
                                              gripper=gripper if last else None))
            end = self.mm.end_of(motions[-1])
        return motions

    def _target_seen(self, s: _State, t: float, centres_T: np.ndarray, grid_yaw: float, wall0: float, *,
                     views: int, observation=None, note: str = "") -> _State:
        """The shape whose cell centres (table frame) lie on a grid of yaw `grid_yaw`, in the
        build area's axes (the grid turned by the nearest quarter turn onto them); the
        record of what was observed, with its match to the scenario's shape."""
        build_yaw = float(self.scenario.build_area[2])
        d = (grid_yaw - build_yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4  # grid vs build axes
        phi = build_yaw + d
        c, sn = math.cos(phi), math.sin(phi)
        R = np.array([[c, sn, 0.0], [-sn, c, 0.0], [0.0, 0.0, 1.0]])  # table -> build-aligned axes
        q = np.asarray(centres_T, float) @ R.T / self.unit
        q -= q.min(axis=0)  # cell centres from the lowest one, in units: integers on the grid
        k = np.rint(q)
        off_grid = float(np.abs(q - k).max())
        if off_grid > 0.25:
            raise PlanningError(f"observe target: the cells seen are off a unit grid by {off_grid:.2f} units")
        cells = (k - k.min(axis=0)).astype(int)
        try:
            shape = Shape("observed", tuple(map(tuple, cells.tolist())), self.pieces)
        except ShapeError as e:
            raise PlanningError(f"observe target: the cells seen are no target of the piece set: {e}") from None
        from soma_drake.core.solver import solve

        if not solve(shape, first=True).solvable:
            raise PlanningError(f"observe target: the pieces {', '.join(self.pieces.names)} cannot build the "
                                f"{len(shape.cells)} cells seen (no exact cover)")
        truth = set(self.shape.cells)
        same = set(shape.cells) == truth
        turns = next((k for k, img in enumerate(_quarter_turns(shape.cells)) if set(img) == truth), None)
        wall = time.perf_counter() - wall0
        info = {"source": "observed", "perception": self.perception, "cells": [list(c) for c in shape.cells],
                "extent": list(shape.extent), "matches_true_shape": turns is not None,
                "same_orientation": same, "quarter_turns_to_true": turns, "true_shape": self.shape.name,
                "views": int(views), "planned_views": int(s.target_extra), "captures": int(s.capture.serial),
                "observe_sim_time_s": round(t - s.t_mode, 6),
                "observe_wall_time_s": round(s.perception_s + s.motion_s + wall, 4),
                "off_grid_units": round(off_grid, 4)}
        if observation is not None:
            info.update({"seen": len(observation.cells), "inferred": len(observation.inferred),
                         "x": observation.x, "y": observation.y, "yaw": observation.yaw,
                         "message": observation.message})
        s = dc.replace(s, shape=shape, target=info, survey=None, survey_phase="", survey_fresh=False,
                       perception_s=s.perception_s + wall)
        if s.emitted:  # back to the initial joints, where the block survey starts from
            s = self._route(s, [self.mm.q_home], "target views done", t)
        verdict = "the scenario's shape" if turns is not None else f"NOT the scenario's {self.shape.name}"
        return self._go(s, "SURVEY_BLOCKS", t, f"target observed {note or f'in {views} views'}: "
                                               f"{len(shape.cells)} cells, {'x'.join(map(str, shape.extent))}, "
                                               f"{verdict}")

    # ---- SURVEY_BLOCKS ------------------------------------------------------------------
    def _survey(self, context, s: _State, t: float) -> _State:
        base = self.scenario.layout()
        if self.perception == "ground_truth":
            w = time.perf_counter()
            layout = self._loose_layout(self._truth(context), (), base)
            s = dc.replace(s, layout=layout, perception_s=s.perception_s + time.perf_counter() - w)
            return self._go(s, "PLAN", t, f"{len(layout.blocks)} blocks from the plant")
        # Depth: overview pose, then a close-up above every block seen (survey_blocks' sequence),
        # each reached by a verified joint move, captured once the arm has stopped.
        if s.survey is None:
            from soma_drake.perception.views import overview_pose
            s = dc.replace(s, survey=(("overview", overview_pose()),), survey_phase="move")
        if s.survey_phase == "move":
            name, X_TC = s.survey[0]
            scene = self._scene(context, s) if s.layout is not None else {}  # a fresh survey: the blocks as believed
            return self._to_view(dc.replace(s, survey_phase="still"), f"survey {name}", X_TC, t, scene)
        if s.survey_phase == "still":
            if not self._controller_idle(context, s):
                return s
            name = s.survey[0][0]
            fresh = name == "overview" or s.survey_fresh
            expected = tuple(p for p in self.pieces.names if p not in s.placed or p in s.wrong)
            request = CaptureRequest(s.capture.serial + 1, fresh, expected, name)
            return dc.replace(s, capture=request, survey_phase="wait", wait_until=t, survey_fresh=False)
        # wait for the detections of this capture
        if self.GetInputPort("capture_done").Eval(context) != s.capture.serial:
            if t - s.wait_until > self._detection_timeout:
                raise PlanningError(f"survey: no detections {self._detection_timeout:.1f} s after capture "
                                    f"{s.capture.name!r}")
            return s
        det: Detections = self.GetInputPort("detections").Eval(context)
        s = dc.replace(s, perception_s=s.perception_s + det.time_s)
        rest = s.survey[1:]
        if s.capture.name == "overview" and self._closeups:
            from soma_drake.perception.views import closeup_poses
            # With `relook` each block is looked at again before its pickup: close-ups only
            # where the overview is unsure, fused with the overview (information-weighted).
            unsure = tuple(closeup_poses(det, height=self._closeup_height, side_views_for_ambiguous=False,
                                         unsure_only=True)) if self._relook else None
            fuse = unsure is not None and len(unsure) < _MAX_UNSURE_CLOSEUPS
            rest = unsure if fuse else tuple(closeup_poses(det, height=self._closeup_height,
                                                           side_views_for_ambiguous=False))
            s = dc.replace(s, survey_fresh=not fuse)
        if rest:
            return dc.replace(s, survey=rest, survey_phase="move")
        if s.resurvey:
            return self._resurveyed(context, s, t, det)
        tilted = self._tilted_fits(det, set(self.pieces.names) - {b.piece for b in det.blocks})
        missing = sorted(set(self.pieces.names) - {b.piece for b in det.blocks} - set(tilted))
        if missing:
            raise PlanningError(f"survey: blocks {', '.join(missing)} not detected "
                                f"({'; '.join(i.message for i in det.issues) or 'no issue reported'})")
        layout = Layout(tuple(b.block_pose() for b in det.blocks), base.target_x, base.target_y, base.target_yaw,
                        base.unit)
        s = self._survey_done(context, dc.replace(s, layout=layout, survey_phase="done", detections=det,
                                                  tilted=tuple(tilted.items())), t)
        n_views = s.capture.serial - int((s.target or {}).get("captures", 0))  # the target's views not counted
        return self._go(s, "PLAN", t, f"{len(layout.blocks)} blocks detected in {n_views} view{'s' * (n_views != 1)}")

    def _survey_done(self, context, s: _State, t: float) -> _State:
        """Back to the initial joints, where the moves' transits are made from (a transit
        straight from a camera pose can fold the wrist into the forearm); it plays while the
        plan is made. With `relook` the arm stays at the camera pose: the look before the
        first pickup is a routed joint move from there, and a move made without a look goes
        home first (`_execute`)."""
        if self._relook:
            return dc.replace(s, at_view=True)
        return self._route(s, [self.mm.q_home], "survey done", t, self._scene(context, s))

    def _resurveyed(self, context, s: _State, t: float, det: Detections) -> _State:
        """The fresh survey of a depth recovery is in: the loose blocks where they lie now
        (over the build's footprint only a block the check saw out of place, detected on its
        own as its piece; anything else there is the build), the ones not seen again where
        they were; then RECOVER."""
        base = self.scenario.layout()
        intact = set(s.placed) - set(s.wrong)
        seen = {b.piece: b for b in det.blocks
                if b.piece not in intact and (b.piece in s.wrong or not self._in_build_area(
                    s, b.X_TB(self.pieces, self.unit), margin=0.0))}
        tilted = self._tilted_fits(det, (set(self.pieces.names) - intact) - set(seen))
        kept = [b for b in (s.layout.blocks if s.layout is not None else ())
                if b.piece not in seen and b.piece not in s.placed and b.piece not in tilted]
        layout = Layout(tuple(b.block_pose() for b in seen.values()) + tuple(kept), base.target_x, base.target_y,
                        base.target_yaw, base.unit)
        s = self._survey_done(context, dc.replace(s, layout=layout, survey_phase="done", detections=det,
                                                  tilted=tuple(tilted.items())), t)
        lying = f"; {', '.join(sorted(tilted))} lying tilted" if tilted else ""
        return self._go(s, "RECOVER", t, f"fresh survey: {', '.join(sorted(seen)) or 'no'} loose blocks seen{lying}")

    def _flat(self, piece: str, X_TB: np.ndarray) -> bool:
        """True when a block at X_TB lies flat (`table_pose` takes it)."""
        try:
            table_pose(self.pieces[piece], X_TB, self.unit)
            return True
        except PlanningError:
            return False

    def _tilted_fits(self, det: Detections, pieces) -> dict[str, np.ndarray]:
        """piece -> X_TB of the blocks among `pieces` that `det` saw lying tilted, with a
        6-DoF fit that settles the piece (`perception.tilted_pose`, status "ok")."""
        return {f.piece: np.asarray(f.X_TB, float) for f in det.tilted() if f.ok and f.piece in pieces}

    def _righting(self, s: _State, layout: Layout) -> tuple[tuple, Layout]:
        """The moves that right the blocks of `s.tilted` (`core.righting`: picked as they
        lean and put down on a face on free spots; where that cannot be (no body axis
        horizontal, a gripper that cannot tilt), pushed over, a "plow" move) and `layout`
        with the righted ones where they will lie (a pushed one is for a fresh look).
        PlanningError when a block can be neither righted nor pushed."""
        if not s.tilted:
            return (), layout
        from soma_drake.core.grasps import MovePlanner, Neighbours
        from soma_drake.core.layout import DEFAULT_REACH, target_footprint
        from soma_drake.core.regrasp import find_spots
        from soma_drake.core.righting import press_over, push_over, righting_move

        planner = MovePlanner(self.gripper, unit=self.unit, base=(DEFAULT_REACH.base_x, DEFAULT_REACH.base_y))
        index = {n: i for i, n in enumerate(self.pieces.names)}
        extent = self.target_shape(s).extent
        moves = []
        for p, X in s.tilted:
            others = [(index[b.piece], self.pieces[b.piece], b) for b in layout.blocks if b.piece != p]
            on_table = sum(1 << index[b.piece] for b in layout.blocks if b.piece != p)
            spot = find_spots(layout, extent, DEFAULT_REACH, 1, self.pieces)
            try:
                if not spot:
                    raise PlanningError(f"{p} lies tilted: no free spot on the table to put it down")
                m = righting_move(planner, self.pieces[p], X, spot[0], Neighbours(others, self.unit), on_table,
                                  self.gripper)
                layout = layout.with_block(m.release_pose)
            except PlanningError as e:  # no grasp as it leans: pressed or pushed over, then looked at again
                near = [(self.pieces[b.piece], b.X_TB(self.pieces[b.piece], self.unit))
                        for b in layout.blocks if b.piece != p]
                keep_out = [target_footprint(layout, extent, margin=self.unit / 2)]
                errors = [str(e)]
                # A press first (a push slides a block resting on a corner), unless one was
                # tried already and left it tilted: then the kind tried fewer times first.
                verbs = [_tip_verb(m) for m in s.made if m.kind == "plow" and m.piece == p]
                tries = [verbs.count("press"), verbs.count("push")]
                for tip in ((press_over, push_over) if tries[0] <= tries[1] else (push_over, press_over)):
                    try:
                        m = tip(self.pieces[p], X, self.unit, self.gripper, near, keep_out)
                        break
                    except PlanningError as e2:
                        errors.append(str(e2))
                else:
                    raise PlanningError("; ".join(errors)) from None
            moves.append(m)
        return tuple(moves), layout

    # ---- EXECUTE ------------------------------------------------------------------------
    def _execute(self, context, s: _State, t: float) -> _State:
        if s.current is not None:  # handed over: wait for it to play, then look
            if self._controller_idle(context, s):
                return self._go(s, "VERIFY", t, f"move {len(s.made)} ({s.current.kind} {s.current.piece})",
                                wait_until=t + self._settle)
            return s
        if not s.queue:
            bad = self._misplaced(s, self._scene(context, s))
            if bad is not None:
                return self._go(s, "RECOVER", t, f"final look: {bad.describe()}", error=bad.describe())
            if self.perception == "depth" and s.final_phase != "done" and s.placed:
                return self._go(s, "VERIFY", t, "final look at the whole build", final_phase="", current=None)
            s = self._home(context, s, t)
            return self._go(s, "DONE", t, f"{len(s.placed)} blocks placed")
        move = s.queue[0]
        scene = self._scene(context, s)
        bad = self._misplaced(s, scene)
        if bad is not None:  # a look at the build before every move: is everything still in place?
            return self._go(s, "RECOVER", t, f"before move {len(s.made) + 1}: {bad.describe()}", error=bad.describe())
        if move.kind == "plow":  # no grasp: the push touches the block, checked over the others
            s = self._leave_view(s, t, scene)
            w = time.perf_counter()
            motion = self.mm.plow(len(s.made), move, s.end, scene)
            s = dc.replace(s, motion_s=s.motion_s + time.perf_counter() - w)
            s = self._hand_over(s, [motion], scene, t, without=(move.piece,))
            return dc.replace(s, current=move, queue=s.queue[1:], made=s.made + (move,))
        if self._relook and s.looked != len(s.made) and move.piece not in dict(s.located) \
                and not self._in_build_area(s, self._pickup_X_TB(move)):
            return self._look(context, s, t, move, scene)
        # Is the block where this move's pickup expects it?
        X_now = scene.get(move.piece)
        X_exp = self._pickup_X_TB(move)
        if X_now is not None:
            chk = check_placement(self.pieces[move.piece], X_exp, X_now, self._centres[move.piece], unit=self.unit,
                                  position_tolerance=self._pickup_tol[0], angle_tolerance=self._pickup_tol[1])
            if not chk.ok:
                return self._go(s, "RECOVER", t, f"before move {len(s.made) + 1}: {chk.describe().replace('planned', 'expected')}",
                                error=chk.describe().replace('planned', 'expected'))
        s = self._leave_view(s, t, scene)
        w = time.perf_counter()
        index = len(s.made)
        motion = self.mm.move(index, move, s.end, scene)
        s = dc.replace(s, motion_s=s.motion_s + time.perf_counter() - w)
        s = self._hand_over(s, [motion], scene, t)
        return dc.replace(s, current=move, queue=s.queue[1:], made=s.made + (move,))

    def _leave_view(self, s: _State, t: float, scene, label: str = "survey done", kind: str = "survey",
                    gripper=None) -> _State:
        """From a camera pose (`at_view`: the survey's last, or a close-up look): a routed move
        home first, where the moves' transits start from (see `_survey_done`). Where every
        route home would fold the wrist into the forearm (the 1-DOF gripper's close-up
        poses), the arm retraces the routed joint moves that brought it (verified again over
        the scene now), one at a time, trying the way home again from where each started,
        until it is home. (`label`, `kind`, `gripper`: of the moves home, see `_route`.)"""
        if not s.at_view:
            return s
        s = dc.replace(s, at_view=False)
        chain = s.route_back
        while True:
            try:
                return self._route(s, [self.mm.q_home], label, t, scene, gripper, kind)
            except PlanningError as e:
                if not chain or np.abs(chain[-1][0] - np.asarray(s.end.q, float)).max() > 1e-6:
                    raise  # nothing to retrace from here: the last routed move did not end here
                log.info("planner: no route home (%s): the way the arm came, back", e)
            (_, back), chain = chain[-1], chain[:-1]
            w = time.perf_counter()
            motions = self._joint_moves(s.end, back, "back from the view", kind=kind)
            s = self._hand_over(dc.replace(s, motion_s=s.motion_s + time.perf_counter() - w, route_back=chain),
                                motions, scene, t)
            if np.abs(np.asarray(s.end.q, float) - self.mm.q_home).max() < 1e-6:
                return s

    def _in_build_area(self, s: _State, X_TB: np.ndarray, margin: float | None = None) -> bool:
        """True when a block at X_TB lies over the target's footprint grown by `margin`
        (default one unit)."""
        lay = self.scenario.layout()
        shape = self.target_shape(s)
        X_TS = lay.X_TS(shape.extent)
        p = np.linalg.inv(X_TS) @ np.append(np.asarray(X_TB, float)[:3, 3], 1.0)
        ex, ey = shape.extent[0] * self.unit, shape.extent[1] * self.unit
        m = self.unit if margin is None else margin
        return -m <= p[0] <= ex + m and -m <= p[1] <= ey + m

    def _look(self, context, s: _State, t: float, move: Move, scene) -> _State:
        """Depth, with `relook`: before a pickup from the table, the arm stops above the block
        (a verified joint move to `MoveMotions.look_joints`: the block's centre on the wrist
        camera's axis from the close-up height), the wrist camera takes a fresh view, and the
        block's pose seen there replaces the survey's; EXECUTE then goes on with it."""
        if s.look_phase == "":
            w = time.perf_counter()
            try:
                q = self.mm.look_joints(move, s.end, scene, self._X_GC, self._closeup_height)
            except PlanningError:  # the camera leans too much: a close-up pose, then home before the move
                from soma_drake.perception.views import look_at_pose

                X = self._pickup_X_TB(move)
                c = X[:3, :3] @ self._centres[move.piece] + X[:3, 3]
                s = dc.replace(s, motion_s=s.motion_s + time.perf_counter() - w, look_phase="still")
                return dc.replace(self._to_view(s, f"look {move.piece}", look_at_pose([c[0], c[1], 0.0],
                                                                                      self._closeup_height), t, scene),
                                  at_view=True)
            s = dc.replace(s, motion_s=s.motion_s + time.perf_counter() - w, look_phase="still", at_view=False)
            return self._route(s, [q], f"look {move.piece}", t, scene, gripper=self.mm.pickup_gripper(move, scene))
        if s.look_phase == "still":
            if not self._controller_idle(context, s):
                return s
            request = CaptureRequest(s.capture.serial + 1, True, (), f"look {move.piece}")
            return dc.replace(s, capture=request, look_phase="wait", wait_until=t)
        if self.GetInputPort("capture_done").Eval(context) != s.capture.serial:
            if t - s.wait_until > self._detection_timeout:
                raise PlanningError(f"look at {move.piece}: no detections {self._detection_timeout:.1f} s after "
                                    "the capture")
            return s
        det: Detections = self.GetInputPort("detections").Eval(context)
        found = [b for b in det.blocks if b.piece == move.piece]
        s = dc.replace(s, perception_s=s.perception_s + det.time_s, looked=len(s.made), look_phase="")
        if found:
            b = found[0]
            held = next((x for x in s.layout.blocks if x.piece == move.piece), None)
            kept = self._seen_alike(move.piece, held, b.block_pose())
            if kept is not None:
                s = dc.replace(s, layout=s.layout.with_block(kept))
                return self._execute(context, s, t)
            if b.ambiguous and held is not None and math.hypot(b.x - held.x, b.y - held.y) < self.unit:
                # A view from above cannot tell the orientation (a block standing on its side)
                # and sees it where it was believed: the pose believed (where the survey saw it,
                # or a confirmed move put it) is kept.
                return self._execute(context, s, t)
            s = dc.replace(s, layout=s.layout.with_block(b.block_pose()))
            return self._execute(context, s, t)
        tilted = self._tilted_fits(det, {move.piece})
        if tilted:  # knocked over or leaning: righted, then the rest re-planned
            err = f"{move.piece} lies tilted where the look before its pickup saw it"
            s = dc.replace(s, layout=Layout(tuple(b for b in s.layout.blocks if b.piece != move.piece),
                                            s.layout.target_x, s.layout.target_y, s.layout.target_yaw, s.layout.unit),
                           tilted=tuple(tilted.items()))
            return self._go(s, "RECOVER", t, err, error=err)
        err = f"{move.piece} not seen by the look before its pickup"  # moved away: a fresh survey finds it
        return self._go(s, "RECOVER", t, err, error=err, wrong=(move.piece,))

    def _seen_alike(self, piece: str, believed: BlockPose | None, seen: BlockPose) -> BlockPose | None:
        """The believed pose, moved onto what a view from above saw, when the pose seen is
        another one that looks the same from above (`core.poses.same_from_above`: a flat T
        turned over, an L standing on its long leg under one or the other of its two tops) and
        turned from it by more than 45 deg: the view cannot tell them apart, and the belief
        (where the survey saw it or a move put it) stands; else None (the pose seen is taken)."""
        if believed is None:
            return None
        P = self.pieces[piece]
        X_b, X_s = believed.X_TB(P, self.unit), seen.X_TB(P, self.unit)
        if pose_error(X_b, X_s)[1] < math.radians(45.0):
            return None
        X = same_from_above(P, X_b, X_s, self.unit)
        if X is None:
            return None
        kept = table_pose(P, X, self.unit)
        log.info("planner: %s seen as label %d, yaw %.1f deg, alike from above to the pose believed (label %d): "
                 "the belief stands, moved %.1f mm", piece, seen.label, math.degrees(seen.yaw), believed.label,
                 1e3 * float(np.linalg.norm(X[:2, 3] - X_b[:2, 3])))
        return dc.replace(kept, ambiguous=believed.ambiguous)

    def _misplaced(self, s: _State, scene) -> PlacementCheck | None:
        """The first placed block off its planned pose by more than the tolerance, or None."""
        if not s.placed:
            return None
        place = planned_placements(s.plan)
        for p in s.placed:
            chk = check_placement(self.pieces[p], place[p].release_X_TB, scene[p], self._centres[p], unit=self.unit,
                                  position_tolerance=self._tol[0], angle_tolerance=self._tol[1])
            if not chk.ok:
                return chk
        return None

    def _pickup_X_TB(self, move: Move) -> np.ndarray:
        """Where the block must lie for the move's pickup: X_TG * Trans(finger_offset) *
        Ry(pickup_tilt) * X_PB (the block held rigidly in the pad frame, `core.plan.Move`)."""
        c, sn = math.cos(move.pickup_tilt), math.sin(move.pickup_tilt)
        X_GP = np.array([[c, 0, sn, self.gripper.finger_offset], [0, 1, 0, 0], [-sn, 0, c, 0], [0, 0, 0, 1.0]])
        return np.asarray(move.pickup_X_TG, float) @ X_GP @ np.asarray(move.X_PB, float)

    # ---- VERIFY -------------------------------------------------------------------------
    def _verify(self, context, s: _State, t: float) -> _State:
        if t < s.wait_until:
            return s
        move = s.current
        if self.perception == "depth" and move is None:
            return self._final_look(context, s, t)
        if move.kind == "plow":  # where the block fell is for a fresh survey
            s = dc.replace(s, current=None, located=tuple((p, X) for p, X in s.located if p != move.piece))
            if s.plan is None:
                return self._go(s, "SURVEY_BLOCKS", t, f"{move.piece} pushed over: a fresh survey", survey=None,
                                survey_phase="")
            err = f"{move.piece} {_TIPPED}"
            return self._go(s, "RECOVER", t, err, error=err, wrong=(move.piece,), tipped=move.piece)
        if self.perception == "depth":
            return self._verify_by_view(context, s, t, move)
        w = time.perf_counter()
        X = self._truth(context)[move.piece]
        chk = check_placement(self.pieces[move.piece], move.release_X_TB, X, self._centres[move.piece], unit=self.unit,
                              position_tolerance=self._tol[0], angle_tolerance=self._tol[1])
        s = dc.replace(s, perception_s=s.perception_s + time.perf_counter() - w, current=None)
        s = self._placed(s, move, confirmed=chk.ok)
        if chk.ok:
            return self._go(s, "EXECUTE", t, f"{move.piece} within {1e3 * chk.position_error:.2f} mm / "
                                             f"{math.degrees(chk.angle_error):.2f} deg")
        return self._go(s, "RECOVER", t, f"after move {len(s.made)}: {chk.describe()}", error=chk.describe())

    def _placed(self, s: _State, move: Move, *, confirmed: bool) -> _State:
        """The state after `move` played: a placed block joins the build (a wrong one too, so
        that the recovery finds it there); a block put down on a table spot is loose there
        once confirmed."""
        placed = s.placed + ((move.piece,) if move.kind == "place" and move.piece not in s.placed else ())
        layout = s.layout
        if confirmed and move.release_pose is not None and layout is not None:
            layout = layout.with_block(move.release_pose)
        located = tuple((p, X) for p, X in s.located if p != move.piece)  # moved: where the move put it
        return dc.replace(s, placed=placed, layout=layout, located=located)

    def _believed(self, s: _State, move: Move) -> dict[str, np.ndarray]:
        """piece -> X_TB of the blocks that should stand in the build (and the one the
        move just put down), as the plan placed them."""
        place = planned_placements(s.plan)
        located = dict(s.located)
        out = {p: located[p] if p in located else np.asarray(place[p].release_X_TB, float)
               for p in s.placed if p != move.piece}
        out[move.piece] = np.asarray(move.release_X_TB, float)
        return out

    def _verify_by_view(self, context, s: _State, t: float, move: Move) -> _State:
        """Depth VERIFY: a build check of a wrist view (see the module docstring)."""
        if s.check_phase in ("", "still"):
            if s.check_phase == "still" and not self._controller_idle(context, s):
                return s
            request = CaptureRequest(s.capture.serial + 1, True, (), f"check {move.piece}")
            return dc.replace(s, capture=request, check_phase="wait" if s.check_phase == "" else "wait_again",
                              wait_until=t)
        if self.GetInputPort("capture_done").Eval(context) != s.capture.serial:
            if t - s.wait_until > self._detection_timeout:
                raise PlanningError(f"check of {move.piece}: no wrist view {self._detection_timeout:.1f} s after "
                                    "the capture")
            return s
        from soma_drake.perception.build_check import check_build

        w = time.perf_counter()
        views = self.GetInputPort("views").Eval(context)
        believed = self._believed(s, move)
        loose = {b.piece: b.X_TB(self.pieces[b.piece], self.unit) for b in (s.layout.blocks if s.layout else ())
                 if b.piece not in believed}
        chk = check_build(views[-1], self.pieces, believed, self.unit, context=loose) if views else None
        dt = time.perf_counter() - w
        verdict = chk.verdict(move.piece) if chk is not None else "unseen"
        s = dc.replace(s, perception_s=s.perception_s + dt)
        if verdict == "unseen" and s.check_phase == "wait":
            # Hidden from where the move ended (under the fingers): look from above it.
            from soma_drake.perception.views import look_at_pose
            p = np.asarray(move.release_X_TB, float)[:3, 3]
            X_TC = look_at_pose([p[0], p[1], 0.0], self._closeup_height)
            return self._to_view(dc.replace(s, check_phase="still"), f"check {move.piece}", X_TC, t,
                                 self._scene(context, s))
        record = {"t": round(t, 4), "piece": move.piece, "verdict": verdict,
                  "blocks": [dc.asdict(b) for b in chk.blocks] if chk is not None else [],
                  "regions": list(chk.regions) if chk is not None else [], "time_ms": 1e3 * dt}
        wrong = any(b.verdict == "wrong" for b in chk.blocks) if chk is not None else False
        s = dc.replace(s, check_phase="", checks=s.checks + (record,), current=None)
        s = self._placed(s, move, confirmed=not wrong)
        judged = self._judge(s, t, chk, views[-1] if views else None, believed, loose, record,
                             f"after move {len(s.made)}")
        if judged is not None:
            return judged
        seen = next(b for b in chk.blocks if b.piece == move.piece).visible_px if chk is not None else 0
        note = (f"{move.piece} as planned in the wrist view ({seen} px)" if verdict == "ok" else
                f"{move.piece} not seen by the wrist view: unconfirmed")
        return self._go(s, "EXECUTE", t, note)

    def _judge(self, s: _State, t: float, chk, view, believed: dict, loose: dict, record: dict,
               when: str) -> _State | None:
        """What a build check's `wrong` blocks mean: each is located in the view; found
        within the tolerance, the loop goes on believing it there (EXECUTE); found off by
        more, RECOVER takes it where it lies; not explained by a fit, RECOVER starts with a
        fresh survey. None when the check saw nothing wrong."""
        wrong = tuple(b.piece for b in sorted(chk.blocks, key=lambda b: -b.against_px)
                      if b.verdict == "wrong") if chk is not None else ()
        if not wrong:
            return None
        w = time.perf_counter()
        found, fits = self._locate(view, believed, loose, wrong)
        record["located"] = fits
        s = dc.replace(s, perception_s=s.perception_s + time.perf_counter() - w,
                       located=tuple((p, X) for p, X in s.located if p not in found) + tuple(found.items()))
        wrong = tuple(p for p in wrong if p not in found)
        if wrong:
            err = f"{wrong[0]} out of place in the wrist view ({chk.describe()})"
            return self._go(s, "RECOVER", t, f"{when}: {err}", error=err, wrong=wrong)
        place = planned_placements(s.plan)
        for p, X in found.items():
            off = check_placement(self.pieces[p], place[p].release_X_TB, X, self._centres[p], unit=self.unit,
                                  position_tolerance=self._tol[0], angle_tolerance=self._tol[1])
            if not off.ok:
                err = f"{off.describe()} (located in the wrist view)"
                return self._go(s, "RECOVER", t, f"{when}: {err}", error=err)
        return self._go(s, "EXECUTE", t, f"{', '.join(found)} located in the wrist view within the tolerance")

    def _final_look(self, context, s: _State, t: float) -> _State:
        """Depth, before DONE: a wrist view from above the whole build, checked like a
        placement (a block moved after its own check, or one its check could not see, is
        found here)."""
        if s.final_phase == "":
            from soma_drake.perception.views import look_at_pose

            shape = self.target_shape(s)
            X_TS = self.scenario.layout().X_TS(shape.extent)
            c = X_TS[:3, :3] @ (np.array([shape.extent[0], shape.extent[1], 0.0]) * self.unit / 2) + X_TS[:3, 3]
            X_TC = look_at_pose([c[0], c[1], 0.0], self._closeup_height)
            return self._to_view(dc.replace(s, final_phase="still"), "final look", X_TC, t, self._scene(context, s),
                                 then=self.mm.q_home)
        if s.final_phase == "still":
            if not self._controller_idle(context, s):
                return s
            request = CaptureRequest(s.capture.serial + 1, True, (), "final look")
            return dc.replace(s, capture=request, final_phase="wait", wait_until=t)
        if self.GetInputPort("capture_done").Eval(context) != s.capture.serial:
            if t - s.wait_until > self._detection_timeout:
                raise PlanningError(f"final look: no wrist view {self._detection_timeout:.1f} s after the capture")
            return s
        from soma_drake.perception.build_check import check_build

        w = time.perf_counter()
        views = self.GetInputPort("views").Eval(context)
        scene = self._scene(context, s)
        believed = {p: scene[p] for p in s.placed}
        loose = {p: X for p, X in scene.items() if p not in believed}
        chk = check_build(views[-1], self.pieces, believed, self.unit, context=loose) if views else None
        dt = time.perf_counter() - w
        record = {"t": round(t, 4), "piece": "", "verdict": "ok" if chk is not None and chk.ok else "wrong",
                  "blocks": [dc.asdict(b) for b in chk.blocks] if chk is not None else [],
                  "regions": list(chk.regions) if chk is not None else [], "time_ms": 1e3 * dt}
        s = dc.replace(s, perception_s=s.perception_s + dt, checks=s.checks + (record,), final_phase="done")
        judged = self._judge(s, t, chk, views[-1] if views else None, believed, loose, record, "final look")
        if judged is not None:
            return judged
        seen = {b.verdict for b in chk.blocks} if chk is not None else {"unseen"}
        return self._go(s, "EXECUTE", t, "final look: the build as planned" +
                        (" (some blocks unseen)" if "unseen" in seen else ""))

    def _locate(self, view, believed: dict, loose: dict, wrong: tuple) -> tuple[dict, list]:
        """Fits each block a build check saw out of place in `view` (most evidence first,
        each fit kept for the next); a fit counts when the check, run again with it, finds
        the block in place there. A block the check finds in place where it was believed,
        once the ones before it are located (its "wrong" was a moved neighbour's pixels),
        counts as located there. Returns (piece -> X_TB located, the fits for the record)."""
        from soma_drake.perception.build_check import check_build
        from soma_drake.perception.build_locate import WIDE_LOCATE, locate_block

        found, fits, believed = {}, [], dict(believed)
        for p in wrong:
            if found and check_build(view, self.pieces, believed, self.unit, context=loose).verdict(p) == "ok":
                fits.append({"piece": p, "offset": [0.0, 0.0, 0.0], "in_place_once_others_located": True,
                             "explains_view": True})
                found[p] = believed[p]
                continue
            for config in (None, WIDE_LOCATE):  # 8 mm / 4 deg about the belief, then 25 mm / 20 deg
                fit = locate_block(view, self.pieces, {**loose, **believed}, p, self.unit, config)
                again = check_build(view, self.pieces, {**believed, p: fit.X_TB}, self.unit, context=loose)
                ok = fit.improved and again.verdict(p) == "ok"
                if ok:
                    break
            fits.append({"piece": p, "offset": list(fit.offset), "observable": list(fit.observable),
                         "cost_believed": fit.cost_believed, "cost": fit.cost, "explains_view": ok,
                         "wide": config is not None})
            if ok:
                found[p] = fit.X_TB
                believed[p] = fit.X_TB
        return found, fits

    # ---- RECOVER ------------------------------------------------------------------------
    def _recover(self, context, s: _State, t: float) -> _State:
        if self.perception == "depth" and s.wrong and not s.resurvey:
            # A fresh survey first: where are the blocks the check saw out of place? (A block
            # a look before its pickup found moved is already where that look saw it.)
            return self._go(s, "SURVEY_BLOCKS", t, "recovery: a fresh survey of the table", resurvey=True,
                            survey=None, survey_phase="")
        if self.perception == "depth":
            found = {b.piece for b in s.layout.blocks} if s.layout is not None else set()
            lost = [p for p in s.wrong if p not in found and p not in dict(s.tilted)]
            if lost:
                raise PlanningError(f"recovery: {', '.join(lost)} out of place in the build (wrist view) and not "
                                    "found on the table; depth cannot tell a block inside the build from its "
                                    "neighbours")
            # The blocks seen out of place are loose now, where the fresh survey found them.
            s = dc.replace(s, placed=tuple(p for p in s.placed if p not in s.wrong))
        w0 = time.perf_counter()
        scene = self._scene(context, s)
        plan = s.plan
        # Placed: the pieces the loop put into the build; loose: the others, where they lie.
        placed_now = {p: scene[p] for p in s.placed}
        if self.perception == "ground_truth":  # the plant's blocks that no longer lie flat
            s = dc.replace(s, tilted=tuple((p, X) for p, X in scene.items()
                                           if p not in placed_now and not self._flat(p, X)))
        tilted = dict(s.tilted)
        counts = dict(s.attempts)
        culprit = s.error.split(" ", 1)[0] if s.error else ""
        # A block a tip move has laid flat is progress, not another failed recovery.
        if not (s.tipped == culprit and culprit not in tilted):
            counts[culprit] = counts.get(culprit, 0) + 1
        s = dc.replace(s, tipped="")
        if counts.get(culprit, 0) > self._max_recoveries:
            raise PlanningError(f"recovery: {culprit} still wrong after {self._max_recoveries} recoveries ({s.error})")
        loose = self._loose_layout({p: X for p, X in scene.items() if p not in placed_now and p not in tilted}, (),
                                   s.layout or plan.layout)
        righting, loose = self._righting(s, loose)  # tilted blocks: first put down flat
        if any(m.kind == "plow" for m in righting):  # pushed over first; re-planned after a fresh survey
            action = "; ".join(f"{_tip_verb(m)} {m.piece} over (lying tilted)" for m in righting if m.kind == "plow")
            info = {"t": round(t, 4), "detected": s.error, "action": action, "replaced": [], "taken_out": [],
                    "righted": list(tilted), "tilt_deg": _tilts(tilted), "moves": len(righting),
                    "planning_ms": 1e3 * (time.perf_counter() - w0)}
            s = dc.replace(s, queue=righting, n_planned=len(s.made) + len(righting), recoveries=s.recoveries + (info,),
                           attempts=tuple(counts.items()), error="", resurvey=False, wrong=(),
                           located=s.located + s.tilted, tilted=(), final_phase="")
            return self._go(s, "EXECUTE", t, action)
        rec = replan_from_partial(plan, placed_now, loose, self._centres, position_tolerance=self._tol[0],
                                  angle_tolerance=self._tol[1])
        dt = time.perf_counter() - w0
        placed = tuple(p for p in s.placed if p in rec.kept)
        located = s.located
        if self.perception == "depth":  # blocks still in the build, to be taken out: where they are believed
            located = tuple((p, X) for p, X in s.located if p in placed) + tuple(
                (p, scene[p]) for p in s.placed if p not in rec.kept) + s.tilted
        action = (f"right {', '.join(tilted)} (put down on a face); " if tilted else "") + rec.describe()
        info = {"t": round(t, 4), "detected": s.error, "action": action, "replaced": list(rec.replaced),
                "taken_out": list(rec.taken_out), "moved_first": list(rec.moved_first), "righted": list(tilted),
                "tilt_deg": _tilts(tilted),
                "moves": len(righting) + len(rec.moves),
                "planning_ms": 1e3 * dt}
        queue = righting + rec.moves
        s = dc.replace(s, queue=queue, placed=placed, n_planned=len(s.made) + len(queue),
                       recoveries=s.recoveries + (info,), attempts=tuple(counts.items()), error="",
                       planning_s=s.planning_s + dt, resurvey=False, wrong=(), located=located, final_phase="",
                       tilted=())
        return self._go(s, "EXECUTE", t, action)


def _tilts(tilted: dict[str, np.ndarray]) -> dict[str, float]:
    """piece -> how far (deg) each block seen lying tilted is from flat, as perceived: the
    record says how far over a block was before a tip move, and after it at the next one."""
    return {p: round(math.degrees(tilt_from_flat(X)), 1) for p, X in tilted.items()}


def _tip_verb(move: Move) -> str:
    """"press" for a tip move that comes down on the block (`core.righting.press_over`),
    "push" for one that pushes it sideways (`push_over`)."""
    d = np.asarray(move.release_X_TG, float)[:3, 3] - np.asarray(move.pickup_X_TG, float)[:3, 3]
    return "press" if math.hypot(d[0], d[1]) < abs(d[2]) else "push"


def _quarter_turns(cells) -> list[list[tuple]]:
    """The cells turned by 0..3 quarter turns about z, each moved back to the origin."""
    c = np.asarray(cells, dtype=int)
    out = []
    for _ in range(4):
        out.append([tuple(v) for v in (c - c.min(axis=0)).tolist()])
        c = np.column_stack([-c[:, 1], c[:, 0], c[:, 2]])
    return out


def block_body_indices(plant, pieces, prefix: str = "block") -> dict[str, int]:
    """piece -> body index of its block (`block_<piece>`; `target_<piece>`: the example
    assembly's mock-up) in the station plant."""
    from soma_drake.models.blocks import block_body

    out = {}
    for p in pieces:
        instance = plant.GetModelInstanceByName(f"{prefix}_{p.name}")
        out[p.name] = int(block_body(plant, instance).index())
    return out


__all__ = ["STATES", "PERCEPTION_MODES", "TARGET_MODES", "MoveCommand", "PlannerStatus", "PlannerSystem", "block_body_indices"]
