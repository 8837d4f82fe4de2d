"""cc-report: a real (tiny) sweep compared, the grouping, the statistics, and each bad input."""

import json
import os
import statistics
from importlib.metadata import entry_points
from pathlib import Path

import pytest
import yaml
from matplotlib.image import imread

from cc_torchrl.report import ReportedRun, group_runs, load_run, main
from tests.cli import cc_train, python_m
from tests.conftest import TINY

# -- helpers ---------------------------------------------------------------------------------


def table_rows(text):
    """The Markdown table as a list of dicts (header -> cell)."""
    lines = [line for line in text.splitlines() if line.startswith("|")]
    cells = [[c.strip() for c in line.strip("|").split(" | ")] for line in lines]
    header, rows = cells[0], cells[2:]
    assert all(len(row) == len(header) for row in rows), text
    return [dict(zip(header, row, strict=True)) for row in rows]


def fake_run(path, seed, *, env="Pendulum-v1", loss="td3", final=-200.0, best=None, curve=None, frames=3000,
             fps=500.0, config=None):
    """A run directory as cc-train writes one: summary.json, .hydra/config.yaml, the CSV eval log."""
    path = Path(path)
    (path / ".hydra").mkdir(parents=True)
    curve = [(frames // 2, final - 10.0), (frames, final)] if curve is None else curve
    cfg = {"loss": {"name": loss, "gamma": 0.99, "policy_delay": 2 if loss == "td3" else 1},
           "env": {"name": env, "default_frames": 8000}, "optim": {"lr": 3e-4}, "network": {"hidden_sizes": [32, 32]},
           "seed": seed, "resume": False}
    for key, value in (config or {}).items():
        section, name = key.split(".")
        cfg[section][name] = value
    (path / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    if best is None:
        best = max((r for _, r in curve), default=final)
    summary = {"frames": frames, "wall_time_s": frames / fps, "fps": fps, "eval_return_mean": final,
               "eval_return_std": 0.0, "best_eval_return": best, "resumed_from_frames": 0, "seed": seed,
               "loss": loss, "env": env}
    (path / "summary.json").write_text(json.dumps(summary))
    if curve:
        csv = path / "logs" / "scalars" / "eval" / "return_mean.csv"
        csv.parent.mkdir(parents=True)
        csv.write_text("".join(f"{f},{r}\n" for f, r in curve))
    return path


def report(capsys, *args):
    """main(args) in this process: (exit status, stdout, stderr)."""
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def assert_png(path):
    assert Path(path).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100


# -- a real sweep ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """``cc-train -m loss=td3,sac seed=0,1`` with tiny runs (300 frames, evaluations at 150 and 300)."""
    root = tmp_path_factory.mktemp("sweep")
    sweep_dir = root / "multirun" / "day" / "time"
    drop = ("loss.num_samples", "checkpoint.every")
    overrides = [o for o in TINY if not o.startswith(drop)] + ["checkpoint.every=0"]
    result = cc_train("-m", "loss=td3,sac", "seed=0,1", *overrides, f"hydra.sweep.dir={sweep_dir}", cwd=root)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return sweep_dir


def test_report_of_a_real_sweep(sweep, capsys):
    status, out, err = report(capsys, sweep)
    assert status == 0, err
    text = (sweep / "report.md").read_text()
    assert out == text, "stdout shows the report written"
    assert "![learning curves](report.png)" in text
    assert_png(sweep / "report.png")

    summaries = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/summary.json"))]
    assert len(summaries) == 4
    rows = table_rows(text)
    assert [row["loss.name"] for row in rows] == ["td3", "sac"], "groups in sweep order, by the swept key alone"
    for row in rows:
        mine = [s for s in summaries if s["loss"] == row["loss.name"]]
        assert row["seeds"] == "0, 1"
        finals = [s["eval_return_mean"] for s in mine]
        bests = [s["best_eval_return"] for s in mine]
        assert row["final return"] == f"{statistics.fmean(finals):.1f}"
        assert row["best return"] == f"{statistics.fmean(bests):.1f}"
        assert row["frames"] == "300"
        assert row["frames/s"] == f"{statistics.fmean(s['fps'] for s in mine):.0f}"
        assert row["final IQM"] == "—", "no IQM from two seeds"
        for values, column in ((finals, "final 95% CI"), (bests, "best 95% CI")):
            low, high = (float(x) for x in row[column].strip("[]").split(", "))
            # a percentile-bootstrap interval of the mean lies within the values' range
            assert min(values) - 0.05 <= low <= high <= max(values) + 0.05, (row, values)


def test_python_m_with_output_paths(sweep, tmp_path):
    table, plot = tmp_path / "cmp.md", tmp_path / "figs" / "cmp.png"
    plot.parent.mkdir()
    result = python_m("cc_torchrl.report", str(sweep / "0"), str(sweep / "2"), "--table", str(table), "--plot",
                      str(plot), cwd=tmp_path, timeout=120)
    assert result.returncode == 0, result.stderr
    rows = table_rows(table.read_text())
    assert [(r["loss.name"], r["seeds"], r["final 95% CI"]) for r in rows] == [("td3", "0", "—"), ("sac", "0", "—")]
    assert "![learning curves](figs/cmp.png)" in table.read_text()
    assert_png(plot)


def test_console_script_is_declared():
    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "cc-report"]
    assert script.value == "cc_torchrl.report:main"


# -- grouping and statistics on made-up runs -------------------------------------------------


def test_grouping_by_differing_keys(tmp_path):
    runs = [load_run(fake_run(tmp_path / str(i), seed, loss=loss, config={"optim.lr": lr}))
            for i, (loss, lr, seed) in enumerate([("td3", 1e-3, 0), ("td3", 1e-3, 1), ("sac", 1e-3, 0),
                                                   ("td3", 3e-4, 0), ("sac", 1e-3, 1)])]
    keys, groups = group_runs(runs)
    # loss.policy_delay differs too, but follows from loss.name; seed and resume never group
    assert keys == ["loss.name", "optim.lr"]
    assert [(g.values, g.seeds) for g in groups] == [
        ({"loss.name": "td3", "optim.lr": 1e-3}, [0, 1]),
        ({"loss.name": "sac", "optim.lr": 1e-3}, [0, 1]),
        ({"loss.name": "td3", "optim.lr": 3e-4}, [0]),
    ]
    assert groups[0].label() == "loss.name=td3, optim.lr=0.001"


def test_a_key_swept_within_one_loss_is_shown(tmp_path):
    runs = [load_run(fake_run(tmp_path / str(i), 0, loss=loss, config={"loss.policy_delay": delay}))
            for i, (loss, delay) in enumerate([("td3", 2), ("td3", 3), ("sac", 1)])]
    keys, groups = group_runs(runs)
    assert keys == ["loss.name", "loss.policy_delay"]
    assert [g.label() for g in groups] == ["loss.name=td3, loss.policy_delay=2", "loss.name=td3, loss.policy_delay=3",
                                           "loss.name=sac, loss.policy_delay=1"]


def test_one_group_iqm_and_interval(tmp_path, capsys):
    finals = [-100.0, -200.0, -300.0, -1000.0]
    for seed, final in enumerate(finals):
        fake_run(tmp_path / "sweep" / str(seed), seed, final=final, fps=100.0 * (seed + 1))
    status, out, err = report(capsys, tmp_path / "sweep")
    assert status == 0, err
    (row,) = table_rows(out)
    assert row["group"] == "all runs" and row["seeds"] == "0, 1, 2, 3"
    assert row["final return"] == "-400.0"
    assert row["final IQM"] == "-250.0", "the mean of the middle two of four"
    low, high = (float(x) for x in row["final 95% CI"].strip("[]").split(", "))
    assert -1000.0 <= low < -400.0 < high <= -100.0
    assert row["frames/s"] == "250"
    assert_png(tmp_path / "sweep" / "report.png")


def test_one_seed_has_no_interval(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = fake_run(tmp_path / "run", 0, final=-123.45)
    status, out, err = report(capsys, run)
    assert status == 0, err
    (row,) = table_rows(out)
    shown = (row["final return"], row["final 95% CI"], row["best 95% CI"], row["final IQM"])
    assert shown == ("-123.5", "—", "—", "—")
    assert (tmp_path / "report.md").exists() and (tmp_path / "report.png").exists(), "a run given: outputs in cwd"


def test_identical_values_give_a_point_interval(tmp_path, capsys):
    for seed in range(2):
        fake_run(tmp_path / "s" / str(seed), seed, final=-50.0)
    status, out, _ = report(capsys, tmp_path / "s")
    (row,) = table_rows(out)
    assert row["final 95% CI"] == "[-50.0, -50.0]"


def test_mixed_environments_with_force(tmp_path, capsys):
    fake_run(tmp_path / "s" / "0", 0, env="Pendulum-v1")
    fake_run(tmp_path / "s" / "1", 0, env="Hopper-v5")
    status, out, err = report(capsys, tmp_path / "s", "--force")
    assert status == 0, err
    assert [r["env.name"] for r in table_rows(out)] == ["Pendulum-v1", "Hopper-v5"]


def test_run_without_csv_log_uses_its_final_point(tmp_path):
    run = load_run(fake_run(tmp_path / "r", 0, final=-80.0, curve=[]))
    assert isinstance(run, ReportedRun) and run.curve == ((3000, -80.0),)


# -- bad input: one line on stderr, exit 2, nothing written ----------------------------------


def _corrupt(path, text):
    (path / "summary.json").write_text(text)


BAD = {
    "not-json": (lambda p: _corrupt(p, '{"frames": 3'), ["summary.json", "not valid JSON"]),
    "not-an-object": (lambda p: _corrupt(p, "[1, 2]"), ["summary.json", "not an object"]),
    "missing-field": (lambda p: _corrupt(p, json.dumps({"seed": 0})), ["summary.json", "'frames'"]),
    "wrong-type": (lambda p: _corrupt(p, json.dumps({**json.loads((p / "summary.json").read_text()),
                                                     "frames": "many"})), ["frames='many'", "integer"]),
    "no-config": (lambda p: (p / ".hydra" / "config.yaml").unlink(), ["config.yaml", "missing"]),
    "bad-csv": (lambda p: (p / "logs/scalars/eval/return_mean.csv").write_text("1500,x\n"), ["return_mean.csv",
                                                                                             "line 1"]),
}


def _no_evaluations(path):
    _corrupt(path, json.dumps({**json.loads((path / "summary.json").read_text()), "eval_return_mean": None,
                               "best_eval_return": None}))


def _failed_in_a_sweep(path):
    (path / "summary.json").unlink()
    (path.parent / ".jobs").mkdir()
    (path.parent / ".jobs" / f"{path.name}.json").write_text(json.dumps({"num": 1, "code": 3}))


#: runs with nothing to report: (damage, the reason cc-report skips them for, the words of --strict's refusal)
UNFINISHED = {
    "no-summary": ((lambda p: (p / "summary.json").unlink()), "unfinished (no summary.json",
                   ["summary.json", "missing (the run did not finish?)"]),
    "failed": (_failed_in_a_sweep, "failed with exit 3", ["summary.json", "missing (the run failed with exit 3)"]),
    "no-evaluations": (_no_evaluations, "no evaluation (eval.episodes=?)", ["no evaluation return", "eval.episodes"]),
}


def assert_one_line_error(status, out, err, *needles):
    assert status == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cc-report: error: "), err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_run(tmp_path, capsys, case):
    damage, needles = BAD[case]
    fake_run(tmp_path / "s" / "0", 0)
    fake_run(tmp_path / "s" / "1", 1)
    damage(tmp_path / "s" / "1")
    assert_one_line_error(*report(capsys, tmp_path / "s"), os.path.join("s", "1"), *needles)
    assert not (tmp_path / "s" / "report.md").exists()


@pytest.mark.parametrize("case", sorted(UNFINISHED))
def test_a_run_with_nothing_to_report_is_skipped_and_named(tmp_path, capsys, case):
    damage, reason, _ = UNFINISHED[case]
    for seed in range(3):
        fake_run(tmp_path / "s" / str(seed), seed, final=-100.0 - seed)
    damage(tmp_path / "s" / "1")
    status, out, err = report(capsys, tmp_path / "s")
    assert status == 0, err
    skipped = os.path.join("s", "1")
    lines = err.strip().splitlines()
    assert lines[0].startswith("cc-report: skipped ") and f"{skipped}: {reason}" in lines[0], err
    assert lines[-1].endswith("(1 run skipped)"), err
    assert len(lines) == 2, err
    assert "Skipped 1 run with nothing to report: " in out and f"{skipped}: {reason}" in out
    (row,) = table_rows(out)
    assert row["seeds"] == "0, 2" and row["final return"] == "-101.0", row  # runs 0 and 2 only


@pytest.mark.parametrize("case", sorted(UNFINISHED))
def test_strict_refuses_a_run_with_nothing_to_report(tmp_path, capsys, case):
    damage, _, needles = UNFINISHED[case]
    fake_run(tmp_path / "s" / "0", 0)
    fake_run(tmp_path / "s" / "1", 1)
    damage(tmp_path / "s" / "1")
    assert_one_line_error(*report(capsys, tmp_path / "s", "--strict"), os.path.join("s", "1"), *needles)
    assert not (tmp_path / "s" / "report.md").exists()


def test_unfinished_runs_are_reported_from_their_logs_and_marked(tmp_path, capsys):
    """--unfinished: a run without summary.json (killed) is reported to its last logged evaluation; a failed
    run and an unfinished run with no evaluation logged are still skipped, each named."""
    for seed in range(3):
        fake_run(tmp_path / "s" / str(seed), seed, final=-100.0 - seed)
    killed = tmp_path / "s" / "1"
    (killed / "summary.json").unlink()
    (killed / "logs/scalars/eval/return_mean.csv").write_text("1000,-150.0\n2000,-120.0\n2000,-118.0\n")
    (killed / "logs/scalars/train").mkdir(parents=True)
    (killed / "logs/scalars/train/fps.csv").write_text("1000,450.0\n2000,400.0\n")
    fake_run(tmp_path / "s" / "3", 3)
    _failed_in_a_sweep(tmp_path / "s" / "3")
    fake_run(tmp_path / "s" / "4", 4, curve=[])
    (tmp_path / "s" / "4" / "summary.json").unlink()

    status, out, err = report(capsys, tmp_path / "s", "--unfinished")
    assert status == 0, err
    name = os.path.join("s", "1")
    lines = err.strip().splitlines()
    assert lines[0].startswith("cc-report: ") and lines[0].endswith(
        f"{name} is unfinished: reported from its evaluation log, to frame 2000"), err
    assert f"{os.path.join('s', '3')}: failed with exit 3" in lines[1], err
    assert f"{os.path.join('s', '4')}: unfinished (no summary.json" in lines[2] and "no evaluation in its logs" in lines[2]
    assert lines[-1].endswith("(2 runs skipped)") and len(lines) == 4, err
    (row,) = table_rows(out)
    assert row["seeds"] == "0, 1 (unfinished), 2", row
    # run 1: its last evaluation (the last row of a step wins), its best, its last logged frames per second
    assert row["final return"] == f"{statistics.fmean([-100.0, -118.0, -102.0]):.1f}"
    assert row["best return"] == f"{statistics.fmean([-100.0, -118.0, -102.0]):.1f}"
    assert row["frames"] == "2000–3000" and row["frames/s"] == f"{statistics.fmean([500.0, 400.0, 500.0]):.0f}"
    assert "Unfinished (no summary.json), reported from its evaluation log to the last evaluation: " in out
    assert f"{name} (frame 2000)." in out

    status, out, err = report(capsys, tmp_path / "s")  # without --unfinished: skipped, as before
    assert status == 0 and table_rows(out)[0]["seeds"] == "0, 2", err


def test_a_killed_real_run_is_reported_from_its_logs(sweep, tmp_path, capsys):
    """A real run's logs, its summary.json gone as when the process is killed after its last evaluation."""
    import shutil

    run = shutil.copytree(sweep / "0", tmp_path / "killed")
    summary = json.loads((run / "summary.json").read_text())
    (run / "summary.json").unlink()
    status, out, err = report(capsys, run, "--unfinished", "--table", tmp_path / "r.md")
    assert status == 0, err
    (row,) = table_rows(out)
    assert row["seeds"] == "0 (unfinished)" and row["frames"] == str(summary["frames"]), row
    assert row["final return"] == f"{summary['eval_return_mean']:.1f}", (row, summary)
    fps = (run / "logs/scalars/train/fps.csv").read_text().split()
    assert row["frames/s"] == (f"{float(fps[-1].split(',')[1]):.0f}" if fps else "—"), row


def test_nothing_left_once_skipped(tmp_path, capsys):
    fake_run(tmp_path / "s" / "0", 0)
    (tmp_path / "s" / "0" / "summary.json").unlink()
    status, out, err = report(capsys, tmp_path / "s")
    assert status == 2 and out == ""
    lines = err.strip().splitlines()
    assert lines[0].startswith("cc-report: skipped ") and f"{os.path.join('s', '0')}: unfinished" in lines[0], err
    assert lines[1].startswith("cc-report: error: nothing to report: 1 run found, all skipped"), err
    assert len(lines) == 2 and not (tmp_path / "s" / "report.md").exists()


def test_no_runs_found(tmp_path, capsys):
    (tmp_path / "empty" / "0").mkdir(parents=True)
    assert_one_line_error(*report(capsys, tmp_path / "empty"), "no runs found", "empty")


def test_no_such_directory(tmp_path, capsys):
    assert_one_line_error(*report(capsys, tmp_path / "nowhere"), "nowhere", "no such directory")


def test_mixed_environments_refused(tmp_path, capsys):
    fake_run(tmp_path / "s" / "0", 0, env="Pendulum-v1")
    fake_run(tmp_path / "s" / "1", 0, env="Hopper-v5")
    assert_one_line_error(*report(capsys, tmp_path / "s"), "Pendulum-v1", "Hopper-v5", "--force")
    assert not (tmp_path / "s" / "report.md").exists()


def test_bad_option(tmp_path, capsys):
    assert_one_line_error(*report(capsys, tmp_path, "--colour"), "unrecognized arguments: --colour")
