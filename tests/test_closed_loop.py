"""The closed loop (soma_drake/closed_loop.py): its Diagram, a short run with ground truth and
with wrist depth, and a block moved after its placement that the loop finds and puts back.

Two blocks into a small target (an L and a V standing on it, as tests/test_sim.py's open loop).
Everything runs for real: the PlannerSystem plans, times and collision-checks each move inside
the simulation, the MotionController plays it into the physics station, and the judgement at
the end is read from the plant, independently of the planner's own checks."""

import dataclasses as dc
import json
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from soma_drake.closed_loop import make_closed_loop, run_closed_loop
from soma_drake.core.partial_build import check_placement
from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import cell_centres
from soma_drake.errors import ConfigError
from soma_drake.models.blocks import block_body
from soma_drake.sim import main
from soma_drake.station.scenario import load_scenario
from soma_drake.station.sim_station import station_plant



@pytest.fixture(scope="module")
def vl(vl_files):
    pieces, target = vl_files
    text = "{pieces: %s, target_shape: %s, random_seed: 3}" % (pieces, target)
    return load_scenario(None, "default", text), text

def _final(loop, root):
    plant = station_plant(loop.station)
    pc = plant.GetMyContextFromRoot(root)
    return {p: block_body(plant, plant.GetModelInstanceByName(f"block_{p}")).EvalPoseInWorld(pc).GetAsMatrix4()
            for p in ("V", "L")}


def _check_built(report, unit):
    """Independently of the planner: the plant's final cubes form the target (the L flat on the
    table, one cube of the V on it) and every block is within 2 mm / 2 deg of its planned pose."""
    final = {b["piece"]: np.array(b["X_WB"]) for b in report["final_blocks"]}
    top = {p: cell_centres(SOMA[p], X, unit)[:, 2].max() for p, X in final.items()}
    assert top["L"] == pytest.approx(0.5 * unit, abs=2e-3)
    assert top["V"] == pytest.approx(1.5 * unit, abs=2e-3)
    assert {b["piece"] for b in report["per_block"]} == {"V", "L"}
    for b in report["per_block"]:
        assert b["position_error_mm"] < 2.0 and b["angle_error_deg"] < 2.0, b


def test_the_loop_is_one_diagram_with_named_systems_and_ports(vl):
    scenario, _ = vl
    loop = make_closed_loop(scenario, "ground_truth")
    names = {loop.diagram.GetSubsystemByName(n).get_name() for n in ("station", "controller", "planner")}
    assert names == {"station", "controller", "planner"}
    outputs = {loop.diagram.get_output_port(i).get_name() for i in range(loop.diagram.num_output_ports())}
    assert {"planner.status", "planner.move", "controller.status"} <= outputs
    assert loop.diagram.num_input_ports() == 0  # closed: nothing comes from outside
    depth = make_closed_loop(scenario, "depth")
    assert depth.diagram.GetSubsystemByName("perception").get_name() == "perception"
    with pytest.raises(ConfigError, match="perception 'lidar'"):
        make_closed_loop(scenario, "lidar")


@pytest.mark.slow
def test_two_blocks_closed_loop_with_wrist_depth(vl, tmp_path):
    """The loose blocks come from the wrist camera's depth images: an overview and a close-up of
    each block the overview is unsure of (each block is looked at again before its pickup),
    each taken after a verified joint move to its pose (no teleporting)."""
    scenario, _ = vl
    run = run_closed_loop(scenario, tmp_path, perception="depth", replay=False)
    r = run.report
    assert run.success and r["planner_state"] == "DONE", r["state_timeline"]
    _check_built(r, scenario.unit)
    assert r["time_split"]["total"]["perception_s"] > 1.0  # the arm went to the survey poses and back
    plan_note = next(e["note"] for e in r["state_timeline"] if e["state"] == "PLAN")
    overview = r["captures"][0]
    assert overview["name"] == "overview"
    unsure = {b["piece"] for b in overview["blocks"] if b["ambiguous"] or b["confidence"] < 1.0}
    unsure |= {"V", "L"} - {b["piece"] for b in overview["blocks"]}  # not seen: a close-up of its spot
    closeups = [c["name"] for c in r["captures"] if c["name"].startswith("closeup_")]
    assert {n for n in closeups if n[len("closeup_"):] in ("V", "L")} == {f"closeup_{p}" for p in unsure
                                                                          if p in {b["piece"] for b in overview["blocks"]}}
    assert f"detected in {1 + len(closeups)} view" in plan_note, plan_note
    looks = [c["name"] for c in r["captures"] if c["name"].startswith("look ")]
    assert looks == ["look L", "look V"] or looks == ["look V", "look L"]  # each block seen again before its pickup
    assert r["perception_time_s"] > 0


def _push(plant, root, piece, dp):
    """Sets the block's pose in the plant's context: moved by dp (m, in W), as a knock would."""
    pc = plant.GetMyMutableContextFromRoot(root)
    body = block_body(plant, plant.GetModelInstanceByName(f"block_{piece}"))
    X = body.EvalPoseInWorld(pc)
    plant.SetFreeBodyPose(pc, body, RigidTransform(X.rotation(), X.translation() + np.asarray(dp)))


def _run(loop, triggers=(), max_time=90.0):
    """Steps the loop 20 ms at a time until the planner has finished and the arm played
    everything, then 0.5 s more for the blocks to settle. `triggers`: (when(status,
    planner_state, t) -> bool, act(plant, root_context)) pairs, each acted once, at the first
    step when() holds (a fault set in the plant's context; when also gets the time). Returns (the planner's state,
    the time each trigger acted or None, the root context)."""
    sim, root = loop.simulator, loop.simulator.get_mutable_context()
    sim.Initialize()
    plant = station_plant(loop.station)
    fired = [None] * len(triggers)
    while root.get_time() < max_time:
        sim.AdvanceTo(root.get_time() + 0.02)
        st, ps = loop.status(root), loop.planner_state(root)
        for i, (when, act) in enumerate(triggers):
            if fired[i] is None and when(st, ps, root.get_time()):
                act(plant, root)
                fired[i] = root.get_time()
        if st.finished and loop.controller.status(root).done:
            break
    sim.AdvanceTo(root.get_time() + 0.5)
    return loop.planner_state(root), fired, root


@pytest.mark.slow
def test_blocks_moved_before_their_pickup_and_after_their_placement_are_found_and_put_back(vl):
    """Two faults, set in the plant's context while the arm works:
    1. the V is pushed 12 mm along the table while the L is being placed: the look before its
       pickup finds it, and its move is re-planned from where it lies now;
    2. the L is pushed 6.7 mm across the table right after its placement was confirmed, while
       the V is carried next to it: the look at the build finds it, the V (placed after it, its
       cubes beside and over the L's) is taken out onto a free table spot, the L re-placed,
       the V put back."""
    scenario, _ = vl
    loop = make_closed_loop(scenario, "ground_truth")
    state, (nudged_at, moved_at), root = _run(loop, [
        (lambda st, ps, t: len(ps.made) == 1 and t > 1.0,
         lambda plant, root: _push(plant, root, "V", [-0.012, 0.0, 0.0])),
        (lambda st, ps, t: st.blocks_placed == 1 and len(ps.recoveries) == 1 and len(ps.made) == 2,
         lambda plant, root: _push(plant, root, "L", [0.006, -0.003, 0.0]))], max_time=60.0)
    assert nudged_at is not None and moved_at is not None and state.mode == "DONE", state.timeline
    assert len(state.recoveries) == 2, state.recoveries
    first, second = state.recoveries
    assert first["t"] > nudged_at and first["detected"].startswith("V 12.") and not first["replaced"]
    assert second["t"] > moved_at and second["detected"].startswith("L 6.")
    assert second["replaced"] == ["L"] and second["taken_out"] == ["V"]
    assert [(m.kind, m.piece) for m in state.made] == [("place", "L"), ("place", "V"), ("preposition", "V"),
                                                        ("place", "L"), ("place", "V")]
    # The V was picked where it lay after the push.
    assert state.made[1].pickup_X_TG[0, 3] == pytest.approx(state.plan.moves[1].pickup_X_TG[0, 3] - 0.012, abs=1e-3)
    # Read from the plant: both blocks where the plan put them.
    final = _final(loop, root)
    place = {m.piece: m.release_X_TB for m in state.made if m.kind == "place"}
    for p in ("V", "L"):
        assert check_placement(SOMA[p], place[p], final[p], unit=scenario.unit).ok, p


def test_relook_without_depth_is_one_line_and_exit_2(vl, tmp_path, capsys):
    _, text = vl
    assert main(["--scenario_text", text, "--perception", "ground_truth", "--no-relook", "--out", str(tmp_path / "o"),
                 "--no-replay"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--no-relook needs --perception depth" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_sim_command_runs_the_closed_loop_with_ground_truth(vl, tmp_path, capsys):
    scenario, text = vl
    code = main(["--scenario_text", text, "--perception", "ground_truth", "--out", str(tmp_path), "--no-replay"])
    out = capsys.readouterr().out
    assert code == 0 and "success: vl" in out, out
    r = json.loads((tmp_path / "report.json").read_text())
    assert r["perception"] == "ground_truth" and r["success"] and r["planner_state"] == "DONE"
    assert not r["recoveries"] and not r["timed_out"]
    _check_built(r, scenario.unit)
    states = [e["state"] for e in r["state_timeline"]]
    assert states[:3] == ["SURVEY_BLOCKS", "PLAN", "EXECUTE"] and states[-1] == "DONE"
    assert states.count("VERIFY") == 2
    assert r["min_clearance_m"] > 0 and r["simulated_assembly_time_s"] > 0


@pytest.mark.slow
def test_with_relook_a_block_pushed_after_the_survey_is_seen_again_before_its_pickup(vl):
    """Depth, `relook`: the V is pushed 12 mm along the table after the survey (while the L is
    carried); the wrist camera's fresh view from above it before its pickup finds it there,
    and its move is re-planned from the pose seen."""
    scenario, _ = vl
    loop = make_closed_loop(scenario, "depth", planner_options={"relook": True})
    state, (pushed_at,), root = _run(loop, [(lambda st, ps, t: len(ps.made) == 1 and ps.current is not None,
                                             lambda plant, root: _push(plant, root, "V", [-0.012, 0.0, 0.0]))],
                                     max_time=60.0)
    assert pushed_at is not None and state.mode == "DONE", state.timeline
    assert len(state.recoveries) == 1 and state.recoveries[0]["t"] > pushed_at
    assert state.recoveries[0]["detected"].startswith("V 1")  # 12 mm as the camera sees it
    looks = [s.motion.label for s in loop.controller.schedule(root) if s.motion.label.startswith("look ")]
    assert looks == ["look L", "look V"]
    final = _final(loop, root)
    place = {m.piece: m.release_X_TB for m in state.made if m.kind == "place"}
    for p in ("V", "L"):
        assert check_placement(SOMA[p], place[p], final[p], unit=scenario.unit).ok, p


def _lean(plant, root, piece="V"):
    """Sets the V leaning on the diagonal face of its hull (its plane vertical, 45 deg from
    lying flat, resting on two cube edges) where it lies, as a knock-over can leave it."""
    pc = plant.GetMyMutableContextFromRoot(root)
    body = block_body(plant, plant.GetModelInstanceByName(f"block_{piece}"))
    X = body.EvalPoseInWorld(pc).GetAsMatrix4()
    e = np.array([[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, math.sqrt(2.0)]]).T / math.sqrt(2.0)
    w = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]).T  # body (1, 1, 0) down, z along x_W
    R = w @ e.T
    unit = 0.025
    c = (np.array(SOMA[piece].cells, float) + 0.5).mean(axis=0) * unit
    p = X[:3, 3] + X[:3, :3] @ c - R @ c
    corners = cell_centres(SOMA[piece], np.eye(4), unit)
    low = min((R @ (q + np.array(d) * unit / 2))[2] for q in corners
              for d in [(i, j, k) for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
    p[2] = -low + 0.001
    plant.SetFreeBodyPose(pc, body, RigidTransform(RotationMatrix(R), p))


@pytest.mark.slow
def test_a_block_found_leaning_before_its_pickup_is_righted_and_built(vl):
    """Depth: after the survey the V is set leaning on its diagonal (45 deg, no face on the
    table). The look before its pickup sees it tilted and fits its 6-DoF pose; the loop takes
    it as it leans, with the 2-DOF fingertips turned by 45 deg, puts it down on a face on a
    free spot, and builds it from there; read from the plant, both blocks are in place."""
    scenario, _ = vl
    loop = make_closed_loop(scenario, "depth")
    state, (leant_at,), root = _run(loop, [(lambda st, ps, t: len(ps.made) == 1 and ps.current is not None,
                                            lambda plant, root: _lean(plant, root))], max_time=60.0)
    assert leant_at is not None and state.mode == "DONE", state.timeline
    (rec,) = state.recoveries
    assert rec["detected"] == "V lies tilted where the look before its pickup saw it" and rec["righted"] == ["V"]
    assert abs(rec["tilt_deg"]["V"] - 45.0) < 3.0, rec  # the record says how far over it was seen
    kinds = [(m.kind, m.piece) for m in state.made]
    assert kinds == [("place", "L"), ("preposition", "V"), ("place", "V")], kinds
    righting = state.made[1]
    assert abs(abs(math.degrees(righting.pickup_tilt - righting.release_tilt)) - 45.0) < 3.0
    final = _final(loop, root)
    place = {m.piece: m.release_X_TB for m in state.made if m.kind == "place"}
    for p in ("V", "L"):
        assert check_placement(SOMA[p], place[p], final[p], unit=scenario.unit).ok, p


@pytest.mark.slow
def test_depth_confirms_each_placement_from_the_wrist_view_and_finds_a_block_taken_away(vl):
    """Depth: every VERIFY is a build check of a wrist view (the plant is not read). The L is
    taken 10 cm away across the table just as the view that should confirm it is taken: the
    check sees it missing, a fresh survey finds it where it lies, and the rest is re-planned
    from there; the V's placement is then confirmed by its own view."""
    scenario, _ = vl
    loop = make_closed_loop(scenario, "depth")
    state, (taken_at,), root = _run(loop, [(lambda st, ps, t: ps.mode == "VERIFY" and ps.check_phase == "wait",
                                            lambda plant, root: _push(plant, root, "L", [0.0, 0.10, 0.0]))])
    assert taken_at is not None and state.mode == "DONE", state.timeline
    first = state.checks[0]
    assert first["piece"] == "L" and first["verdict"] == "wrong" and first["t"] >= taken_at
    assert len(state.recoveries) == 1 and state.recoveries[0]["detected"].startswith("L out of place")
    notes = [n for _, m, n in state.timeline]
    assert "recovery: a fresh survey of the table" in notes
    assert [(c["piece"], c["verdict"]) for c in state.checks[1:]] == [("L", "ok"), ("V", "ok"), ("", "ok")]
    assert [(m.kind, m.piece) for m in state.made] == [("place", "L"), ("place", "L"), ("place", "V")]
    # The second L was picked where it lay after being taken away from its place (10 cm along y).
    placed_at = cell_centres(SOMA["L"], state.made[0].release_X_TB, scenario.unit).mean(axis=0)
    picked_at = cell_centres(SOMA["L"], loop.planner._pickup_X_TB(state.made[1]), scenario.unit).mean(axis=0)
    np.testing.assert_allclose(picked_at - placed_at, [0.0, 0.10, 0.0], atol=3e-3)
    final = _final(loop, root)
    place = {m.piece: m.release_X_TB for m in state.made if m.kind == "place"}
    for p in ("V", "L"):
        assert check_placement(SOMA[p], place[p], final[p], unit=scenario.unit).ok, p


def test_depth_locates_a_block_off_its_place_in_the_build_and_places_it_again(vl):
    """Depth: the V is pushed 3.5 mm across the L it stands on just as the view that should
    confirm it is taken. The check sees it off; a fit of the V in the same view finds where it
    is (`perception.build_locate`), no fresh survey is needed, and the V is taken from there
    and put down again where the plan wants it; its own view then confirms it."""
    scenario, _ = vl
    loop = make_closed_loop(scenario, "depth")
    state, (pushed_at,), root = _run(loop, [
        (lambda st, ps, t: ps.mode == "VERIFY" and ps.check_phase == "wait" and ps.current.piece == "V",
         lambda plant, root: _push(plant, root, "V", [0.0, 0.0035, 0.0]))])
    assert pushed_at is not None and state.mode == "DONE", state.timeline
    check = next(c for c in state.checks if c["piece"] == "V")
    assert check["verdict"] == "wrong" and check["t"] >= pushed_at
    fit = next(f for f in check["located"] if f["piece"] == "V")
    assert fit["explains_view"] and fit["offset"][1] == pytest.approx(0.0035, abs=0.0008), fit
    assert len(state.recoveries) == 1
    first = state.recoveries[0]
    assert "located in the wrist view" in first["detected"] and first["replaced"] == ["V"], first
    notes = [n for _, m, n in state.timeline]
    assert "recovery: a fresh survey of the table" not in notes
    assert [(m.kind, m.piece) for m in state.made] == [("place", "L"), ("place", "V"), ("place", "V")]
    # Taken again where the fit found it: the pickup frame moved with the block across the
    # grasp axis y_G (along it the closing pads centre the block), by the push to within the
    # fit's error (~1 mm with the station's depth noise).
    moved = state.made[2].pickup_X_TG[:3, 3] - state.made[1].release_X_TG[:3, 3]
    y_G = state.made[2].pickup_X_TG[:3, 1]
    across = moved - (moved @ y_G) * y_G
    push = np.array([0.0, 0.0035])
    np.testing.assert_allclose(across[:2], push - (push @ y_G[:2]) * y_G[:2], atol=1.2e-3)
    assert [(c["piece"], c["verdict"]) for c in state.checks[-2:]] == [("V", "ok"), ("", "ok")]  # + the final look
    final = _final(loop, root)
    place = {m.piece: m.release_X_TB for m in state.made if m.kind == "place"}
    for p in ("V", "L"):
        assert check_placement(SOMA[p], place[p], final[p], unit=scenario.unit).ok, p


def test_depth_recovers_from_a_scenario_fault_through_the_command_line(vl, tmp_path, capsys):
    """The CI loop with an injected fault, as a user runs it: two blocks, wrist depth with the
    station's sensor noise, and a scenario `faults:` entry that pushes the V 4 mm across the L
    once the arm has left it. The wrist views see it off (its own check or the final look at
    the whole build), locate it in the build, and it is re-placed without a reset; the plant
    then has both blocks in place."""
    scenario, text = vl
    faulty = text[:-1] + ", faults: [!Nudge {after_release: 2, block: V, dx: 0.0, dy: 0.004, arm_clearance: 0.05}]}"
    code = main(["--scenario_text", faulty, "--out", str(tmp_path), "--no-replay"])  # depth is the default
    out = capsys.readouterr().out
    assert code == 0 and "success: vl" in out, out
    r = json.loads((tmp_path / "report.json").read_text())
    assert r["perception"] == "depth" and r["planner_state"] == "DONE" and not r["timed_out"]
    (fault,) = r["faults"]
    assert fault["kind"] == "nudge" and fault["block"] == "block_V", fault
    assert len(r["recoveries"]) >= 1 and "located in the wrist view" in r["recoveries"][0]["detected"], r["recoveries"]
    assert r["recoveries"][0]["replaced"] == ["V"]
    _check_built(r, scenario.unit)


@pytest.mark.slow
def test_a_block_nudged_past_the_fits_reach_is_found_in_the_build_area_and_moved_first(vl, tmp_path, capsys):
    """The L, the build's first block, is pushed 30 mm and turned 0.2 rad once the arm has left
    it: past the wide fit's 25 mm / 20 deg, so the build check cannot locate it and a fresh
    survey finds it, lying in the build area. The re-plan moves it before anything else
    (`core.layout.near_target`, `plan_rest`), and the plant then has both blocks in place."""
    scenario, text = vl
    faulty = text[:-1] + (", faults: [!Nudge {after_release: 1, block: L, dx: 0.0, dy: 0.03, dyaw: 0.2, "
                          "arm_clearance: 0.05}]}")
    code = main(["--scenario_text", faulty, "--out", str(tmp_path), "--no-replay"])
    out = capsys.readouterr().out
    assert code == 0 and "success: vl" in out, out
    r = json.loads((tmp_path / "report.json").read_text())
    notes = [e["note"] for e in r["state_timeline"]]
    assert "recovery: a fresh survey of the table" in notes, notes
    rec = next(x for x in r["recoveries"] if x.get("moved_first"))
    assert rec["moved_first"] == ["L"] and "L lying in the build area moved first" in rec["action"], rec
    _check_built(r, scenario.unit)


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["!DroppedDepth {after_release: 1}", "!NoiseBurst {after_release: 1}",
                                   "!LateFrame {after_release: 1}"])
def test_a_camera_fault_hits_the_first_capture_after_its_trigger_and_the_loop_builds(vl, tmp_path, capsys, fault):
    """A camera fault acts on the frames the loop uses: armed at its trigger, it starts at the
    next capture the planner asks for (before, a 0.1 s window at the trigger missed every
    capture of a campaign's trials). A dropped frame, or a late one (its `depth_time` before the
    request), is taken again from the next frame."""
    scenario, text = vl
    code = main(["--scenario_text", text[:-1] + f", faults: [{fault}]}}", "--out", str(tmp_path), "--no-replay"])
    out = capsys.readouterr().out
    assert code == 0 and "success: vl" in out, out
    r = json.loads((tmp_path / "report.json").read_text())
    (f,) = r["faults"]
    first = min((c for c in r["captures"] if c["t_capture_s"] >= f["time"]), key=lambda c: c["t_capture_s"])
    assert f["capture_serial"] == first["serial"], (f, first)
    assert f["start_time"] <= first["t_capture_s"] < f["end_time"]
    if f["kind"] in ("dropped_depth", "late_frame"):  # answered from a frame after the fault's
        assert first["t_done_s"] >= f["end_time"] and first["blocks"], first
    _check_built(r, scenario.unit)


@pytest.mark.slow
def test_from_a_close_up_with_no_way_home_the_arm_retraces_the_survey_until_home():
    """1-DOF, stair, layout seed 2 (a campaign trial that failed on this): the survey ends at its
    second close-up, and from there, as from the first close-up, every route home folds the
    wrist into the forearm. The arm retraces its verified camera moves one at a time (the last
    close-up back to the first, the first back to the overview... ) until it is home, and the
    first move's transit starts there; the planner does not fail."""
    scenario = dc.replace(load_scenario(None, "default", ""), target_shape="stair", gripper="1dof",
                          random_seed=2).validate()
    loop = make_closed_loop(scenario, "depth")
    sim, root = loop.simulator, loop.simulator.get_mutable_context()
    sim.Initialize()
    batches = {}
    while root.get_time() < 8.0:
        sim.AdvanceTo(root.get_time() + 0.05)
        ps = loop.planner_state(root)
        batches[ps.batch.serial] = ps.batch.motions
        if ps.mode == "FAILED" or ps.made:
            break
    assert ps.mode != "FAILED", ps.timeline
    motions = [m for _, ms in sorted(batches.items()) for m in ms]
    labels = [m.label for m in motions]
    back = [i for i, lab in enumerate(labels) if lab == "back from the view"]
    assert len(back) >= 2, labels
    q_home = loop.planner.mm.q_home
    after = motions[back[-1]]
    q_end = np.asarray(after.q.value(after.q.end_time())).ravel()
    assert np.abs(q_end - q_home).max() < 1e-6 or any(
        np.abs(np.asarray(m.q.value(m.q.end_time())).ravel() - q_home).max() < 1e-6
        for m in motions[back[-1] + 1:] if m.label == "survey done"), labels
