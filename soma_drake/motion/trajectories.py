"""Timed joint trajectories from a plan's moves (paper §5.5): `plan_trajectories`.

Path. Each move is built from its keyframes (`keyframes.py`) as continuous sections
separated by the only stops a move needs, where the gripper closes and where it opens
(phases in brackets only for the 1-DOF lateral release; it comes to rest before and after
its wrist turn):

    approach (joint space) + descend                | close |
    lift + transit (joint space) [+ turn] + lower     | open  |  retreat [+ unturn]

Near the blocks and the table the grasp frame G moves on straight vertical lines (and,
for the 1-DOF lateral release, on a pure rotation about y_G at the clear height): IK at
samples `cartesian_step` apart (`turn_step` for the turn), each seeded by the previous
one; a step whose joints move more than `max_joint_step` is halved up to four times, so
a continuous path near a singularity passes and a branch flip or a joint limit fails
with a PlanningError naming the move, the segment and the pose. Where the first IK
solution of a segment's start leads into a joint limit or a jump, the same solution with
a wrist joint a whole turn round is tried (joint ranges of ±2 pi let the wrist wind up),
then the pose's other IK branches (the same shoulder and elbow first). For the 1-DOF wrist
turn this search matters most: the branch the arm holds the vertical turn pose in decides
whether the turned wrist ends with wrist 2 above the tool axis (it can go down) or below
it (in the table); only when no branch turns and lowers on Cartesian paths does the arm
turn in joint space ("turn_joint"). The planner keeps lateral releases where the arm
holds them (`core.grippers.ArmWrist`: heading window and wrist reach).

Above them the arm moves in joint space. Each section's knots are joined by one C1 cubic
Hermite spline q(s) in a path parameter s (joint-space arc length on the Cartesian runs):
inside a run the tangents are second-order finite differences, so the spline stays on
the line between samples. A transit is a quintic Hermite in s matching the tangent and
the second derivative of the runs it joins (resampled at TRANSIT_SUBKNOTS knots with
exact tangents): the arm flows from a lift into the transit and from the transit into
the descent without stopping, and q'' is continuous at the junctions (a C1 blend there
made Toppra, which sees the path only at its grid points, miss acceleration jumps of up
to 60 %). A transit's s-length is `blend` times its chord (smaller: tighter arcs); a
joint interpolation that would sag more than `max_transit_dip` below its lower end gets
a raised midpoint by IK.

Timing. Each section is timed by Drake's `Toppra` (time-optimal path parameterization,
`PathParameterizedTrajectory` result), starting and ending at rest, under the
`ArmLimits` joint velocity and acceleration limits and a translational speed limit of G
given as a function of s: `contact_speed` within `contact_zone` of the pickup or release
point on the vertical segments (Toppra's frame-speed constraint with a Trajectory limit,
the zone widened by one span because Toppra sees it only at grid points), `tool_speed`
elsewhere. Toppra enforces the limits at its grid points (every knot, transit and turn
spans subdivided); sampled between them they hold to within ~1 % (6 % on a wrist turn
passing near the wrist singularity). Drake's Toppra sometimes finds no solution on a
path it solves in parts (RobotLocomotion/drake#20619): other grids are tried, then the
section is split before its last segment (the arm rests there).

Gripper. The opening and the 2-DOF fingertip tilt are piecewise-linear commands on the
move's clock, at the gripper's rated speeds (`GripperConfig.max_speed` for the fingers,
`models.grippers.TILT_SPEED` for the tilt): the opening and pad tilt for the pickup are
set during the approach, the in-hand tilt pickup_tilt -> release_tilt runs during the
transit (phase "tilt", overlapping "transit"); where the approach or the transit is
shorter than the actuator needs, the arm waits at its end (a "wait" stop). Closing and
opening take their finger travel at max_speed plus a settle time.

The held block: one `Attachment` per grasp, from the end of the close to the start of the
open, with X_GB at its start; the block turns with the fingertip tilt
(`timed_motion.turned_X_GB`), and `TimedMotion.held_X_GB(t, finger_offset)` gives X_GB(t).
"""

from __future__ import annotations

import copy
import dataclasses as dc
import logging
import math
import time
from typing import Mapping

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.optimization import Toppra
from pydrake.trajectories import (CompositeTrajectory, PathParameterizedTrajectory, PiecewisePolynomial,
                                  Trajectory)

from soma_drake.core.grippers import GripperConfig, gripper_config
from soma_drake.core.pieces import DEFAULT_UNIT, Piece
from soma_drake.errors import PlanningError
from soma_drake.models.grippers import TILT_SPEED
from soma_drake.motion.arm_model import ArmModel
from soma_drake.motion.config import TrajectoryConfig
from soma_drake.motion.keyframes import (MoveKeyframes, X_GB_at_tilt, move_keyframes, plan_keyframes,
                                         rotation_about_y, with_clear_height)
from soma_drake.motion.limits import ArmLimits
from soma_drake.motion.timed_motion import Attachment, Phase, TimedMotion

log = logging.getLogger(__name__)


@dc.dataclass
class _Segment:
    """A piece of a section's path: joint knots (first = previous piece's end)."""

    name: str
    q: np.ndarray  # (k + 1, n)
    cartesian: bool
    contact: np.ndarray | None = None  # per knot: distance of G from the contact point, m

    def reversed(self, name: str) -> "_Segment":
        return _Segment(name, self.q[::-1].copy(), self.cartesian,
                        None if self.contact is None else self.contact[::-1].copy())


@dc.dataclass
class _Stop:
    """The arm at rest for `duration` s (close, open, wait)."""

    name: str
    duration: float


@dc.dataclass
class _TimedSection:
    path: PiecewisePolynomial  # arm joints q(s)
    s_of_t: PiecewisePolynomial  # Toppra's time scaling, t in [0, duration]
    duration: float
    phases: list  # (name, t0, t1) of its segments, relative times
    path_length: float

    def at(self, t0: float) -> PathParameterizedTrajectory:
        """The timed joint trajectory starting at t0."""
        s_of_t = copy.deepcopy(self.s_of_t)
        s_of_t.shiftRight(t0)
        return PathParameterizedTrajectory(self.path, s_of_t)


def _ik_tool(ik, arm: ArmModel | None) -> ArmModel:
    if arm is not None:
        return arm
    try:
        return ArmModel(ik.plant, ik.arm_instance, ik.tool_frame)
    except AttributeError:
        raise PlanningError("trajectories: pass `arm` (the plant, arm instance and tool frame to time on); "
                            f"{type(ik).__name__} does not expose them") from None


class _Builder:
    """Builds the TimedMotions of one arm + gripper (IK, timing plant, limits, config)."""

    def __init__(self, ik, arm: ArmModel, gripper: GripperConfig, limits: ArmLimits, config: TrajectoryConfig):
        self.ik = ik
        self.arm = arm
        self.gripper = gripper
        self.limits = limits
        self.config = config
        plant = arm.plant
        self._idx = arm.arm_positions
        self._q_default = plant.GetDefaultPositions()
        n = len(self._idx)
        if len(limits.joint_velocity) != n or len(limits.joint_acceleration) != n:
            raise PlanningError(f"trajectories: ArmLimits give {len(limits.joint_velocity)} velocity and "
                                f"{len(limits.joint_acceleration)} acceleration limits for a {n}-joint arm")
        big = 1e3
        self._v = np.full(plant.num_velocities(), big)
        self._a = np.full(plant.num_velocities(), big)
        v_idx = [plant.get_joint(j).velocity_start() for j in plant.GetJointIndices(arm.arm)
                 if plant.get_joint(j).num_velocities() == 1]
        self._v[v_idx] = limits.joint_velocity
        self._lower = plant.GetPositionLowerLimits()[self._idx]
        self._upper = plant.GetPositionUpperLimits()[self._idx]
        self._revolute = np.array([plant.get_joint(j).type_name() == "revolute" for j in plant.GetJointIndices(arm.arm)
                                   if plant.get_joint(j).num_positions() == 1])
        self._a[v_idx] = limits.joint_acceleration

    # --- paths -------------------------------------------------------------------
    def cartesian_run(self, label: str, name: str, pose, n: int, q0: np.ndarray) -> _Segment:
        """IK at pose(k / n), k = 0..n (pose(0) is q0's), each seeded by the previous
        solution. A step whose joints move more than max_joint_step is halved (up to 4
        times): a continuous path near a singularity passes, a branch flip does not."""
        qs = [np.asarray(q0, dtype=float)]

        def solve(u: float, seed: np.ndarray) -> np.ndarray:
            try:
                return self.ik.solve(pose(u), seed)
            except PlanningError as e:
                raise PlanningError(f"{label}, {name}: {e}") from None

        def step(u0: float, u1: float, q_prev: np.ndarray, depth: int) -> list[np.ndarray]:
            q = solve(u1, q_prev)
            jump = np.abs(q - q_prev).max()
            if jump <= self.config.max_joint_step:
                return [q]
            if depth >= 4:
                p = np.round(pose(u1).translation(), 4).tolist()
                d = q - q_prev
                turns = np.abs(d) > np.pi
                why = (f"joint {int(np.argmax(np.abs(d))) + 1} would pass its limit" if turns.any()
                       else "a branch flip or a singularity on the Cartesian segment")
                raise PlanningError(f"{label}, {name}: the joints jump by {jump:.2f} rad between two samples "
                                    f"near p_WG = {p} ({why})")
            um = (u0 + u1) / 2
            first = step(u0, um, q_prev, depth + 1)
            return first + step(um, u1, first[-1], depth + 1)

        for k in range(1, n + 1):
            qs.extend(step((k - 1) / n, k / n, qs[-1], 0))
        return _Segment(name, np.array(qs), cartesian=True)

    def line(self, label: str, name: str, X0: RigidTransform, X1: RigidTransform, q0: np.ndarray) -> _Segment:
        """The straight line X0 -> X1 (same rotation), sampled every cartesian_step; X1 is
        the contact point (a pickup or a release)."""
        p0, p1 = X0.translation(), X1.translation()
        n = max(1, int(math.ceil(np.linalg.norm(p1 - p0) / self.config.cartesian_step)))
        seg = self.cartesian_run(label, name, lambda u: RigidTransform(X0.rotation(), p0 + (p1 - p0) * u), n, q0)
        seg.contact = np.array([np.linalg.norm(self.ik.fk(q).translation() - p1) for q in seg.q])
        return seg

    def transit(self, label: str, name: str, qa: np.ndarray, qb: np.ndarray, depth: int = 0) -> _Segment:
        """Joint-space motion qa -> qb; a raised midpoint is added (by IK) where the joint
        interpolation would sag below the lower end by more than max_transit_dip."""
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        za, zb = self.ik.fk(qa).translation()[2], self.ik.fk(qb).translation()[2]
        u = np.linspace(0.0, 1.0, 17)[1:-1]
        z = np.array([self.ik.fk(qa + (qb - qa) * v).translation()[2] for v in u])
        sag = min(za, zb) - z.min()
        if sag <= self.config.max_transit_dip or depth >= 2:
            return _Segment(name, np.array([qa, qb]), cartesian=False)
        Xa, Xb = self.ik.fk(qa), self.ik.fk(qb)
        p = (Xa.translation() + Xb.translation()) / 2
        p[2] = max(za, zb) + sag
        R = Xa.rotation().ToQuaternion().slerp(0.5, Xb.rotation().ToQuaternion())
        try:
            qm = self.ik.solve(RigidTransform(RotationMatrix(R), p), (qa + qb) / 2)
        except PlanningError:
            return _Segment(name, np.array([qa, qb]), cartesian=False)
        first = self.transit(label, name, qa, qm, depth + 1)
        second = self.transit(label, name, qm, qb, depth + 1)
        return _Segment(name, np.vstack([first.q, second.q[1:]]), cartesian=False)

    # --- timing ------------------------------------------------------------------
    def _spline(self, segments: list[_Segment]):
        """Knots, path parameter, tangents, per-span owner segment, segment s-intervals and
        per-span contact flags of one section.

        Cartesian runs keep their IK samples as knots with finite-difference tangents. A
        transit span is a quintic Hermite in s matching the tangent and the second
        derivative of the runs it joins (so q'' is continuous at the junctions, where
        Toppra, which sees the path only at its grid points, would otherwise miss a jump
        in acceleration), resampled at `TRANSIT_SUBKNOTS` knots with exact tangents.
        """
        blend = self.config.blend
        knots = [segments[0].q[0]]
        dist = [np.inf if segments[0].contact is None else segments[0].contact[0]]
        s = [0.0]
        owner = []  # per span: segment index
        for i, seg in enumerate(segments):
            for k, q in enumerate(seg.q[1:], 1):
                d = float(np.linalg.norm(q - knots[-1]))
                if d < 1e-12:
                    continue
                knots.append(q)
                dist.append(np.inf if seg.contact is None else seg.contact[k])
                s.append(s[-1] + (d if seg.cartesian else blend * d))
                owner.append(i)
        Q = np.array(knots)
        s = np.array(s)
        m = len(Q)
        if m < 2:
            return Q, s, np.zeros_like(Q), owner, [], np.zeros(0, bool)
        T = np.zeros_like(Q)
        A = np.zeros_like(Q)  # second derivatives at transit ends
        cart = [segments[o].cartesian for o in owner]
        for k in range(m):
            left = k - 1 if k > 0 else None  # span index before knot k
            right = k if k < m - 1 else None
            lc = left is not None and cart[left]
            rc = right is not None and cart[right]
            if lc and rc and owner[left] != owner[right]:
                T[k] = 0.0  # two Cartesian runs at an angle: rest at the corner
            elif lc and rc:
                T[k] = _quadratic_slope(Q[k - 1:k + 2], s[k - 1:k + 2], 1)
            elif lc:
                if k >= 2 and cart[k - 2] and owner[k - 2] == owner[left]:
                    T[k] = _quadratic_slope(Q[k - 2:k + 1], s[k - 2:k + 1], 2)
                    A[k] = _second_difference(Q[k - 2], Q[k - 1], Q[k], s[k - 2], s[k - 1], s[k])
                else:
                    T[k] = (Q[k] - Q[k - 1]) / (s[k] - s[k - 1])
            elif rc:
                if k + 2 < m and cart[k + 1] and owner[k + 1] == owner[right]:
                    T[k] = _quadratic_slope(Q[k:k + 3], s[k:k + 3], 0)
                    A[k] = _second_difference(Q[k], Q[k + 1], Q[k + 2], s[k], s[k + 1], s[k + 2])
                else:
                    T[k] = (Q[k + 1] - Q[k]) / (s[k + 1] - s[k])
            else:  # between transit spans or at a free end: the chords' direction
                chords = []
                if left is not None:
                    chords.append((Q[k] - Q[k - 1]) / (s[k] - s[k - 1]))
                if right is not None:
                    chords.append((Q[k + 1] - Q[k]) / (s[k + 1] - s[k]))
                T[k] = np.mean(chords, axis=0)
        # Resample the transit spans (quintic Hermite).
        Qn, sn, Tn, on, dn = [Q[0]], [s[0]], [T[0]], [], [dist[0]]
        for j in range(m - 1):
            if cart[j]:
                Qn.append(Q[j + 1]), sn.append(s[j + 1]), Tn.append(T[j + 1]), on.append(owner[j])
                dn.append(dist[j + 1])
                continue
            h = s[j + 1] - s[j]
            for u in np.linspace(0.0, 1.0, TRANSIT_SUBKNOTS + 1)[1:]:
                qv, dv = _quintic(Q[j], Q[j + 1], T[j], T[j + 1], A[j], A[j + 1], h, u)
                Qn.append(qv), sn.append(s[j] + h * u), Tn.append(dv), on.append(owner[j])
                dn.append(np.inf if u < 1.0 else dist[j + 1])
        Q, s, T, owner, dist = np.array(Qn), np.array(sn), np.array(Tn), on, np.array(dn)
        intervals = []
        for i, seg in enumerate(segments):
            spans = [j for j, o in enumerate(owner) if o == i]
            if spans:
                intervals.append((seg.name, seg.cartesian, s[spans[0]], s[spans[-1] + 1]))
        near = np.minimum(dist[:-1], dist[1:]) <= self.config.contact_zone + 1e-9  # per span
        # One span more on each side: Toppra sees the limit only at grid points, so both
        # ends of a span that enters the zone must carry it.
        near = near | np.r_[near[1:], False] | np.r_[False, near[:-1]]
        return Q, s, T, owner, intervals, near

    def time_section(self, label: str, segments: list[_Segment]) -> _TimedSection | None:
        """Times one section by Toppra; None if it has no length (the arm is already there)."""
        Q, s, T, owner, intervals, near = self._spline(segments)
        if len(Q) < 2:
            return None
        full = np.tile(self._q_default, (len(Q), 1))
        full[:, self._idx] = Q
        full_T = np.zeros_like(full)
        full_T[:, self._idx] = T
        path = PiecewisePolynomial.CubicHermite(s, full.T, full_T.T)
        path6 = PiecewisePolynomial.CubicHermite(s, Q.T, T.T)

        def grid(per_transit: int, per_turn: int) -> np.ndarray:
            """Every knot, transit and turn spans subdivided (lines are dense already)."""
            g = [s[0]]
            for j in range(len(s) - 1):
                seg = segments[owner[j]]
                n = (1 if seg.contact is not None else per_turn) if seg.cartesian else per_transit
                g.extend(np.linspace(s[j], s[j + 1], n + 1)[1:])
            return np.array(g)

        frame = self.arm.tool_frame
        speed = np.where(near, self.limits.contact_speed, self.limits.tool_speed)
        speed_limit = PiecewisePolynomial.ZeroOrderHold(s, np.append(speed, speed[-1])[None, :])
        # Drake's Toppra occasionally fails an LP at one grid point ("failed to find the
        # maximum path acceleration"); a different grid then succeeds.
        n = max(1, self.config.transit_gridpoints // TRANSIT_SUBKNOTS)
        grids = [grid(n, 3), grid(n + 1, 2), grid(2 * n + 1, 4)]
        s_of_t = None
        drake_log = logging.getLogger("drake")
        level = drake_log.level
        drake_log.setLevel(logging.CRITICAL)  # a failed try is answered here, not logged by Drake
        try:
            for gridpoints in grids:
                toppra = Toppra(path, self.arm.plant, gridpoints)
                toppra.AddJointVelocityLimit(-self._v, self._v)
                toppra.AddJointAccelerationLimit(-self._a, self._a)
                toppra.AddFrameTranslationalSpeedLimit(frame, speed_limit)
                s_of_t = toppra.SolvePathParameterization()
                if s_of_t is not None:
                    break
        finally:
            drake_log.setLevel(level)
        if s_of_t is None:
            raise PlanningError(f"{label}: Toppra found no time parameterization of the path "
                                f"({', '.join(n for n, *_ in intervals)})")
        duration = s_of_t.end_time() - s_of_t.start_time()
        times = np.array(s_of_t.get_segment_times())
        s_at = np.array([float(s_of_t.value(t)[0, 0]) for t in times])

        def t_of(sv: float) -> float:
            return float(np.interp(sv, s_at, times))  # s(t) is monotone; exact at grid points

        phases = [(name, t_of(a), t_of(b)) for name, _, a, b in intervals]
        # Path length of G: the spline sampled 8 times per span.
        ss = np.concatenate([np.linspace(s[j], s[j + 1], 9)[:-1] for j in range(len(s) - 1)] + [s[-1:]])
        pts = np.array([self.ik.fk(path6.value(v).ravel()).translation() for v in ss])
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        return _TimedSection(path6, s_of_t, duration, phases, length)

    def time_or_split(self, label: str, segments: list[_Segment]) -> list[_TimedSection]:
        """Times a section; where Toppra fails on it (it can, on paths it times in parts:
        Drake issue #20619), splits it before its last segment, the arm resting there."""
        try:
            sec = self.time_section(label, segments)
            return [] if sec is None else [sec]
        except PlanningError:
            if len(segments) < 2:
                raise
            log.warning("%s: Toppra failed on %s; timing %s separately (the arm stops before it)", label,
                        "+".join(seg.name for seg in segments), segments[-1].name)
            return self.time_or_split(label, segments[:-1]) + self.time_or_split(label, segments[-1:])

    def assemble(self, label: str, items: list, q0: np.ndarray, cache: dict | None = None):
        """Times a list of _Segment / _Stop items into one joint trajectory (sections
        already timed are taken from `cache`, keyed by their segments).

        Returns (q trajectory, duration, phases, path length, stop times {index: (t0, t1)})."""
        t = 0.0
        pieces: list[Trajectory] = []
        phases: list[Phase] = []
        stops: dict[int, tuple[float, float]] = {}
        length = 0.0
        q_end = np.asarray(q0, float)
        section: list[_Segment] = []

        def flush():
            nonlocal t, length, q_end
            if not section:
                return
            key = tuple(id(seg) for seg in section)
            if cache is not None and key in cache:
                secs = cache[key]
            else:
                secs = self.time_or_split(label, list(section))
                if cache is not None:
                    cache[key] = secs
            section.clear()
            for sec in secs:
                pieces.append(sec.at(t))
                phases.extend(Phase(n, t + a, t + b) for n, a, b in sec.phases)
                t += sec.duration
                length += sec.path_length
                q_end = pieces[-1].value(t).ravel()

        for i, item in enumerate(items):
            if isinstance(item, _Segment):
                section.append(item)
                continue
            if item.duration <= 0:
                if item.name == "rest":
                    flush()  # the arm comes to rest here: a section of its own on each side
                continue  # else a placeholder (a wait not needed): no stop
            flush()
            pieces.append(PiecewisePolynomial.ZeroOrderHold([t, t + item.duration], np.array([q_end, q_end]).T))
            phases.append(Phase(item.name, t, t + item.duration))
            stops[i] = (t, t + item.duration)
            t += item.duration
        flush()
        if not pieces:
            pieces.append(PiecewisePolynomial.ZeroOrderHold([0.0, 1e-3], np.array([q_end, q_end]).T))
            t = 1e-3
        return CompositeTrajectory(pieces), t, phases, length, stops

    # --- moves -------------------------------------------------------------------
    def move_items(self, label: str, kf: MoveKeyframes, q_start: np.ndarray):
        """The segments and stops of one move (untimed)."""
        q_ap, descend = self._first_that_works(
            label, "above-pickup", kf.X_above_pickup, q_start,
            lambda q: self.line(label, "descend", kf.X_above_pickup, kf.X_pickup, q), ("pickup", kf.X_pickup))
        approach = self.transit(label, "approach", q_start, q_ap)
        lift = descend.reversed("lift")
        turn = None
        if kf.X_turn is not None:
            q_turn, turn, lower = self._turn_and_lower(label, kf, q_ap)
            carry = self.transit(label, "transit", q_ap, q_turn)
        else:
            q_ar, lower = self._first_that_works(
                label, "above-release", kf.X_above_release, q_ap,
                lambda q: self.line(label, "lower", kf.X_above_release, kf.X_release, q), ("release", kf.X_release))
            carry = self.transit(label, "transit", q_ap, q_ar)
        retreat = lower.reversed("retreat")
        g = self.gripper
        close = _Stop("close", abs(kf.opening - kf.grasp_command) / g.max_speed + self.config.grip_settle)
        release = _Stop("open", abs(kf.opening - kf.grasp_command) / g.max_speed + self.config.release_settle)
        items = [approach, _Stop("wait", 0.0), descend, close, lift, carry]
        if turn is not None:
            items += [turn, _Stop("rest", 0.0)]  # the turn ends where the descent starts, at rest
        items += [_Stop("wait", 0.0), lower, release, retreat]
        if turn is not None:
            items += [_Stop("rest", 0.0), turn.reversed("unturn")]
        return items

    def _turn_and_lower(self, label: str, kf: MoveKeyframes, q_ap: np.ndarray):
        """(q at the turn pose, turn, lower) of a 1-DOF lateral release.

        The branch the arm reaches the turn pose in decides where the Cartesian turn ends:
        from a vertical pose with wrist 2 one way the turned wrist ends with wrist 2 under
        the tool axis (in the table on the way down), with it the other way above. So every
        IK solution of the turn pose is tried (the nearest to q_ap first, then its wrist
        joints a whole turn round, then the other branches by `BranchKeepingIk`'s weighted
        distance), each with a Cartesian turn and the vertical lowering from where it ends;
        only when none works does the arm turn in joint space to the lowering's start in the
        release's own branch (segment `turn_joint`, checked like any other motion)."""
        first_error = None
        for q in self._starts(label, "turn pose above the release", kf.X_turn, q_ap):
            try:
                turn = self.cartesian_run(label, "turn", lambda u: rotation_about_y(kf.X_turn, kf.turn_angle * u),
                                          max(1, int(math.ceil(abs(kf.turn_angle) / self.config.turn_step))), q)
                lower = self.line(label, "lower", kf.X_above_release, kf.X_release, turn.q[-1])
                return q, turn, lower
            except PlanningError as e:
                first_error = first_error or e
        # No branch turns and lowers on a Cartesian path: the release's own branch, reached
        # in joint space at the clear height.
        try:
            q_release = self._solve(label, "release", kf.X_release, q_ap)
            q_top = self._solve(label, "above-release", kf.X_above_release, q_release)
            lower = self.line(label, "lower", kf.X_above_release, kf.X_release, q_top)
            q_turn = self._solve(label, "turn pose above the release", kf.X_turn, q_ap)
        except PlanningError:
            solve_all = getattr(self.ik, "solve_all", None)
            if solve_all is not None:
                try:
                    solve_all(kf.X_release)
                except PlanningError as e:
                    raise PlanningError(f"{label}, release: {e}") from None
            raise first_error from None
        log.info("%s: no IK branch turns the wrist on a Cartesian path (%s); turning in joint space", label,
                 first_error)
        return q_turn, self.transit(label, "turn_joint", q_turn, q_top), lower

    def _starts(self, label: str, what: str, X: RigidTransform, q_near: np.ndarray) -> list[np.ndarray]:
        """IK solutions at X to start a Cartesian path from: the ik's choice near q_near,
        its whole-turn variants, then the other closed-form branches (each at its 2 pi shift
        nearest q_near, within the limits): first the wrist branches of its shoulder and
        elbow, then the others, each group nearest first in the ik's joint weights. Near the
        base both shoulder branches reach a pose and the nearest can be the one whose path
        meets a singularity."""
        q0 = self._solve(label, what, X, q_near)
        out = [q0] + self._other_turns(q0)
        solve_all = getattr(self.ik, "solve_all", None)
        if solve_all is None:
            return out
        try:
            sols = solve_all(X)
        except (PlanningError, TypeError):
            return out
        w = np.asarray(getattr(self.ik, "weights", np.ones(len(q0))), dtype=float)
        ref = np.asarray(q_near, dtype=float)
        others = []
        for sol in np.atleast_2d(sols):
            q = sol + 2 * np.pi * np.round((ref - sol) / (2 * np.pi))
            q = np.where(q < self._lower, q + 2 * np.pi, q)
            q = np.where(q > self._upper, q - 2 * np.pi, q)
            if np.any(q < self._lower - 1e-9) or np.any(q > self._upper + 1e-9):
                continue
            if min(np.abs(q - p).max() for p in out + others) < 1e-6:
                continue
            others.append(q)
        # the same shoulder and elbow first (a short swing with the block held), nearest first
        others.sort(key=lambda q: (bool(np.abs(q[:3] - q0[:3]).max() > np.pi / 2),
                                   float(np.sum((w * (q - ref)) ** 2))))
        return out + others

    def _first_that_works(self, label: str, what: str, X: RigidTransform, q_near: np.ndarray, build, goal):
        """(q, build(q)) for the IK solution at X nearest q_near, or, if the Cartesian path
        `build` makes from it fails (a joint limit or a jump on the way), for the same
        solution with a wide-range joint turned by a whole turn (the wrist can wind up
        across moves; the other turn of it often has room where the nearest has none),
        then for the other IK branches at X (`_starts`).
        When every try fails and the path's goal (name, pose) itself is out of reach, the
        error says so."""
        starts = self._starts(label, what, X, q_near)
        try:
            return starts[0], build(starts[0])
        except PlanningError as first_error:
            for alt in starts[1:]:
                try:
                    return alt, build(alt)
                except PlanningError:
                    continue
            name, X_goal = goal
            solve_all = getattr(self.ik, "solve_all", None)
            if solve_all is not None:
                try:
                    solve_all(X_goal)
                except PlanningError as e:
                    raise PlanningError(f"{label}, {name}: {e}") from None
            raise first_error

    def _other_turns(self, q: np.ndarray) -> list[np.ndarray]:
        """q with one revolute joint turned by ±2 pi, within limits, wrist joints first."""
        out = []
        for j in reversed(range(len(q))):
            if not self._revolute[j]:
                continue
            for d in (2 * np.pi, -2 * np.pi):
                alt = q.copy()
                alt[j] += d
                if self._lower[j] - 1e-9 <= alt[j] <= self._upper[j] + 1e-9:
                    out.append(alt)
        return out

    def _solve(self, label: str, what: str, X: RigidTransform, q_near: np.ndarray) -> np.ndarray:
        try:
            return self.ik.solve(X, q_near)
        except PlanningError as e:
            raise PlanningError(f"{label}, {what}: {e}") from None

    def move_motion(self, index: int, label: str, kind: str, kf: MoveKeyframes, q_start: np.ndarray,
                    opening0: float, tilt0: float, block: str, hold: float = 0.0) -> TimedMotion:
        """The timed motion of one move, starting at rest at q_start with the gripper at
        (opening0, tilt0); with `hold` > 0 the arm rests that long (phase "hold") at the
        top of the lift, the block held."""
        g = self.gripper
        tilt_speed = TILT_SPEED
        items = self.move_items(label, kf, q_start)
        if hold > 0.0:
            i_lift = next(i for i, it in enumerate(items) if isinstance(it, _Segment) and it.name == "lift")
            items.insert(i_lift + 1, _Stop("hold", float(hold)))
        i_wait1 = 1
        i_close = items.index(next(it for it in items if isinstance(it, _Stop) and it.name == "close"))
        i_wait2 = max(i for i, it in enumerate(items) if isinstance(it, _Stop) and it.name == "wait")
        i_open = items.index(next(it for it in items if isinstance(it, _Stop) and it.name == "open"))
        pre_tilt = abs(kf.pickup_tilt - tilt0) / tilt_speed if g.can_tilt else 0.0
        pre_open = abs(kf.opening - opening0) / g.max_speed
        carry_tilt = abs(kf.release_tilt - kf.pickup_tilt) / tilt_speed if g.can_tilt else 0.0
        cache: dict = {}
        for _ in range(3):
            q_traj, duration, phases, length, stops = self.assemble(label, items, q_start, cache)
            t_desc = _phase_start(phases, "descend")
            t_lift_end = _phase_end(phases, "lift")
            t_lower = _phase_start(phases, "lower")
            need1 = max(pre_tilt, pre_open) - t_desc
            need2 = (t_lift_end + carry_tilt) - t_lower
            if need1 <= 1e-9 and need2 <= 1e-9:
                break
            if need1 > 1e-9:
                items[i_wait1] = _Stop("wait", items[i_wait1].duration + need1)
            if need2 > 1e-9:
                items[i_wait2] = _Stop("wait", items[i_wait2].duration + need2)
        t_close0, t_close1 = stops[i_close]
        t_open0, t_open1 = stops[i_open]
        # Gripper opening: approach opening set from the start, closed in `close`, opened in `open`.
        o_pts = [(0.0, opening0), (pre_open, kf.opening), (t_close0, kf.opening),
                 (t_close0 + abs(kf.opening - kf.grasp_command) / g.max_speed, kf.grasp_command),
                 (t_open0, kf.grasp_command), (t_open0 + abs(kf.opening - kf.grasp_command) / g.max_speed, kf.opening),
                 (duration, kf.opening)]
        opening = _ramp(o_pts)
        tilt_start = t_lift_end
        tilt_end = t_lift_end + carry_tilt
        if g.can_tilt:
            tilt = _ramp([(0.0, tilt0), (pre_tilt, kf.pickup_tilt), (tilt_start, kf.pickup_tilt),
                          (tilt_end, kf.release_tilt), (duration, kf.release_tilt)])
        else:
            tilt = _ramp([(0.0, 0.0), (duration, 0.0)])
        attachments = self._attachments(block, kf, t_close1, t_open0)
        phases = sorted(phases, key=lambda p: p.t0)
        if carry_tilt > 0:
            phases.append(Phase("tilt", tilt_start, tilt_end))  # overlaps the transit
        return TimedMotion(label=label, kind=kind, move_index=index, q=q_traj, opening=opening, tilt=tilt,
                           phases=tuple(phases), attachments=tuple(attachments), path_length=length)

    def plow_motion(self, index: int, label: str, X_start: RigidTransform, X_end: RigidTransform, z_clear: float,
                    q_start: np.ndarray, opening0: float, tilt0: float) -> TimedMotion:
        """The timed motion of a push ("plow", `core.righting.push_over`): the fingers closed
        and the pads untilted on the way, G goes down vertically at X_start from z_clear,
        pushes along the straight line to X_end (at the contact speed) and rises to z_clear
        again; the arm rests at both ends of the push."""
        g = self.gripper
        p0, p1 = X_start.translation(), X_end.translation()
        X_as = RigidTransform(X_start.rotation(), [p0[0], p0[1], z_clear])
        X_ae = RigidTransform(X_end.rotation(), [p1[0], p1[1], z_clear])
        q_as, descend = self._first_that_works(label, "above the push", X_as, q_start,
                                               lambda q: self.line(label, "descend", X_as, X_start, q),
                                               ("push", X_start))
        approach = self.transit(label, "approach", q_start, q_as)
        push = self.line(label, "push", X_start, X_end, descend.q[-1])
        push.contact = np.zeros(len(push.q))  # in contact all the way: the contact speed
        n = max(1, int(math.ceil(abs(z_clear - p1[2]) / self.config.cartesian_step)))
        up = X_ae.translation() - p1
        lift = self.cartesian_run(label, "lift", lambda u: RigidTransform(X_end.rotation(), p1 + up * u), n, push.q[-1])
        pre_close = abs(opening0 - g.min_opening) / g.max_speed
        pre_tilt = abs(tilt0) / TILT_SPEED if g.can_tilt else 0.0
        items = [approach, _Stop("wait", 0.0), descend, _Stop("rest", 0.0), push, _Stop("rest", 0.0), lift]
        for _ in range(2):
            q_traj, duration, phases, length, _ = self.assemble(label, items, q_start)
            need = max(pre_close, pre_tilt) - _phase_start(phases, "descend")
            if need <= 1e-9:
                break
            items[1] = _Stop("wait", items[1].duration + need)
        opening = _ramp([(0.0, opening0), (pre_close, g.min_opening), (max(duration, pre_close), g.min_opening)])
        tilt = _ramp([(0.0, tilt0), (pre_tilt, 0.0), (max(duration, pre_tilt), 0.0)]) if g.can_tilt else \
            _ramp([(0.0, 0.0), (duration, 0.0)])
        return TimedMotion(label=label, kind="plow", move_index=index, q=q_traj, opening=opening, tilt=tilt,
                           phases=tuple(sorted(phases, key=lambda p: p.t0)), path_length=length)

    def _attachments(self, block: str, kf: MoveKeyframes, t0: float, t1: float):
        fo = self.gripper.finger_offset
        return [Attachment(block, kf.piece, t0, t1, X_GB_at_tilt(kf.X_PB, kf.pickup_tilt, fo))]

    def home_motion(self, q_from: np.ndarray, q_home: np.ndarray, opening: float, tilt0: float) -> TimedMotion:
        label = "home"
        seg = self.transit(label, "home", q_from, q_home)
        tilt_time = abs(tilt0) / TILT_SPEED if self.gripper.can_tilt else 0.0
        q_traj, duration, phases, length, stops = self.assemble(label, [seg], q_from)
        if tilt_time > duration:
            q_traj, duration, phases, length, stops = self.assemble(label, [seg, _Stop("wait", tilt_time - duration)],
                                                                    q_from)
        tilt = _ramp([(0.0, tilt0), (tilt_time, 0.0), (duration, 0.0)])
        return TimedMotion(label=label, kind="home", move_index=None, q=q_traj,
                           opening=_ramp([(0.0, opening), (duration, opening)]), tilt=tilt,
                           phases=tuple(phases), path_length=length)


#: Knots a transit span is resampled at (cubic Hermite through its quintic, exact tangents).
TRANSIT_SUBKNOTS = 16


def _quadratic_slope(q: np.ndarray, s: np.ndarray, at: int) -> np.ndarray:
    """dq/ds at sample `at` (0, 1 or 2) of the quadratic through three samples."""
    h1, h2 = s[1] - s[0], s[2] - s[1]
    if at == 0:
        w = (-(2 * h1 + h2) / (h1 * (h1 + h2)), (h1 + h2) / (h1 * h2), -h1 / (h2 * (h1 + h2)))
    elif at == 1:
        w = (-h2 / (h1 * (h1 + h2)), (h2 - h1) / (h1 * h2), h1 / (h2 * (h1 + h2)))
    else:
        w = (h2 / (h1 * (h1 + h2)), -(h1 + h2) / (h1 * h2), (2 * h2 + h1) / (h2 * (h1 + h2)))
    return w[0] * q[0] + w[1] * q[1] + w[2] * q[2]


def _second_difference(q0, q1, q2, s0, s1, s2) -> np.ndarray:
    """d2q/ds2 at the middle of three samples (non-uniform spacing)."""
    h1, h2 = s1 - s0, s2 - s1
    return 2.0 * ((q2 - q1) / h2 - (q1 - q0) / h1) / (h1 + h2)


def _quintic(p0, p1, v0, v1, a0, a1, h: float, u: float):
    """Value and s-derivative at u in [0, 1] of the quintic Hermite over a span of length h."""
    u2, u3, u4, u5 = u * u, u ** 3, u ** 4, u ** 5
    H = (1 - 10 * u3 + 15 * u4 - 6 * u5, u - 6 * u3 + 8 * u4 - 3 * u5, 0.5 * u2 - 1.5 * u3 + 1.5 * u4 - 0.5 * u5,
         0.5 * u3 - u4 + 0.5 * u5, -4 * u3 + 7 * u4 - 3 * u5, 10 * u3 - 15 * u4 + 6 * u5)
    dH = (-30 * u2 + 60 * u3 - 30 * u4, 1 - 18 * u2 + 32 * u3 - 15 * u4, u - 4.5 * u2 + 6 * u3 - 2.5 * u4,
          1.5 * u2 - 4 * u3 + 2.5 * u4, -12 * u2 + 28 * u3 - 15 * u4, 30 * u2 - 60 * u3 + 30 * u4)
    terms = (p0, h * v0, h * h * a0, h * h * a1, h * v1, p1)
    value = sum(c * t for c, t in zip(H, terms))
    deriv = sum(c * t for c, t in zip(dH, terms)) / h
    return value, deriv


def _phase_start(phases: list[Phase], name: str) -> float:
    return min(p.t0 for p in phases if p.name == name)


def _phase_end(phases: list[Phase], name: str) -> float:
    return max(p.t1 for p in phases if p.name == name)


def _ramp(points: list[tuple[float, float]]) -> PiecewisePolynomial:
    """Piecewise-linear command through (t, value) points (sorted by t; a point at an
    earlier or equal time than its predecessor is dropped, except that the last value
    at a repeated time wins)."""
    ts, vs = [], []
    for t, v in sorted(points, key=lambda p: p[0]):
        if ts and t - ts[-1] < 1e-9:
            vs[-1] = v
            continue
        ts.append(t)
        vs.append(v)
    if len(ts) == 1:
        ts.append(ts[0] + 1e-3)
        vs.append(vs[0])
    return PiecewisePolynomial.FirstOrderHold(np.array(ts), np.array([vs]))


def plan_trajectories(plan, ik, q_start, X_WT: RigidTransform = RigidTransform(),
                      gripper: GripperConfig | str | None = None, limits: ArmLimits = ArmLimits(), *,
                      block_names: Mapping[str, str] | None = None, arm: ArmModel | None = None,
                      q_home=None, config: TrajectoryConfig | None = None,
                      build_seconds: list | None = None) -> list[TimedMotion]:
    """One TimedMotion per move of `plan` (an AssemblyPlan), then a go-home motion.

    `ik` is any object with `fk(q) -> X_WG` and `solve(X_WG, q_near) -> q` (the analytic
    UrIk or NumericalIk); `arm` is the plant, arm instance and tool frame Toppra times on
    (default: the ik's `plant`, `arm_instance`, `tool_frame`). The motions are continuous:
    each starts at rest where the previous one ended, the first at `q_start`; home is
    `q_home` (default q_start). The gripper starts open at the first move's opening with
    its pads level. `block_names` maps a piece to its block's model instance name
    (default "block_<piece>"). If `build_seconds` is a list, the wall time of building
    each motion is appended to it. PlanningError names the move when a pose is out of
    reach or a Cartesian segment cannot be followed.
    """
    config = config or TrajectoryConfig()
    g = gripper_config(plan.gripper) if gripper is None else (
        gripper_config(gripper) if isinstance(gripper, str) else gripper)
    if g.name != plan.gripper:
        raise PlanningError(f"trajectories: the plan is for gripper {plan.gripper!r}, not {g.name!r}")
    builder = _Builder(ik, _ik_tool(ik, arm), g, limits, config)
    kfs = plan_keyframes(plan, X_WT, g, config.keyframes)
    q = np.asarray(q_start, dtype=float)
    opening = kfs[0].opening if kfs else g.max_opening
    tilt = 0.0
    motions = []
    for i, (m, kf) in enumerate(zip(plan.moves, kfs)):
        w0 = time.perf_counter()
        label = f"move {i + 1} ({m.kind} {m.piece})"
        block = (block_names or {}).get(m.piece, f"block_{m.piece}")
        motion = builder.move_motion(i, label, m.kind, kf, q, opening, tilt, block)
        if build_seconds is not None:
            build_seconds.append(time.perf_counter() - w0)
        motions.append(motion)
        q = motion.q.value(motion.q.end_time()).ravel()
        opening, tilt = kf.opening, (kf.release_tilt if g.can_tilt else 0.0)
        log.info("%s: %.2f s, path %.2f m", label, motion.duration, motion.path_length)
    w0 = time.perf_counter()
    motions.append(builder.home_motion(q, np.asarray(q_start if q_home is None else q_home, float), opening, tilt))
    if build_seconds is not None:
        build_seconds.append(time.perf_counter() - w0)
    return motions


def time_move(move, piece: Piece, ik, q_start, gripper: GripperConfig | str, limits: ArmLimits = ArmLimits(), *,
              scene_top: float, unit: float = DEFAULT_UNIT, X_WT: RigidTransform = RigidTransform(),
              lift: float | None = None, hold: float = 0.0, block: str | None = None, arm: ArmModel | None = None,
              label: str | None = None, config: TrajectoryConfig | None = None) -> TimedMotion:
    """One `Move` timed on its own, not as part of a plan: approach from rest at `q_start`,
    descend, close, lift, [hold], transit, lower, open, retreat, as `plan_trajectories` times
    a plan's moves (same keyframes, paths, Toppra timing, gripper commands, attachment).

    `scene_top` is the highest point (table z) of any block during the move (the moved
    block where it lies and where it is put included: `keyframes.scene_tops` for a plan).
    `lift` (m) raises the top of the vertical segments to that height of G above the pickup
    (never below the move's own clear height); `hold` (s) rests the arm there with the
    block held (phase "hold"). The gripper starts open at the move's opening with its pads
    level. A pick demo is a move that puts the block back where it lay, with a lift and a
    hold. PlanningError names the move when a pose is out of reach.
    """
    config = config or TrajectoryConfig()
    g = gripper_config(gripper) if isinstance(gripper, str) else gripper
    if not (math.isfinite(hold) and hold >= 0.0):
        raise PlanningError(f"time_move: hold must be a finite duration >= 0 s, got {hold}")
    kf = move_keyframes(move, X_WT, g, scene_top, piece, unit=unit, config=config.keyframes)
    if lift is not None:
        if not (math.isfinite(lift) and lift > 0.0):
            raise PlanningError(f"time_move: lift must be a positive height (m), got {lift}")
        kf = with_clear_height(kf, max(kf.z_clear, float(kf.X_pickup.translation()[2]) + lift))
    builder = _Builder(ik, _ik_tool(ik, arm), g, limits, config)
    label = label or f"move ({move.kind} {move.piece})"
    return builder.move_motion(0, label, move.kind, kf, np.asarray(q_start, dtype=float), kf.opening, 0.0,
                               block or f"block_{move.piece}", hold=hold)
