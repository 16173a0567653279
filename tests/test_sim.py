"""`python -m soma_drake.sim`: a short assembly end to end (two blocks), and its bad input.

The whole loop runs here: plan from the ground-truth layout, Toppra-timed trajectories with the
closed-form IK, Drake's collision check of every motion, the MotionController playing them into
the physics station, and the blocks read back from the plant. The long runs (every shape, both
grippers) are `python -m soma_drake.bench sim`.
"""

import dataclasses as dc
import subprocess
import sys

import numpy as np
import pytest

from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import cell_centres
from soma_drake.sim import main, run_assembly
from soma_drake.station.scenario import load_scenario



def _exit_code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as e:  # argparse's one-line errors
        return e.code


@pytest.fixture(scope="module")
def two_block_scenario(vl_files):
    pieces, target = vl_files
    text = "{pieces: %s, target_shape: %s, random_seed: 3}" % (pieces, target)
    scenario = load_scenario(None, "default", text)
    return dc.replace(scenario, cameras={}).validate(), text


@pytest.mark.slow
def test_two_blocks_are_built_within_2_mm_and_2_deg(two_block_scenario, tmp_path):
    scenario, _ = two_block_scenario
    result = run_assembly(scenario, tmp_path, replay=False)
    r = result.report
    assert result.success, r["per_block"]
    assert r["blocks"] == 2 and r["verified"] and r["min_clearance_m"] > 0
    # Independently of the report's own judgement: the plant's final poses against the plan.
    final = {b["piece"]: np.array(b["X_WB"]) for b in r["final_blocks"]}
    assert set(final) == {"V", "L"}
    for b in r["per_block"]:
        assert b["position_error_mm"] < 2.0 and b["angle_error_deg"] < 2.0
    top = {p: cell_centres(SOMA[p], X, scenario.unit)[:, 2].max() for p, X in final.items()}
    assert top["V"] == pytest.approx(1.5 * scenario.unit, abs=2e-3)  # one cube of the V on the L
    assert top["L"] == pytest.approx(0.5 * scenario.unit, abs=2e-3)
    assert r["simulated_assembly_time_s"] > 0 and r["path_length_m"] > 0 and r["planning_time_ms"] > 0
    split = r["time_split"]
    assert sum(split["total"][f"{k}_s"] for k in split["categories"] + ["idle"]) == \
        pytest.approx(split["assembly_time_s"], abs=1e-6)
    assert (tmp_path / "report.json").is_file() and (tmp_path / "time_split.png").stat().st_size > 10_000
    # The per-move record: one entry per carrying move, every checkpoint measured; a place
    # move's planned put-down (forward kinematics of the planned joints times the held X_GB)
    # is the plan's pose, so its final error is the per-block one.
    placed = {e["piece"]: e for e in r["placement_errors"] if e["kind"] == "place"}
    assert set(placed) == {"V", "L"}
    for b in r["per_block"]:
        e = placed[b["piece"]]
        assert {"grasped", "lowering", "released", "opened", "retreated", "final"} <= set(e)
        assert e["final"]["world_mm"] == pytest.approx(b["position_error_mm"], abs=1e-6)
        assert e["final"]["world_deg"] == pytest.approx(b["angle_error_deg"], abs=1e-6)
        assert e["grasped"]["in_hand_mm"] < 2.0
        # The servo's acceleration feedforward: the arm starts the descent on its planned pose
        # (it lagged 5.5 mm without); each block rests on full-height faces where it is placed
        # (the standing V sat 0.71 mm low with its side clearance under it).
        assert e["lowering"]["arm_mm"] < 1.0 and e["released"]["arm_mm"] < 1.0
        assert abs(e["final"]["dz_mm"]) < 0.3


@pytest.mark.parametrize("argv, needle", [
    (["--seed", "-1"], "--seed"),
    (["--shape", "no_such_shape"], "no_such_shape"),
    (["--gripper", "3dof"], "--gripper"),
    (["--scenario", "nosuch"], "no scenario named 'nosuch'"),
    (["--scenario_text", "{blocks: 5}"], "blocks"),
    (["--bogus"], "unrecognized arguments"),
])
def test_bad_input_is_one_line_and_exit_2(argv, needle, tmp_path, capsys):
    assert _exit_code(argv + ["--out", str(tmp_path / "out"), "--no-replay"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and needle in captured.err
    assert not (tmp_path / "out").exists()  # nothing made before the input was checked


def test_out_pointing_at_a_file_is_one_line(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = subprocess.run([sys.executable, "-m", "soma_drake.sim", "--out", str(f)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not a directory" in r.stderr


def test_an_unreachable_plan_names_the_move_before_anything_moves(two_block_scenario, tmp_path, capsys):
    """A build area out of the arm's reach: the planner refuses it, or the motion layer names
    the move; either way one line and exit 2, and no simulation runs."""
    _, text = two_block_scenario
    far = text[:-1] + ", build_area: [1.4, 0.0, 0.0]}"
    assert _exit_code(["--scenario_text", far, "--perception", "none", "--out", str(tmp_path), "--no-replay"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("reach" in err or "move" in err)
    assert not (tmp_path / "report.json").exists()
