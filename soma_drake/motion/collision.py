"""Collision-checked verification of timed motions against the scene as it is (issue 9 §4).

`MotionChecker(add_models)` builds a `RobotDiagram` with `RobotDiagramBuilder` from a
callback that adds the station's models to a plant (the station passes
`functools.partial(add_station_models, scenario=...)`; the motion layer never imports the
station) and a Drake `SceneGraphCollisionChecker` on it, the robot being the arm and the
gripper. The checker's context carries its collision filters (adjacent arm links and the
URDF's filter groups, the gripper's own parts, environment against environment); on it
`check(motions)` replays the motions in order, keeping the scene as it is at each point:

* loose blocks lie at their table poses, placed blocks where earlier motions released them
  (each block's pose is a free-body position of the plant, set per motion);
* during an `Attachment` the held block moves with the grasp frame G at X_GB, turned with
  the fingertip tilt about the pad axis (x_G = finger_offset) by tilt(t) - tilt(t0); its
  pose is set from forward kinematics at every sample (weld-less), and a transient filter
  declaration lets it collide with the rest of the environment;
* every sample runs one `ComputeSignedDistancePairwiseClosestPoints` on the context's
  QueryObject, and each pair is judged by geometry (see `VerifyConfig` for the intended
  contacts: pads on the grasped block, the held block sliding vertically into or out of
  its resting pose); all other pairs must keep `clearance`. While the pads grip, each
  finger is opened by its pad's penetration (a squeezing command stops at the block's
  faces), so the fingers' outer faces are judged where the real fingers would be.

Each motion is also checked for a grasp where the block is not (`grasp_tolerance`), arm
joints outside their limits, and a start away from where the previous motion ended.

Sampling bound (conservative advancement): turning joint i by dq_i moves any point
downstream of it by at most |dq_i| R_i, R_i the point's distance from the joint's axis; the
fingers add |d opening| / 2 and the fingertip tilt |d tilt| rho_tilt (pads and held block
about the pad axis). R_i is measured at a sample from bounding spheres of the moving bodies
and the held block, and inflated by the sweep since that sample plus influence_distance (no
step sweeps more, and a point's distance from an axis grows by at most the sweep). Summed on
a fine grid (`grid_step`, refined until one grid step sweeps less than `sweep_tolerance`
under the configuration-free chain bound) this is the sweep S(t). From a sample with margin
m (smallest distance minus requirement over the judged pairs, halved where both sides move),
the next sample is the last grid time with S(t') - S(t) <= m + sweep_tolerance: between
samples no pair loses more than its margin plus sweep_tolerance, so no violation deeper
than sweep_tolerance can be skipped (to second order in the grid step). Inside a violation
the step grows with its depth and the deepest sample is then refined on the grid.
"""

from __future__ import annotations

import dataclasses as dc
import logging
import math
import time
from typing import Callable, Sequence

import numpy as np
from pydrake.common import Parallelism
from pydrake.geometry import Box, Capsule, CollisionFilterDeclaration, Cylinder, Ellipsoid, GeometrySet, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex, PrismaticJoint, RevoluteJoint
from pydrake.planning import RobotDiagramBuilder, SceneGraphCollisionChecker

from soma_drake.errors import ConfigError
from soma_drake.motion.timed_motion import Attachment, TimedMotion, turned_X_GB
from soma_drake.motion.verify_config import VerifyConfig
from soma_drake.motion.verify_report import Clearance, CollisionError, Failure, MotionCheck, VerifyReport, gap_text

log = logging.getLogger(__name__)

#: Phases in which the pads may touch the block of an adjacent attachment.
GRIP_PHASES = ("close", "open", "grasp", "release", "hold")
#: Local name of the pad geometry of each finger (soma_drake.models.grippers).
PAD_GEOMETRY = "pad"
#: Gap (m) the gripping pads are given to the faces of the block they hold, and the held block
#: to what it rests on: exactly touching boxes are a degenerate case of Drake's signed distance
#: (FCL's GJK and the box-box gradient both fail on it); 1 um is far below every tolerance here.
TOUCH_GAP = 1e-6


def _angle(R: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))


def _ry(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    X = np.eye(4)
    X[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    return X


def _shape_radius(shape) -> float:
    """Radius of a sphere about the geometry frame's origin that holds the shape."""
    if isinstance(shape, Box):
        return 0.5 * math.sqrt(shape.width() ** 2 + shape.depth() ** 2 + shape.height() ** 2)
    if isinstance(shape, Cylinder):
        return math.hypot(shape.radius(), shape.length() / 2)
    if isinstance(shape, Sphere):
        return shape.radius()
    if isinstance(shape, Capsule):
        return shape.radius() + shape.length() / 2
    if isinstance(shape, Ellipsoid):
        return max(shape.a(), shape.b(), shape.c())
    raise ConfigError(f"collision checker: no bounding radius for a {type(shape).__name__} geometry")


@dc.dataclass(frozen=True)
class _Geom:
    name: str  # "model::body (geometry)"
    kind: str  # "robot", "block" or "static"
    owner: str  # block model name for "block"
    side: int  # +1 left finger, -1 right finger, 0 otherwise
    pad: bool


@dc.dataclass
class _Held:
    """An attachment prepared for one motion."""

    a: Attachment
    body: object
    window: tuple[float, float]  # when the pads may touch it
    rests: tuple[np.ndarray, ...]  # X_WB at the grasp and at the release
    X_GB0: np.ndarray
    tilt0: float
    sphere: tuple = ()  # bounding sphere of the block (centre in its frame, radius)


class MotionChecker:
    """Verifies timed motions of the arm and gripper against the scene (module docstring)."""

    def __init__(self, add_models: Callable[[MultibodyPlant], dict], *, config: VerifyConfig | None = None,
                 arm: str | None = None, gripper: str = "gripper"):
        self.config = config or VerifyConfig()
        c = self.config
        if not (c.clearance >= 0 and c.contact_tolerance >= 0 and c.influence_distance > c.clearance
                and c.sweep_tolerance > 0 and c.grid_step > 0 and c.max_step > 0):
            raise ConfigError(f"verify config {c}: need clearance >= 0, influence_distance > clearance, "
                              "positive sweep_tolerance, grid_step and max_step")
        builder = RobotDiagramBuilder(time_step=0.0)
        instances = add_models(builder.plant())
        if arm is None:  # the arm add_models reports (the station's: the scenario's `arm`)
            index = instances.get("arm") if isinstance(instances, dict) else None
            if index is None:
                raise ConfigError("collision checker: name the arm model (`arm`), or let add_models return "
                                  "it under 'arm'")
            arm = builder.plant().GetModelInstanceName(index)
        model = builder.Build()
        plant = model.plant()
        for name in (arm, gripper):
            if not plant.HasModelInstanceNamed(name):
                raise ConfigError(f"collision checker: the plant has no model named {name!r}")
        self._arm = plant.GetModelInstanceByName(arm)
        self._gripper = plant.GetModelInstanceByName(gripper)
        self.checker = SceneGraphCollisionChecker(
            model=model, robot_model_instances=[self._arm, self._gripper], edge_step_size=0.01,
            env_collision_padding=0.0, self_collision_padding=0.0,
            implicit_context_parallelism=Parallelism(False))
        self.model = self.checker.model()
        self.plant = self.model.plant()
        self._sg = self.model.scene_graph()
        self._ctx = self.checker.MakeStandaloneModelContext()
        self._pc = self._ctx.plant_context()
        self._sgc = self._ctx.scene_graph_context()
        self._grasp = self.plant.GetFrameByName("grasp", self._gripper)
        self._setup_joints()
        self._setup_blocks()
        self._setup_geometry()
        self._setup_sweep_radii()
        self._setup_body_spheres()

    # ---- setup -------------------------------------------------------------------
    def _setup_joints(self) -> None:
        plant = self.plant
        joints = [plant.get_joint(j) for j in plant.GetJointIndices(self._arm)]
        self._arm_joints = sorted((j for j in joints if j.num_positions() == 1), key=lambda j: j.position_start())
        if len(self._arm_joints) != 6:
            raise ConfigError(f"collision checker: the arm has {len(self._arm_joints)} joints, expected 6")
        self._arm_idx = np.array([j.position_start() for j in self._arm_joints])
        self._q_lo = plant.GetPositionLowerLimits()[self._arm_idx]
        self._q_hi = plant.GetPositionUpperLimits()[self._arm_idx]
        gj = [plant.get_joint(j) for j in plant.GetJointIndices(self._gripper)]
        self._finger_joints = [j for j in gj if isinstance(j, PrismaticJoint)]
        self._tilt_joints = [j for j in gj if isinstance(j, RevoluteJoint)]
        self._finger_idx = np.array([j.position_start() for j in self._finger_joints], dtype=int)
        self._finger_lo = np.array([j.position_lower_limits()[0] for j in self._finger_joints])
        self._finger_hi = np.array([j.position_upper_limits()[0] for j in self._finger_joints])
        self._tilt_idx = np.array([j.position_start() for j in self._tilt_joints], dtype=int)
        grip_start = min(j.position_start() for j in gj if j.num_positions() > 0)
        #: finger side -> index of its joint in the plant's position vector
        self._finger_idx_of = {(1 if j.child_body().name().startswith("left") else -1): j.position_start()
                               for j in self._finger_joints}
        #: finger side (+1 left, -1 right) -> index in the gripper's own position vector
        self._finger_local = {(1 if j.child_body().name().startswith("left") else -1): j.position_start() - grip_start
                              for j in self._finger_joints}
        q = plant.GetPositions(self._pc).copy()
        q[self._finger_idx] = self._finger_hi
        plant.SetPositions(self._pc, q)
        self._q = q

    def _setup_blocks(self) -> None:
        plant = self.plant
        self._blocks = {}
        for index in plant.GetFloatingBaseBodies():
            body = plant.get_body(index)
            self._blocks[plant.GetModelInstanceName(body.model_instance())] = body
        self.initial_scene = {name: plant.EvalBodyPoseInWorld(self._pc, body).GetAsMatrix4()
                              for name, body in self._blocks.items()}

    def _setup_geometry(self) -> None:
        plant, inspector = self.plant, self._sg.model_inspector()
        robot = {self._arm, self._gripper}
        block_of = {body.index(): name for name, body in self._blocks.items()}
        self._geoms: dict = {}
        self._block_geoms: dict[str, list] = {name: [] for name in self._blocks}
        self._env_geoms = []
        for i in range(plant.num_bodies()):
            body = plant.get_body(BodyIndex(i))
            model = plant.GetModelInstanceName(body.model_instance())
            for gid in plant.GetCollisionGeometriesForBody(body):
                local = inspector.GetName(gid).split("::")[-1]
                name = f"{model}::{body.name()} ({local})"
                if body.model_instance() in robot:
                    side = 1 if body.name().startswith("left") else -1 if body.name().startswith("right") else 0
                    if body.model_instance() != self._gripper:
                        side = 0
                    self._geoms[gid] = _Geom(name, "robot", "", side, side != 0 and local == PAD_GEOMETRY)
                elif body.index() in block_of:
                    owner = block_of[body.index()]
                    self._geoms[gid] = _Geom(name, "block", owner, 0, False)
                    self._block_geoms[owner].append(gid)
                    self._env_geoms.append(gid)
                else:
                    self._geoms[gid] = _Geom(name, "static", "", 0, False)
                    self._env_geoms.append(gid)

    def _setup_sweep_radii(self) -> None:
        """Chain lengths and bounding radii of the sweep bound (fingers wide open)."""
        plant, inspector, pc = self.plant, self._sg.model_inspector(), self._pc
        origins = [j.frame_on_child().CalcPoseInWorld(pc).translation() for j in self._arm_joints]
        self._links = np.array([np.linalg.norm(origins[k + 1] - origins[k]) for k in range(5)])
        child_of = {j.child_body().index(): k for k, j in enumerate(self._arm_joints)}

        def reach(body, about: np.ndarray, tilt_about: np.ndarray | None = None) -> float:
            r = 0.0
            X_WB = plant.EvalBodyPoseInWorld(pc, body)
            for gid in plant.GetCollisionGeometriesForBody(body):
                c = X_WB.multiply(inspector.GetPoseInFrame(gid).translation())
                extra = 0.0 if tilt_about is None else 2 * np.linalg.norm(c - tilt_about)
                r = max(r, np.linalg.norm(c - about) + _shape_radius(inspector.GetShape(gid)) + extra)
            return r

        # rho[k]: the farthest point of the bodies driven by joint k, about joint k's origin.
        rho = np.zeros(6)
        for i in range(plant.num_bodies()):
            body = plant.get_body(BodyIndex(i))
            if body.model_instance() == self._arm and body.index() in child_of:
                k = child_of[body.index()]
                rho[k] = max(rho[k], reach(body, origins[k]))
        # The gripper rides on joint 5; its tips also turn about the tilt axes.
        tilt_origin = {j.child_body().index(): j.frame_on_child().CalcPoseInWorld(pc).translation()
                       for j in self._tilt_joints}
        rho_tilt = 0.0
        for index in plant.GetBodyIndices(self._gripper):
            body = plant.get_body(index)
            rho[5] = max(rho[5], reach(body, origins[5], tilt_origin.get(index)))
            if index in tilt_origin:
                rho_tilt = max(rho_tilt, reach(body, tilt_origin[index]))
        self._rho = rho
        self._rho_tilt = rho_tilt
        X_WG = self._grasp.CalcPoseInWorld(pc)
        self._o5_to_G = float(np.linalg.norm(X_WG.translation() - origins[5]))
        self._finger_offset = self._grasp_pad_offset()

    def _setup_body_spheres(self) -> None:
        """A bounding sphere (centre in the body frame, radius) per moving robot body, with
        the index of the last arm joint that moves it (5 for the gripper's bodies)."""
        plant, inspector = self.plant, self._sg.model_inspector()
        child_of = {j.child_body().index(): k for k, j in enumerate(self._arm_joints)}
        self._spheres = []
        for index in list(plant.GetBodyIndices(self._arm)) + list(plant.GetBodyIndices(self._gripper)):
            body = plant.get_body(index)
            k = child_of.get(index, 5 if body.model_instance() == self._gripper else None)
            gids = plant.GetCollisionGeometriesForBody(body)
            if k is None or not gids:
                continue
            self._spheres.append((body, *self._sphere(gids), k))
        self._sphere_radii = np.array([r for _, _, r, _ in self._spheres])
        self._sphere_joint = np.array([k for _, _, _, k in self._spheres])

    def _sphere(self, gids) -> tuple[np.ndarray, float]:
        inspector = self._sg.model_inspector()
        centres = np.array([inspector.GetPoseInFrame(g).translation() for g in gids])
        mid = centres.mean(axis=0)
        return mid, max(float(np.linalg.norm(c - mid)) + _shape_radius(inspector.GetShape(g))
                        for c, g in zip(centres, gids))

    def _axis_radii(self, active: "_Held | None") -> np.ndarray:
        """The farthest point downstream of joint i from its axis, now. Later on, no point's
        distance from an axis has grown by more than the sweep since (`_sweep` adds it)."""
        plant, pc = self.plant, self._pc
        centres = [plant.EvalBodyPoseInWorld(pc, body).multiply(p) for body, p, _, _ in self._spheres]
        radii, last = self._sphere_radii, self._sphere_joint
        if active is not None:
            centres.append(plant.EvalBodyPoseInWorld(pc, active.body).multiply(active.sphere[0]))
            radii, last = np.append(radii, active.sphere[1]), np.append(last, 5)
        frames = [joint.frame_on_child().CalcPoseInWorld(pc) for joint in self._arm_joints]
        o = np.array([X.translation() for X in frames])  # (6, 3) joint origins
        a = np.array([X.rotation().multiply(j.revolute_axis()) for X, j in zip(frames, self._arm_joints)])
        d = np.linalg.norm(np.cross(np.asarray(centres)[None, :, :] - o[:, None, :], a[:, None, :]), axis=2)
        reach = np.where(last[None, :] >= np.arange(6)[:, None], d + radii[None, :], 0.0)
        return reach.max(axis=1)

    def _grasp_pad_offset(self) -> float:
        """x_G of the tilt axis (the pads' centre line): 0 without tilt joints."""
        if not self._tilt_joints:
            return 0.0
        X_GW = self._grasp.CalcPoseInWorld(self._pc).inverse()
        p = X_GW.multiply(self._tilt_joints[0].frame_on_child().CalcPoseInWorld(self._pc).translation())
        return float(p[0])

    def _radii(self, held_radius: float) -> np.ndarray:
        """R_i of the sweep bound, with the held block reaching `held_radius` from G's axis frame."""
        R = np.zeros(6)
        tool = max(self._rho[5], self._o5_to_G + held_radius)
        for i in range(6):
            best = 0.0
            for k in range(i, 6):
                chain = float(self._links[i:k].sum())
                best = max(best, chain + (tool if k == 5 else self._rho[k]))
            R[i] = best
        return R

    # ---- state -------------------------------------------------------------------
    def _set_robot(self, q: np.ndarray, opening: float, tilt: float) -> None:
        self._q[self._arm_idx] = q
        self._q[self._finger_idx] = np.clip(opening / 2.0, self._finger_lo, self._finger_hi)
        self._q[self._tilt_idx] = tilt
        self.plant.SetPositions(self._pc, self._q)

    def _set_block(self, name: str, X_WB: np.ndarray) -> None:
        self.plant.SetFreeBodyPose(self._pc, self._blocks[name], RigidTransform(X_WB))
        self._q = self.plant.GetPositions(self._pc).copy()

    def _X_WG(self) -> np.ndarray:
        return self._grasp.CalcPoseInWorld(self._pc).GetAsMatrix4()

    def _X_GB(self, held: _Held, tilt: float) -> np.ndarray:
        return turned_X_GB(held.X_GB0, tilt - held.tilt0, self._finger_offset)

    def scene_poses(self, scene: dict | None = None) -> dict:
        """Block name -> X_WB (4x4): `scene` over the plant's default poses."""
        out = dict(self.initial_scene)
        for name, X in (scene or {}).items():
            if name not in self._blocks:
                raise ConfigError(f"collision checker: no block named {name!r}; blocks: {', '.join(self._blocks)}")
            out[name] = np.asarray(X.GetAsMatrix4() if isinstance(X, RigidTransform) else X, dtype=float)
        return out

    # ---- distance queries ----------------------------------------------------------
    def positions(self) -> np.ndarray:
        """The plant's full position vector as last set (robot and blocks)."""
        return self.plant.GetPositions(self._pc).copy()

    def distances(self, q, opening: float, tilt: float = 0.0, scene: dict | None = None,
                  max_distance: float | None = None) -> list[tuple[str, str, float]]:
        """All robot-vs-scene and robot self pairs (name A, name B, signed distance) within
        `max_distance` at one configuration, blocks at `scene` poses (no attachment, no
        intended contacts: the raw figures, e.g. to compare with a geometric computation)."""
        for name, X in self.scene_poses(scene).items():
            self._set_block(name, X)
        self._set_robot(np.asarray(q, dtype=float), opening, tilt)
        d = self.config.influence_distance if max_distance is None else max_distance
        out = []
        for p in self._signed_distances(d):
            out.append((self._geoms[p.id_A].name, self._geoms[p.id_B].name, float(p.distance)))
        return sorted(out, key=lambda r: r[2])

    # ---- verification --------------------------------------------------------------
    def check(self, motions: Sequence[TimedMotion], scene: dict | None = None) -> VerifyReport:
        """Verifies `motions` in order from `scene` (block name -> X_WB; default: the plant's
        default poses); every motion is checked against the scene left by the previous ones."""
        poses = self.scene_poses(scene)
        checks, failures = [], []
        t_global = 0.0
        previous = None
        for motion in motions:
            if previous is not None:
                jump = self._jump(previous, motion, t_global)
                if jump is not None:
                    failures.append(jump)
            result, poses = self._check_motion(motion, poses, t_global)
            checks.append(result)
            failures.extend(result.failures)
            t_global += motion.duration
            previous = motion
        return VerifyReport(tuple(checks), tuple(failures), self.config.clearance,
                            {k: v.copy() for k, v in poses.items()})

    def verify(self, motions: Sequence[TimedMotion], scene: dict | None = None) -> VerifyReport:
        """`check`, raising CollisionError naming the first failure."""
        return self.check(motions, scene).raise_if_failed()

    def _jump(self, a: TimedMotion, b: TimedMotion, t_global: float) -> Failure | None:
        qa = a.q.value(a.q.end_time()).ravel()
        qb = b.q.value(b.q.start_time()).ravel()
        oa = float(a.opening.value(a.opening.end_time())[0, 0])
        ob = float(b.opening.value(b.opening.start_time())[0, 0])
        ta = float(a.tilt.value(a.tilt.end_time())[0, 0])
        tb = float(b.tilt.value(b.tilt.start_time())[0, 0])
        gap = max(float(np.abs(qa - qb).max()), abs(oa - ob), abs(ta - tb))
        if gap <= self.config.continuity_tolerance:
            return None
        return Failure("jump", b.label, b.move_index, 0.0, t_global,
                       f"{b.label} at t = 0.000 s: starts {gap:.4f} (rad or m) away from where "
                       f"{a.label} ends; the motions are not continuous")

    def _grid(self, motion: TimedMotion, events: list[float], held_radius: float):
        """Fine time grid with the events, the values on it and the cumulative joint travel
        (|dq| per joint, |d opening| / 2, |d tilt|) of the sweep bound; the grid is refined
        until one step sweeps less than sweep_tolerance under the chain radii."""
        c = self.config
        T = motion.duration
        R = self._radii(held_radius)
        rho_t = max(self._rho_tilt, held_radius)
        step = c.grid_step
        for _ in range(6):
            n = max(2, int(math.ceil(T / step)) + 1)
            t = np.union1d(np.linspace(0.0, T, n), [e for e in events if 0.0 <= e <= T])
            Q = np.asarray(motion.q.vector_values(list(t + motion.q.start_time()))).T
            O = np.asarray(motion.opening.vector_values(list(t + motion.opening.start_time()))).ravel()
            Tl = np.asarray(motion.tilt.vector_values(list(t + motion.tilt.start_time()))).ravel()
            dQ, dO, dT = np.abs(np.diff(Q, axis=0)), np.abs(np.diff(O)) / 2.0, np.abs(np.diff(Tl))
            dS = dQ @ R + dO + dT * rho_t
            if dS.size == 0 or dS.max() <= c.sweep_tolerance or step < 1e-5:
                break
            step *= max(0.1, 0.9 * c.sweep_tolerance / dS.max())
        cum = np.vstack([np.zeros((1, 8)), np.cumsum(np.column_stack([dQ, dO, dT]), axis=0)])
        return t, Q, O, Tl, cum, rho_t

    def _prepare_held(self, motion: TimedMotion, poses: dict) -> list[_Held]:
        held = []
        for a in motion.attachments:
            if a.block not in self._blocks:
                raise ConfigError(f"{motion.label}: attachment names block {a.block!r}, which the plant "
                                  f"does not have; blocks: {', '.join(self._blocks)}")
            lo, hi = a.t0, a.t1
            for p in motion.phases:
                if p.name in GRIP_PHASES and p.t1 >= a.t0 - 1e-9 and p.t0 <= a.t1 + 1e-9:
                    lo, hi = min(lo, p.t0), max(hi, p.t1)
            h = _Held(a, self._blocks[a.block], (lo, hi), (), np.asarray(a.X_GB, dtype=float),
                      float(motion.tilt.value(motion.tilt.start_time() + a.t0)[0, 0]))
            rests = []
            for t in (a.t0, a.t1):
                self._set_robot(motion.q.value(motion.q.start_time() + t).ravel(),
                                float(motion.opening.value(motion.opening.start_time() + t)[0, 0]),
                                float(motion.tilt.value(motion.tilt.start_time() + t)[0, 0]))
                tilt = float(motion.tilt.value(motion.tilt.start_time() + t)[0, 0])
                rests.append(self._X_WG() @ self._X_GB(h, tilt))
            h.rests = tuple(rests)
            h.sphere = self._sphere(self._block_geoms[a.block])
            held.append(h)
        return held

    def _held_radius(self, held: list[_Held]) -> float:
        """Farthest point of any held block from the pad axis point P, plus |GP|."""
        inspector = self._sg.model_inspector()
        r = 0.0
        for h in held:
            X_PB = h.X_GB0.copy()
            X_PB[0, 3] -= self._finger_offset
            for gid in self._block_geoms[h.a.block]:
                c = X_PB[:3, :3] @ inspector.GetPoseInFrame(gid).translation() + X_PB[:3, 3]
                r = max(r, float(np.linalg.norm(c)) + _shape_radius(inspector.GetShape(gid)))
        return r + abs(self._finger_offset) if held else 0.0

    def _in_band(self, X: np.ndarray, held: _Held) -> bool:
        c = self.config
        for X_rest in held.rests:
            d = X[:3, 3] - X_rest[:3, 3]
            if (math.hypot(d[0], d[1]) <= c.rest_offset and d[2] >= -c.rest_offset
                    and _angle(X_rest[:3, :3].T @ X[:3, :3]) <= c.rest_angle):
                return True
        return False

    def _check_motion(self, motion: TimedMotion, poses: dict, t_global: float) -> tuple[MotionCheck, dict]:
        c = self.config
        wall = time.perf_counter()
        poses = dict(poses)
        failures: list[Failure] = []
        for name, X in poses.items():
            self._set_block(name, X)
        held = self._prepare_held(motion, poses)
        for h in held:  # the gripper must take each block where it lies
            X_now, X_take = poses[h.a.block], h.rests[0]
            # Along the grasp axis y_G the closing pads move the block between them (up to
            # grasp_centring); across it the block must lie where it is taken.
            R_WG = X_take[:3, :3] @ h.X_GB0[:3, :3].T
            d_G = R_WG.T @ (X_now[:3, 3] - X_take[:3, 3])
            across, along = math.hypot(d_G[0], d_G[2]), abs(float(d_G[1]))
            ang = _angle(X_now[:3, :3].T @ X_take[:3, :3])
            if across > c.grasp_tolerance or along > c.grasp_centring or ang > 2 * c.rest_angle:
                failures.append(Failure(
                    "grasp", motion.label, motion.move_index, h.a.t0, t_global + h.a.t0,
                    f"{motion.label} at t = {h.a.t0:.3f} s: the gripper takes {h.a.block} "
                    f"{float(np.linalg.norm(d_G)) * 1e3:.1f} mm ({across * 1e3:.1f} across the grasp axis, "
                    f"{along * 1e3:.1f} along it) and {math.degrees(ang):.1f} deg from where it lies",
                    body_A=h.a.block))
        events = [0.0, motion.duration] + [p.t0 for p in motion.phases] + [p.t1 for p in motion.phases]
        for h in held:
            events += [h.a.t0, h.a.t1, *h.window]
        t, Q, O, Tl, cum, rho_t = self._grid(motion, events, self._held_radius(held))
        event_idx = np.unique(np.searchsorted(t, [e for e in events if 0.0 <= e <= motion.duration]))
        # joint limits, on the grid
        bad = np.nonzero(np.any((Q < self._q_lo - 1e-9) | (Q > self._q_hi + 1e-9), axis=1))[0]
        if bad.size:
            k = int(bad[0])
            j = int(np.argmax(np.maximum(self._q_lo - Q[k], Q[k] - self._q_hi)))
            failures.append(Failure(
                "joint_limit", motion.label, motion.move_index, float(t[k]), t_global + float(t[k]),
                f"{motion.label} at t = {t[k]:.3f} s: {self._arm_joints[j].name()} = {Q[k, j]:.4f} rad "
                f"is outside its limits [{self._q_lo[j]:.4f}, {self._q_hi[j]:.4f}]"))
        # attachments may collide with the rest of the environment
        manager = self._sg.collision_filter_manager(self._sgc)
        declarations = []
        for h in held:
            mine = self._block_geoms[h.a.block]
            others = [g for g in self._env_geoms if g not in set(mine)]
            declarations.append(manager.ApplyTransient(
                CollisionFilterDeclaration().AllowBetween(GeometrySet(mine), GeometrySet(others))))
        try:
            best, worst, samples = self._sweep(motion, t, Q, O, Tl, cum, rho_t, event_idx, held, poses, t_global)
        finally:
            for d in declarations:
                manager.RemoveDeclaration(d)
        if worst is not None:
            failures.append(worst)
        path = motion.path_length if motion.path_length > 0 else self._path_length(motion)
        result = MotionCheck(motion.label, motion.kind, motion.move_index, motion.duration, path, samples,
                             time.perf_counter() - wall, best, tuple(sorted(failures, key=lambda f: f.t)))
        log.debug("%s: %s, %d samples in %.3f s, min clearance %s", motion.label, "ok" if result.ok else "FAIL",
                  samples, result.check_time, "-" if best is None else f"{best.distance * 1e3:.2f} mm")
        return result, poses

    def _signed_distances(self, max_distance: float):
        """The query object's signed distances of every pair within max_distance.

        FCL's GJK/EPA can fail on a degenerate box-box configuration ("The origin is outside
        of the polytope ... should already have been identified as separating"); then the arm
        is turned by a nanoradian about its base joint (moving any point by < 2 nm, far below
        every tolerance here) and the query asked again."""
        for attempt in range(4):
            try:
                return self._ctx.GetQueryObject().ComputeSignedDistancePairwiseClosestPoints(max_distance)
            except RuntimeError as e:
                if "polytope" not in str(e) or attempt == 3:
                    raise
                q = self.plant.GetPositions(self._pc, self._arm).copy()
                q[0] += 1e-9
                self.plant.SetPositions(self._pc, self._arm, q)
        raise AssertionError("unreachable")

    def _sample(self, motion, i, t, Q, O, Tl, held: list[_Held], before: dict, t_global: float):
        """Evaluates grid sample i (a pure function of the time): returns (margin, the
        nearest strict pair as a Clearance or None, the worst violation as (slack, Failure)
        or None, the attachment active then)."""
        c = self.config
        ti = float(t[i])
        self._set_robot(Q[i], float(O[i]), float(Tl[i]))
        active = None
        for h in held:
            if ti < h.a.t0:
                X_WB = before[h.a.block]
            elif ti <= h.a.t1:
                active = h
                X_WB = self._X_WG() @ self._X_GB(h, float(Tl[i]))
                X_WB[2, 3] += TOUCH_GAP  # not exactly on what it rests on
            else:
                X_WB = h.rests[1]
            self.plant.SetFreeBodyPose(self._pc, h.body, RigidTransform(X_WB))
        grip_blocks = {h.a.block for h in held if h.window[0] <= ti <= h.window[1]}
        if not grip_blocks:
            self._push = {1: 0.0, -1: 0.0}
            pairs = self._signed_distances(c.influence_distance)
        else:
            # The pads stop at the faces of the block they grip (a squeezing command goes no
            # further): each finger opens by its pad's penetration, starting from the last
            # sample's and corrected until the pads just touch.
            for _ in range(3):
                q_grip = self.plant.GetPositions(self._pc, self._gripper).copy()
                for side, local in self._finger_local.items():
                    q_grip[local] = self._q[self._finger_idx_of[side]] + self._push[side]
                self.plant.SetPositions(self._pc, self._gripper, q_grip)
                pairs = self._signed_distances(c.influence_distance)
                gap = {1: math.inf, -1: math.inf}
                for p in pairs:
                    ga, gb = self._geoms[p.id_A], self._geoms[p.id_B]
                    for r, o in ((ga, gb), (gb, ga)):
                        if r.pad and o.kind == "block" and o.owner in grip_blocks:
                            gap[r.side] = min(gap[r.side], float(p.distance))
                # The pads stop TOUCH_GAP short of the faces.
                new = {side: max(0.0, self._push[side] - gap[side] + TOUCH_GAP) for side in (1, -1)}
                if all(abs(new[side] - self._push[side]) < 1e-7 for side in (1, -1)):
                    break
                self._push = new
        in_band = active is not None and self._in_band(
            self.plant.EvalBodyPoseInWorld(self._pc, active.body).GetAsMatrix4(), active)
        margin = c.influence_distance - c.clearance
        clear, lax = c.clearance, -c.contact_tolerance
        held_name = None if active is None else active.a.block
        geoms = self._geoms
        nearest = None  # (d, A, B)
        worst = None  # (slack, d, required, A, B)
        for p in pairs:
            ga, gb, d = geoms[p.id_A], geoms[p.id_B], p.distance
            required, both, strict = clear, False, True
            if ga.kind == "robot":
                if gb.kind == "robot":
                    both = True
                elif gb.kind == "block":
                    if ga.pad and gb.owner in grip_blocks:
                        continue  # the grasp itself
                    both = gb.owner == held_name
            elif gb.kind == "robot":
                if ga.kind == "block":
                    if gb.pad and ga.owner in grip_blocks:
                        continue
                    both = ga.owner == held_name
            else:
                if held_name is None or (ga.owner != held_name and gb.owner != held_name):
                    continue  # environment against environment
                if in_band:
                    required, strict = lax, False
            slack = d - required
            m = 0.5 * slack if both else slack
            if m < margin:
                margin = m
            if strict and (nearest is None or d < nearest[0]):
                nearest = (d, ga.name, gb.name)
            if slack < 0 and (worst is None or slack < worst[0]):
                worst = (slack, d, required, ga.name, gb.name)
        clearance = None if nearest is None else Clearance(nearest[0], motion.label, ti, t_global + ti, *nearest[1:])
        failure = None
        if worst is not None:
            slack, d, required, a, b = worst
            failure = (slack, Failure(
                "collision", motion.label, motion.move_index, ti, t_global + ti,
                f"{motion.label} at t = {ti:.3f} s: {a} and {b} {gap_text(d)} (need >= {required * 1e3:.2f} mm)",
                a, b, d, required))
        return margin, clearance, failure, active

    def _sweep(self, motion, t, Q, O, Tl, cum, rho_t, event_idx, held: list[_Held], poses: dict,
               t_global: float):
        """Conservative advancement over the grid (module docstring); inside a violation the
        steps grow with its depth, and the deepest one is then refined on the grid."""
        c = self.config
        n = len(t)
        before = dict(poses)
        best: Clearance | None = None
        worst: tuple | None = None
        first_bad = None
        visited = []
        self._sample_log = []  # (t, margin) of every sample, for inspection

        def take(k):
            nonlocal best, worst, first_bad
            margin, near, bad, active = self._sample(motion, k, t, Q, O, Tl, held, before, t_global)
            if near is not None and (best is None or near.distance < best.distance):
                best = near
            if bad is not None:
                first_bad = float(t[k]) if first_bad is None else min(first_bad, float(t[k]))
                if worst is None or bad[0] < worst[0]:
                    worst = bad + (k,)
            self._sample_log.append((float(t[k]), margin))
            return margin, active

        i = 0
        R_base, R_active, acc = None, None, 0.0
        self._push = {1: 0.0, -1: 0.0}
        while True:
            margin, active = take(i)
            visited.append(i)
            if i >= n - 1:
                break
            j_max = max(i + 1, int(np.searchsorted(t, t[i] + c.max_step, side="right")) - 1)
            k = int(np.searchsorted(event_idx, i, side="right"))
            if k < len(event_idx):
                j_max = min(j_max, int(event_idx[k]))
            # Sweep from sample i to each grid point up to j_max. The axis radii were measured
            # `acc` of sweep ago and may have grown by that plus this step's sweep (which the
            # budget keeps below influence_distance).
            if R_base is None or active is not R_active or acc > 0.5 * c.influence_distance:
                R_base, R_active, acc = self._axis_radii(active), active, 0.0
            R = R_base + acc + c.influence_distance
            w = (cum[i + 1:j_max + 1] - cum[i]) @ np.concatenate([R, [1.0, rho_t]])
            budget = min((margin if margin >= 0 else -0.25 * margin) + c.sweep_tolerance,
                         0.9 * c.influence_distance)
            step = max(1, int(np.searchsorted(w, budget, side="right")))
            acc += float(w[step - 1])
            i += step
        samples = len(visited)
        if worst is not None:
            at = visited.index(worst[2])
            lo = visited[at - 1] if at > 0 else worst[2]
            hi = visited[at + 1] if at + 1 < len(visited) else worst[2]
            for k in range(lo + 1, hi):
                if k != worst[2]:
                    take(k)
                    samples += 1
            f = dc.replace(worst[1], t_first=first_bad)
            if first_bad < f.t:
                f = dc.replace(f, message=f.message + f"; from t = {first_bad:.3f} s")
            worst = f
        for h in held:
            poses[h.a.block] = h.rests[1]
        return best, worst, samples

    def _path_length(self, motion: TimedMotion, period: float = 0.01) -> float:
        s = motion.sample(period)
        points = []
        for q in s["q"]:
            self._set_robot(q, float(s["opening"][0]), 0.0)
            points.append(self._X_WG()[:3, 3])
        return float(np.linalg.norm(np.diff(np.array(points), axis=0), axis=1).sum())


__all__ = ["MotionChecker", "VerifyReport", "MotionCheck", "Clearance", "Failure", "CollisionError",
           "VerifyConfig", "GRIP_PHASES"]
