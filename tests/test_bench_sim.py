"""`python -m soma_drake.bench sim`: a campaign of two tiny trials (two blocks into a small
target, as in tests/test_sim.py) on a Dask LocalCluster, with a seeded fault each; a trial
that raises is a failed trial, not a crashed campaign."""

import json

import pytest

from soma_drake.bench.__main__ import main
from soma_drake.bench.sim import TrialSpec, run_campaign



@pytest.fixture(scope="module")
def vl_text(vl_files):
    pieces, target = vl_files
    return "{pieces: %s, target_shape: %s}" % (pieces, target)

def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_campaign_of_two_trials_on_a_local_cluster(vl_text, tmp_path, capsys):
    out = tmp_path / "campaign.json"
    argv = ["sim", "--scenario_text", vl_text, "--grippers", "2dof", "--seeds", "2", "--seed0", "3",
            "--faults", "random", "--workers", "2", "--json", str(out), "--out", str(tmp_path / "trials")]
    code, stdout, stderr = _run(argv, capsys)
    data = json.loads(out.read_text())
    trials = data["trials"]
    assert [(t["shape"], t["gripper"], t["seed"]) for t in trials] == [("vl", "2dof", 3), ("vl", "2dof", 4)]
    assert data["campaign"]["where"] == "LocalCluster, 2 worker processes"
    assert data["campaign"]["trials"] == 2 and data["campaign"]["faults"] == "random"
    for t in trials:
        assert "error" not in t, t
        assert set(t) >= {"shape", "gripper", "seed", "faults", "success", "simulated_assembly_time_s",
                          "wall_time_s", "recoveries", "injected_faults", "worst_block_mm", "moves"}
        assert t["simulated_assembly_time_s"] > 0 and t["wall_time_s"] > 0 and t["moves"] >= 2
        # one seeded fault per trial, and the station fired it (the open loop does not recover)
        assert len(t["faults"]) == 1
        (fired,) = t["injected_faults"]
        assert fired["kind"] == t["faults"][0] and fired["time"] > 0
        report = json.loads((tmp_path / "trials" / f"vl_2dof_{t['seed']}" / "report.json").read_text())
        assert report["faults"] == t["injected_faults"]  # report.json records them too
    assert code == (0 if all(t["success"] for t in trials) else 1)
    assert "vl            2dof  success" in stdout and "2 trials (LocalCluster, 2 worker processes)" in stdout
    assert "trials: 100%" in stderr  # the progress bar over the trials


def test_a_trial_that_raises_is_a_failed_trial_through_dask():
    """Through the default LocalCluster, through a running cluster's --scheduler address, and
    in this process (--workers 0): the same row, and the campaign goes on."""
    from dask.distributed import LocalCluster

    bad = TrialSpec("cube", "2dof", 0, (), "{target_shape: no_such_shape}")
    rows, run = run_campaign([bad], workers=1, progress=False)
    (row,) = rows
    assert row["success"] is False and "no_such_shape" in row["error"] and "\n" not in row["error"]
    assert run["succeeded"] == 0 and run["where"] == "LocalCluster, 1 worker process"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        rows, run = run_campaign([bad], scheduler=cluster.scheduler_address, progress=False)
    assert rows[0]["error"] == row["error"] and run["where"] == f"scheduler {cluster.scheduler_address}, 1 workers"
    rows, run = run_campaign([bad], workers=0, progress=False)
    assert rows[0]["error"] == row["error"] and run["where"] == "in process"


@pytest.mark.parametrize("argv, needle", [
    (["--faults", "wobble"], "--faults: unknown fault(s) 'wobble'"),
    (["--faults", "noise_burst"], "faults[0] (noise_burst).camera: no depth camera 'cam_wrist'"),
    (["--workers", "-1"], "argument --workers: expected a whole number >= 0"),
    (["--shapes", "nope"], "--shapes: unknown library shape(s) nope"),
    (["--scenario_text", "{gripper: 3dof}"], "3dof"),
    (["--scheduler", "tcp://127.0.0.1:1", "--grippers", "2dof"], "--scheduler tcp://127.0.0.1:1: cannot connect"),
])
def test_bad_arguments_are_one_line_before_any_trial(argv, needle, capsys):
    code, out, err = _run(["sim", *argv], capsys)
    assert code == 2 and out == "" and len(err.splitlines()) == 1 and needle in err, (code, out, err)


@pytest.mark.slow
def test_a_closed_loop_trial_recovers_from_its_fault(vl_text, tmp_path, capsys):
    # --perception ground_truth: the trial runs the PlannerSystem's closed loop, which sees
    # the nudged block and re-places it (a recovery), where the open loop could not.
    out = tmp_path / "closed.json"
    text = vl_text[:-1] + ", faults: [!Nudge {after_release: 1, dx: 0.008}]}"
    argv = ["sim", "--scenario_text", text, "--grippers", "2dof", "--seeds", "1", "--seed0", "3",
            "--perception", "ground_truth", "--workers", "0", "--json", str(out)]
    code, stdout, _ = _run(argv, capsys)
    (t,) = json.loads(out.read_text())["trials"]
    assert t["perception"] == "ground_truth" and "error" not in t, t
    assert [f["kind"] for f in t["injected_faults"]] == ["nudge"]
    assert t["recoveries"] and t["success"] and code == 0, t
