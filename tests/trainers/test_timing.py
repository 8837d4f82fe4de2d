"""Where a run's time goes: the loop's clock, the shares it logs, the summary's sums."""

import csv
import json
import time

import pytest

from cc_torchrl.trainers.loop import train
from cc_torchrl.trainers.outputs import segment_summary
from cc_torchrl.trainers.timing import PHASES, PhaseClock, shares_text
from tests.conftest import compose_config, tiny


def test_the_clock_adds_each_block_to_its_step_and_to_the_window():
    clock = PhaseClock()
    for _ in range(2):
        with clock("update"):
            time.sleep(0.02)
    with clock("collect"):
        time.sleep(0.01)
    assert clock.seconds["update"] == pytest.approx(0.04, abs=0.015)
    assert clock.seconds["collect"] == pytest.approx(0.01, abs=0.01)
    time.sleep(0.02)  # untimed: the window's wall time grows, no step's does
    shares = clock.window_shares()
    assert set(shares) == {"update", "collect"}
    assert shares["update"] > shares["collect"] > 0 and sum(shares.values()) < 1
    with clock("collect"):
        time.sleep(0.01)
    second = clock.window_shares()  # a new window: update did not run in it
    assert second["update"] == 0 and second["collect"] > 0.5
    assert clock.seconds["collect"] == pytest.approx(0.02, abs=0.015)  # the totals keep counting


def test_the_clock_times_a_block_that_raises_and_refuses_an_unknown_step():
    clock = PhaseClock()
    with pytest.raises(KeyError), clock("store"):
        time.sleep(0.01)
        raise KeyError("x")
    assert clock.seconds["store"] >= 0.009
    with pytest.raises(ValueError, match=r"phase='train' is not a step of the loop; expected one of \['collect'"):
        clock("train")


def test_shares_text_orders_the_steps_and_names_the_rest():
    assert shares_text({"collect": 1.0, "update": 6.0, "report": 0.5}, 10.0) == \
        "update 60%, collect 10%, report 5%, other 25%"
    assert shares_text({}, 0.0) == "n/a"


def test_segment_summary_sums_the_steps_and_reads_older_segments():
    old = {"from_frames": 0, "to_frames": 100, "wall_time_s": 2.0, "fps": 50.0}  # written before the steps were timed
    new = {"from_frames": 100, "to_frames": 300, "wall_time_s": 3.0, "fps": 66.7,
           "phase_seconds": {"update": 2.0, "collect": 0.5}}
    again = {**new, "phase_seconds": {"update": 1.0, "evaluate": 0.25}}
    summary = segment_summary([old, new, again])
    assert summary["wall_time_s"] == 8.0 and summary["fps"] == pytest.approx(500 / 8.0, abs=0.01)
    assert summary["phase_seconds"] == {"update": 3.0, "collect": 0.5, "evaluate": 0.25}


def _rows(path):
    with open(path) as f:
        return [(int(float(frames)), float(value)) for frames, value in csv.reader(f)]


def test_a_run_logs_each_step_s_share_of_every_report_window(tmp_path):
    train(compose_config(tiny(["logger=csv"], "td3")), tmp_path)
    scalars = tmp_path / "logs" / "scalars"
    shares = {phase: dict(_rows(scalars / "time" / f"{phase}_share.csv"))
              for phase in PHASES if (scalars / "time" / f"{phase}_share.csv").exists()}
    assert {"collect", "store", "update", "evaluate", "checkpoint"} <= set(shares)
    fps_frames = [frames for frames, _ in _rows(scalars / "train" / "fps.csv")]
    assert list(shares["update"]) == fps_frames  # one row per report
    for frames in fps_frames:
        row = [shares[phase].get(frames, 0.0) for phase in shares]
        assert all(0 <= share <= 1 for share in row) and sum(row) <= 1 + 1e-6, (frames, row)
    assert all(share > 0 for share in shares["update"].values())  # every window after the warm-up updates
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["phase_seconds"] == summary["segments"][0]["phase_seconds"]
