"""The closed loop's report (issue 10 item 6): perception and recovery in the time split and its
PNG, the recoveries in report.json (what was detected, what was done, how long it took), and
the detected blocks' outlines in the Meshcat replay.

The runs are tests/test_closed_loop.py's scenario (an L and a V standing on it, its `vl`
fixture) with one scenario fault each, run once per module through `run_closed_loop`:
with wrist depth and `relook`, the V is nudged 12 mm after the L's release and the look before
its pickup finds it; with ground truth, the L is nudged after its release, found at the final
look, the V taken out, the L re-placed and the V put back."""

import base64
import json
import re
import types

import cv2
import msgpack
import numpy as np
import pytest
from test_closed_loop import vl  # noqa: F401  (the two-block scenario fixture)

from soma_drake.closed_loop import run_closed_loop
from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import block_pose, cell_centres
from soma_drake.report.detection_overlay import outline_segments
from soma_drake.report.loop_split import loop_time_split, recovery_entries, viewed_piece
from soma_drake.report.records import LOOP_CATEGORIES, MotionRecord
from soma_drake.report.time_split_plot import COLOURS, plot_time_split, split_from_json
from soma_drake.station.scenario import load_scenario


def _with_faults(text: str, faults: str) -> str:
    return text[:-1] + ", faults: [%s]}" % faults


def _pixels(path, hex_colour: str) -> int:
    rgb = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB).reshape(-1, 3).astype(int)
    colour = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(rgb - colour).sum(axis=1) < 6).sum())


def _commands(html: str) -> list[dict]:
    chunks = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [msgpack.unpackb(base64.b64decode(c), raw=False, strict_map_key=False) for c in chunks]


@pytest.fixture(scope="module")
def depth_run(vl, tmp_path_factory):  # noqa: F811
    _, text = vl
    scenario = load_scenario(None, "default", _with_faults(text, "!Nudge {after_release: 1, block: V, dx: -0.012}"))
    out = tmp_path_factory.mktemp("depth_run")
    return run_closed_loop(scenario, out, perception="depth", planner_options={"relook": True}), out


@pytest.fixture(scope="module")
def truth_run(vl, tmp_path_factory):  # noqa: F811
    _, text = vl
    scenario = load_scenario(None, "default", _with_faults(text, "!Nudge {after_release: 1, dx: 0.008}"))
    out = tmp_path_factory.mktemp("truth_run")
    return run_closed_loop(scenario, out, perception="ground_truth", replay=False), out


# ---- the pieces of the report, on their own ------------------------------------------------
def test_outlines_are_the_creases_of_the_cubes_union():
    # A box of a x b x c units has 4 (a + b + c) unit edges; the V (an L of three cubes) an
    # L-hexagon of perimeter 8 top and bottom and six vertical edges.
    square = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)]
    for cells, n in (([(0, 0, 0)], 12), ([(0, 0, 0), (1, 0, 0)], 16), (square, 20), (SOMA["V"].cells, 22)):
        start, end = outline_segments(cells, 0.025, grow=0.0)
        assert start.shape == end.shape == (3, n), cells
        lengths = np.linalg.norm(end - start, axis=0)
        np.testing.assert_allclose(lengths, 0.025)
    # Grown about the centroid: a unit cube's outline lies just outside its faces.
    start, _ = outline_segments([(0, 0, 0)], 0.025, grow=0.04)
    assert np.abs(start - 0.0125).max() == pytest.approx(0.0125 * 1.04)


def test_viewed_piece_of_views_and_motions():
    pieces = ["V", "L", "Lx"]
    assert viewed_piece("survey closeup_V", pieces) == "V"
    assert viewed_piece("closeup_Lx_side2", pieces) == "Lx"
    assert viewed_piece("look L", pieces) == "L"
    assert viewed_piece("survey overview", pieces) is None and viewed_piece("survey done", pieces) is None


def _place(label, piece, index, t0, kind="place"):
    from soma_drake.motion.timed_motion import Phase

    phases = (Phase("approach", 0.0, 1.0), Phase("descend", 1.0, 1.5), Phase("close", 1.5, 1.8),
              Phase("lift", 1.8, 2.3), Phase("transit", 2.3, 4.0), Phase("lower", 4.0, 4.5),
              Phase("open", 4.5, 4.8), Phase("retreat", 4.8, 5.0))
    return MotionRecord(label, kind, piece, index, t0, t0 + 5.0, phases if kind == "place" else ())


def test_loop_split_puts_each_second_into_one_category():
    """Survey motions and the waits for their captures are perception (a close-up's of its
    block), the moves a recovery added are recovery, the re-made move that only replaces a
    planned one is not; everything adds up to the assembly time."""
    move = types.SimpleNamespace
    plan = (move(piece="L", kind="place"), move(piece="V", kind="place"))
    made = plan + (move(piece="V", kind="preposition"), move(piece="L", kind="place"), move(piece="V", kind="place"))
    records = [MotionRecord("survey overview", "survey", None, None, 0.0, 1.0),
               MotionRecord("survey closeup_V", "survey", None, None, 1.5, 2.0),  # 0.5 s wait for the overview
               MotionRecord("survey done", "survey", None, None, 2.2, 3.0),  # 0.2 s wait for the close-up
               _place("move 1 (place L)", "L", 0, 3.0), _place("move 2 (place V)", "V", 1, 8.0),
               _place("move 3 (preposition V)", "V", 2, 13.0, kind="preposition"),
               _place("move 4 (place L)", "L", 3, 18.0), _place("move 5 (place V)", "V", 4, 23.0),
               MotionRecord("home", "home", None, None, 28.5, 30.0)]
    timeline = ((0.0, "SURVEY_BLOCKS", ""), (3.0, "PLAN", ""), (3.0, "EXECUTE", ""),
                (8.0, "VERIFY", "move 1 (place L)"), (8.0, "EXECUTE", "L within 0.2 mm / 0.0 deg"),
                (13.0, "VERIFY", "move 2 (place V)"), (13.0, "EXECUTE", "V within 0.5 mm / 0.0 deg"),
                (13.0, "RECOVER", "final look: L 8.0 mm / 0.0 deg from its planned pose"),
                (13.0, "EXECUTE", "kept none; take out V; re-place L"), (23.0, "VERIFY", "move 4 (place L)"),
                (23.0, "EXECUTE", "L within 0.3 mm / 0.0 deg"), (28.0, "VERIFY", "move 5 (place V)"),
                (28.3, "EXECUTE", "V within 0.4 mm / 0.0 deg"), (28.3, "DONE", ""))
    captures = [types.SimpleNamespace(name="overview", t_capture=1.02, t_done=1.04, done=True),
                types.SimpleNamespace(name="closeup_V", t_capture=2.02, t_done=2.04, done=True)]
    split = loop_time_split(records, timeline, plan_moves=plan, made=made, pieces=["V", "L"], captures=captures)
    blocks = dict(split.blocks)
    assert list(blocks) == ["L", "V"]  # in the order they were first carried
    # The survey motions, the arm standing still while the planner surveys, the VERIFY of move 5.
    assert split.total["perception"] == pytest.approx((1.0 + 0.5 + 0.8) + (0.5 + 0.2) + 0.3)
    assert blocks["V"]["perception"] == pytest.approx(0.5 + 0.04 + 0.3)  # its close-up, its capture, its VERIFY
    assert split.total["recovery"] == pytest.approx(15.0) and blocks["L"]["recovery"] == pytest.approx(5.0)
    assert blocks["V"]["recovery"] == pytest.approx(10.0)
    assert blocks["L"]["grasp"] == pytest.approx(1.3) and blocks["V"]["grasp"] == pytest.approx(1.3)
    assert split.total["return"] == pytest.approx(2 * 1.2 + 1.5)
    assert sum(split.total.values()) + split.idle == pytest.approx(split.assembly_time) == pytest.approx(30.0)
    assert split.idle == pytest.approx(0.2)  # DONE, before the way home
    # The JSON round-trips (the PNG is drawn from it), with the loop's categories.
    data = split.to_json()
    assert data["categories"] == list(LOOP_CATEGORIES) and "perception_s" in data["per_block"][0]
    assert split_from_json(data).to_json() == data
    recovery = {"t": 13.0, "detected": "L 8.0 mm / 0.0 deg from its planned pose", "moves": 3, "replaced": ["L"],
                "taken_out": ["V"]}
    (entry,) = recovery_entries([recovery], records, timeline, plan_moves=plan, made=made)
    assert entry["piece"] == "L" and entry["where"] == "final look"
    assert [m["label"] for m in entry["moves_made"]] == ["move 3 (preposition V)", "move 4 (place L)",
                                                         "move 5 (place V)"]
    assert entry["back_in_place_t_s"] == 23.0 and entry["duration_s"] == pytest.approx(10.0)
    assert entry["restored_t_s"] == 28.3 and entry["extra_motion_s"] == pytest.approx(15.0)


# ---- real closed-loop runs -----------------------------------------------------------------
@pytest.mark.slow
def test_depth_run_reports_perception_per_block_and_the_recovery(depth_run):
    run, out = depth_run
    r = json.loads((out / "report.json").read_text())
    assert run.success and r["planner_state"] == "DONE", r["state_timeline"]
    split = r["time_split"]
    assert split["categories"] == list(LOOP_CATEGORIES) and "survey_s" not in split["total"]
    rows = {row["piece"]: row for row in split["per_block"]}
    # Each block: its look before the pickup (the arm's way there and the wait; a close-up too
    # where the overview was unsure of it).
    for piece in ("V", "L"):
        assert rows[piece]["perception_s"] > 0.5, rows[piece]
        assert rows[piece]["grasp_s"] > 0 and rows[piece]["recovery_s"] == 0.0
    # The total also holds the overview and the way back home after the survey.
    assert split["total"]["perception_s"] > sum(row["perception_s"] for row in rows.values()) + 1.0
    assert sum(split["total"][f"{k}_s"] for k in split["categories"] + ["idle"]) == \
        pytest.approx(split["assembly_time_s"], abs=1e-6)
    # The captures the planner asked for, and which of them the perception answered.
    # (each placement confirmed by a wrist view: "check L", "check V"; then the whole build)
    names = [c["name"] for c in r["captures"]]
    closeups = [n for n in names if n.startswith("closeup_")]
    assert names == ["overview"] + closeups + ["look L", "check L", "look V", "check V", "final look"]
    unsure = {b["piece"] for b in r["captures"][0]["blocks"] if b["ambiguous"] or b["confidence"] < 1.0}
    assert set(closeups) == {f"closeup_{p}" for p in unsure}  # only where the overview was unsure
    assert all(c["t_done_s"] >= c["t_capture_s"] for c in r["captures"])
    # The recovery: the V seen 12 mm off by the look before its pickup, its move re-made from there.
    (rec,) = r["recoveries"]
    assert rec["piece"] == "V" and rec["where"] == "before move 2" and rec["detected"].startswith("V 1")
    assert rec["replaced"] == [] and rec["taken_out"] == [] and rec["extra_motion_s"] == 0.0
    assert [m["label"] for m in rec["moves_made"]] == ["move 2 (place V)"]
    assert rec["back_in_place_t_s"] >= rec["moves_made"][-1]["t_end_s"]
    assert rec["duration_s"] == pytest.approx(rec["back_in_place_t_s"] - rec["t"])
    assert 2.0 < rec["duration_s"] < 10.0
    # The PNG: its size, and the perception colour drawn in the block rows and the whole-run bar.
    image = cv2.imread(str(out / "time_split.png"))
    assert image.shape == (600, 1000, 3)
    assert _pixels(out / "time_split.png", COLOURS["perception"]) > 3000


@pytest.mark.slow
def test_depth_run_replay_shows_each_detection_from_its_capture(depth_run, vl):  # noqa: F811
    run, out = depth_run
    scenario, _ = vl
    r = json.loads((out / "report.json").read_text())
    drawn = r["replay_detections"]
    captures = {c["name"]: c for c in r["captures"]}
    assert {(d["capture"], d["piece"]) for d in drawn} == {(name, b["piece"]) for name, c in captures.items()
                                                           for b in c["blocks"]}
    commands = _commands((out / "replay.html").read_text())
    objects = {c["path"] for c in commands if c.get("type") == "set_object"}
    tracks = {a["path"]: a["clip"]["tracks"] for c in commands if c.get("type") == "set_animation"
              for a in c["animations"]}
    for d in drawn:
        path = "/drake/" + d["path"]
        assert path in objects, path
        keys = next(t["keys"] for t in tracks[path] if t["name"] == ".visible")
        assert keys[0] == {"time": 0, "value": False}
        shown = [k["time"] for k in keys if k["value"]]
        assert len(shown) == 1 and abs(shown[0] - 64 * d["t_show_s"]) <= 1  # a frame at 64 fps
        if d["t_hide_s"] is not None:
            assert d["t_hide_s"] > d["t_show_s"] and keys[-1]["value"] is False
    # Each outline sits at its detection's pose: for the survey's last view of the L (not moved
    # yet), the cubes there are the plant's cubes of the L where the scenario put it, to a few mm.
    transforms = {c["path"]: np.array(c["matrix"]).reshape(4, 4).T for c in commands
                  if c.get("type") == "set_transform" and c["path"].startswith("/drake/detections/")}
    survey = [c["name"] for c in r["captures"] if c["name"] == "overview" or c["name"].startswith("closeup_")][-1]
    (path,) = [d["path"] for d in drawn if d["capture"] == survey and d["piece"] == "L"]
    seen = next(b for b in captures[survey]["blocks"] if b["piece"] == "L")
    X_det = block_pose(SOMA["L"], seen["label"], seen["x"], seen["y"], seen["yaw"], scenario.unit)
    np.testing.assert_allclose(transforms["/drake/" + path], X_det, atol=1e-9)
    (start,) = [b for b in scenario.block_layout() if b[0].name == "L"]
    X_true = block_pose(*start, scenario.unit)
    seen_cubes = cell_centres(SOMA["L"], X_det, scenario.unit)
    true_cubes = cell_centres(SOMA["L"], X_true, scenario.unit)
    gaps = np.linalg.norm(seen_cubes[:, None] - true_cubes[None], axis=2).min(axis=1)
    assert gaps.max() < 3e-3, gaps
    # The look at V after the nudge: its outline where the camera saw it, 12 mm from the survey's.
    look = next(b for b in captures["look V"]["blocks"] if b["piece"] == "V")
    before = next(b for b in captures[survey]["blocks"] if b["piece"] == "V")
    assert np.hypot(look["x"] - before["x"], look["y"] - before["y"]) == pytest.approx(0.012, abs=2e-3)


@pytest.mark.slow
def test_ground_truth_run_reports_the_moves_a_recovery_added(truth_run):
    run, out = truth_run
    r = json.loads((out / "report.json").read_text())
    assert run.success and r["planner_state"] == "DONE", r["state_timeline"]
    (rec,) = r["recoveries"]
    assert rec["piece"] == "L" and rec["replaced"] == ["L"] and rec["taken_out"] == ["V"], rec
    assert [(m["kind"], m["piece"]) for m in rec["moves_made"]] == [("preposition", "V"), ("place", "L"),
                                                                   ("place", "V")]
    assert 0 < rec["duration_s"] < rec["restored_duration_s"]
    rows = {row["piece"]: row for row in r["time_split"]["per_block"]}
    assert rows["L"]["recovery_s"] > 2.0 and rows["V"]["recovery_s"] > 4.0  # re-place L; take out and put back V
    assert r["time_split"]["total"]["recovery_s"] == pytest.approx(rec["extra_motion_s"], abs=1e-6)
    assert r["time_split"]["total"]["perception_s"] == 0.0  # the blocks read from the plant, at once
    assert r["captures"] == [] and r["replay_detections"] == []
    assert _pixels(out / "time_split.png", COLOURS["recovery"]) > 3000
    # The PNG drawn again from report.json's split is the same image.
    again = plot_time_split(split_from_json(r["time_split"]), out / "again.png",
                            title=f"vl, {r['gripper']} gripper, seed {r['seed']}, closed loop (ground_truth)")
    assert (cv2.imread(str(again)) == cv2.imread(str(out / "time_split.png"))).all()
