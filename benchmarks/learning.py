"""Learning benchmark: the four losses on fixed budgets and seeds, through cc-train itself.

Each run is ``cc-train loss=<loss> env.name=<env> collector.total_frames=<budget> seed=<s>``
(or ``experiment=<loss>_paper`` with ``--paper``) in its own process, or, with ``--impl sb3``,
Stable-Baselines3 at the same preset's settings (``benchmarks.sb3_baseline``). After every
run the script merges its ``summary.json`` and evaluation curve into

* ``<out>/learning.json`` every run so far (earlier invocations' runs are kept);
* ``<out>/learning.md``   the table: final and best evaluation return per group, next to the
  Stable-Baselines3 figure and the published one where there is one;
* ``<out>/learning.png``  evaluation return against frames, one panel per environment.

A run's group is its environment, loss, ``--tag`` (for variants such as ``loss.n_step=3``) and
implementation. Not a test: it takes minutes to hours. Run from the repository root, e.g.::

    python -m benchmarks.learning --out benchmarks/results            # Pendulum, InvertedPendulum
    python -m benchmarks.learning --paper --losses td3 sac --envs HalfCheetah-v5 Hopper-v5 \
        --frames 100000 --seeds 0 1 --jobs 2
    python -m benchmarks.learning --paper --impl sb3 --losses td3 --envs Hopper-v5 --frames 100000
    python -m benchmarks.learning --paper --losses td3 --envs Hopper-v5 --frames 100000 \
        --tag n_step=3 -- loss.n_step=3
    python -m benchmarks.learning --paper --impl sb3 --losses td3 --envs Hopper-v5 --frames 100000 \
        --tag n_step=3 -- loss.n_step=3    # SB3's NStepReplayBuffer; overrides it cannot express are refused
    python -m benchmarks.learning --paper --losses sd3 --envs HalfCheetah-v5 --frames 100000 \
        --checkpoint-every 5000      # run again, after a stop, to go on from the last checkpoint

Runs longer than one sitting (SD3 at K=50 takes hours on one core) use ``--checkpoint-every``:
the run writes a checkpoint every so many frames, and the same command, given again, resumes a
run whose directory holds one (``resume=true``) instead of starting it over; a run already at
its budget is read, not run again.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

DEFAULT_BUDGETS = {"Pendulum-v1": 8_000, "InvertedPendulum-v5": 10_000}

#: published mean evaluation return at 100k environment steps, and where it comes from
PUBLISHED_100K = {
    ("HalfCheetah-v5", "td3"): (5514, "TD3 authors' curves, 10 seeds, v1"),
    ("Hopper-v5", "td3"): (659, "TD3 authors' curves, 10 seeds, v1"),
    ("HalfCheetah-v5", "sd3"): (6670, "SD3 authors' result files, 5 seeds, v2"),
    ("Hopper-v5", "sd3"): (1370, "SD3 authors' result files, 5 seeds, v2"),
}


#: the cc-train overrides the Stable-Baselines3 baseline can express, and its option for each
SB3_OPTIONS = {"loss.n_step": "--n-step"}


def sb3_options(extra: list[str]) -> list[str]:
    """``extra``'s cc-train overrides as the SB3 baseline's options; an override it has none for is an error.

    >>> sb3_options(["loss.n_step=3"])
    ['--n-step=3']
    >>> sb3_options(["replay.size=25000"])
    Traceback (most recent call last):
    ...
    ValueError: override 'replay.size=25000' has no Stable-Baselines3 counterpart; --impl sb3 takes only loss.n_step
    """
    options = []
    for override in extra:
        key, _, value = override.partition("=")
        if key not in SB3_OPTIONS:
            raise ValueError(f"override {override!r} has no Stable-Baselines3 counterpart; --impl sb3 takes only "
                             f"{', '.join(SB3_OPTIONS)}")
        options.append(f"{SB3_OPTIONS[key]}={value}")
    return options


def run_key(r: dict) -> tuple:
    return (r["env"], r["loss"], r.get("tag", ""), r.get("impl", "cc_torchrl"), r["seed"])


def read_curve(run_dir: Path) -> list[tuple[int, float]]:
    with open(run_dir / "logs" / "scalars" / "eval" / "return_mean.csv") as f:
        return [(int(float(r[0])), float(r[1])) for r in csv.reader(f)]


def _finished(run_dir: Path, frames: int) -> bool:
    """Whether ``run_dir`` holds a run that reached ``frames`` (its summary says so)."""
    summary = run_dir / "summary.json"
    return summary.exists() and json.loads(summary.read_text()).get("frames", 0) >= frames


def run_one(job: dict, out: Path, extra: list[str], threads: int | None) -> dict:
    """One training run in its own process; its summary with the curve, command and process time.

    With ``job["checkpoint_every"]`` the run checkpoints every so many frames and resumes from its
    directory's latest checkpoint if it has one (a run already at its budget is only read).
    """
    impl, loss, env, frames, seed, tag = (job[k] for k in ("impl", "loss", "env", "frames", "seed", "tag"))
    # the tag in a directory name Hydra reads as one string (n_step=3 -> n_step3; a comma would make a list)
    slug = re.sub(r"[^\w.-]+", "_", tag.replace("=", ""))
    name = f"{env}_{loss}{'_' + slug if tag else ''}_seed{seed}"
    run_dir = out / "runs" / (name if impl == "cc_torchrl" else f"{impl}_{name}")
    eval_every = job["eval_every"] or max(frames // 8, 1)
    every = job.get("checkpoint_every", 0)
    checkpoints = [f"checkpoint.every={every}"] if every else ["checkpoint.every=0", "checkpoint.final=false"]
    if impl == "cc_torchrl":
        preset = [f"experiment={loss}_paper"] if job["paper"] else [f"loss={loss}"]
        cmd = [
            sys.executable, "-m", "cc_torchrl.train", *preset, f"env.name={env}",
            f"collector.total_frames={frames}", f"seed={seed}", f"eval.every={eval_every}",
            f"eval.episodes={job['episodes']}", *checkpoints, f"hydra.run.dir={run_dir}", *extra,
        ]
        shown = "cc-train " + " ".join(a for a in cmd[3:] if not a.startswith("hydra.run.dir="))
        if every and any((run_dir / "checkpoints").glob("*")):  # a run stopped part-way: go on from its checkpoint
            cmd.append("resume=true")
    else:
        cmd = [
            sys.executable, "-m", "benchmarks.sb3_baseline", f"--algo={loss}", f"--env={env}",
            f"--frames={frames}", f"--seed={seed}", f"--eval-every={eval_every}",
            f"--episodes={job['episodes']}", *job["sb3_options"], f"--out={run_dir}",
        ]
        shown = "python -m " + " ".join(cmd[2:-1])
    env_vars = dict(os.environ)
    if threads:
        env_vars.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    start = time.perf_counter()
    if impl == "cc_torchrl" and every and _finished(run_dir, frames):
        cmd = None  # already at its budget: read, not run again
    result = subprocess.run(cmd, env=env_vars, capture_output=True, text=True) if cmd else None
    if result is not None and result.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{result.stderr[-4000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    summary.update(curve=read_curve(run_dir), process_s=round(time.perf_counter() - start, 1), command=shown,
                   impl=impl, tag=tag, seed=seed, loss=loss, env=env)
    return summary


def mean_std(values: list[float]) -> tuple[float, float]:
    mean = sum(values) / len(values)
    return mean, math.sqrt(sum((x - mean) ** 2 for x in values) / len(values))


def write_table(results: list[dict], path: Path) -> str:
    """The Markdown table of every group, written to ``path`` and returned.

    A cc_torchrl row carries the Stable-Baselines3 group of the same environment, loss and tag
    beside it; a Stable-Baselines3 group with no cc_torchrl row gets its own.
    """
    groups: dict[tuple[str, str, str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((r["env"], r["loss"], r.get("tag", ""), r.get("impl", "cc_torchrl")), []).append(r)

    def cell(runs: list[dict] | None) -> str:
        if not runs:
            return "–"
        mean, std = mean_std([r["eval_return_mean"] for r in runs])
        return f"{mean:.1f} ± {std:.1f} ({len(runs)})"

    rows = ["| env | loss | variant | seeds | frames | final eval return (mean ± std) | best | "
            "Stable-Baselines3, same settings (seeds) | published at 100k | wall s | frames/s |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (env, loss, tag, impl), runs in sorted(groups.items()):
        if impl != "cc_torchrl":
            if (env, loss, tag, "cc_torchrl") in groups:
                continue
            rows.append(f"| {env} | {loss} | {tag or '–'} | – | {runs[0]['frames']} | – | – | {cell(runs)} | "
                        f"{PUBLISHED_100K.get((env, loss), ('–',))[0]} | – | – |")
            continue
        best = max(r["best_eval_return"] for r in runs)
        wall = sum(r["wall_time_s"] for r in runs) / len(runs)
        fps = sum(r["fps"] for r in runs) / len(runs)
        plain = runs[0]["frames"] == 100_000 and not tag  # the papers ran the algorithm itself, no variant
        published = PUBLISHED_100K.get((env, loss), ("–",))[0] if plain else "–"
        rows.append(f"| {env} | {loss} | {tag or '–'} | {len(runs)} | {runs[0]['frames']} | "
                    f"{cell(runs).rsplit(' (', 1)[0]} | {best:.1f} | {cell(groups.get((env, loss, tag, 'sb3')))} | "
                    f"{published} | {wall:.0f} | {fps:.0f} |")
    lines = [
        "Written by `python -m benchmarks.learning` (the commands of each group's runs are below the table). "
        "Final and best deterministic evaluation return (mean ± std over seeds; Stable-Baselines3's with its "
        "number of seeds); runs shared a 2-core machine (two at a time on one thread each, or one alone on two), "
        "so wall times and frames/s are not speed figures.",
        "",
        *rows,
        "",
        "Commands (each group's seeds in braces):",
        "",
    ]
    for (env, loss, tag, impl), runs in sorted(groups.items()):
        seeds = sorted(r["seed"] for r in runs)
        command = re.sub(r" hydra\.run\.dir=\S+", "", runs[0].get("command", "–"))
        command = re.sub(r"(seed[= ])\d+", lambda m: m.group(1) + "{" + ",".join(map(str, seeds)) + "}", command)
        lines.append(f"- {env} {loss}{' ' + tag if tag else ''}{' (Stable-Baselines3)' if impl == 'sb3' else ''}: "
                     f"`{command}`")
    table = "\n".join(lines) + "\n"
    path.write_text(table)
    return table


def plot(results: list[dict], path: Path) -> None:
    """One panel per environment; in each, one line per loss and setting: the mean over its seeds with the
    bootstrap interval of that mean shaded, drawn as ``cc-report`` draws a group (SB3's dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cc_torchrl.report import CONFIDENCE, Group, ReportedRun, draw_groups

    envs = sorted({r["env"] for r in results})
    cols = min(len(envs), 2)
    rows = math.ceil(len(envs) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(7 * cols, 4.5 * rows), squeeze=False)
    for ax in axes.flat[len(envs):]:
        ax.set_visible(False)
    for ax, env in zip(axes.flat, envs):
        groups: dict[str, tuple[Group, bool]] = {}
        for r in sorted((r for r in results if r["env"] == env), key=run_key):
            sb3 = r.get("impl") == "sb3"
            label = " ".join(x for x in (r["loss"], r.get("tag", ""), "(SB3)" if sb3 else "") if x)
            group, _ = groups.setdefault(label, (Group({"setting": label}), sb3))
            group.runs.append(ReportedRun(Path(label), {}, r, tuple(map(tuple, r["curve"]))))
        draw_groups(ax, [g for g, _ in groups.values()], labels=list(groups),
                    styles=["--" if sb3 else "-" for _, sb3 in groups.values()])
        ax.set_title(f"{env}: mean over seeds, shaded {CONFIDENCE:.0%} bootstrap CI", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.learning", description=__doc__.splitlines()[0])
    parser.add_argument("--losses", nargs="+", default=["ddpg", "td3", "sac", "sd3"])
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_BUDGETS))
    parser.add_argument("--frames", type=int, default=None, help="one budget for every env (default: per env)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--impl", nargs="+", choices=["cc_torchrl", "sb3"], default=["cc_torchrl"])
    parser.add_argument("--paper", action="store_true", help="run experiment=<loss>_paper instead of loss=<loss>")
    parser.add_argument("--tag", default="", help="the variant's name in the table, e.g. n_step=3")
    parser.add_argument("--eval-every", type=int, default=None, help="frames between evaluations (default budget/8)")
    parser.add_argument("--episodes", type=int, default=5, help="episodes per evaluation")
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel (each then gets one thread)")
    parser.add_argument("--checkpoint-every", type=int, default=0,
                        help="frames between checkpoints; the same command resumes a stopped run (0: none)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("extra", nargs="*", help="further cc-train overrides, after --")
    args = parser.parse_args(argv)
    try:
        sb3_extra = sb3_options(args.extra) if "sb3" in args.impl else []
    except ValueError as e:
        parser.error(str(e))
    args.out.mkdir(parents=True, exist_ok=True)
    threads = 1 if args.jobs > 1 else None
    jobs = [dict(impl=impl, loss=loss, env=env, frames=args.frames or DEFAULT_BUDGETS.get(env, 10_000), seed=seed,
                 tag=args.tag, paper=args.paper, eval_every=args.eval_every, episodes=args.episodes,
                 checkpoint_every=args.checkpoint_every, sb3_options=sb3_extra)
            for seed in args.seeds for impl in args.impl for env in args.envs for loss in args.losses]
    store = args.out / "learning.json"
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_one, job, args.out, args.extra, threads) for job in jobs]
        for future in concurrent.futures.as_completed(futures):
            r = future.result()
            # read again: another invocation may have added runs since
            results = {run_key(x): x for x in json.loads(store.read_text())} if store.exists() else {}
            results[run_key(r)] = r
            store.write_text(json.dumps(list(results.values()), indent=2))
            write_table(list(results.values()), args.out / "learning.md")
            plot(list(results.values()), args.out / "learning.png")
            print(f"{r['impl']:<10} {r['env']:<22} {r['loss']:<5} {r['tag']} seed {r['seed']}  "
                  f"final {r['eval_return_mean']:8.1f}  best {r['best_eval_return']:8.1f}  {r['wall_time_s']:.0f} s",
                  flush=True)
    print(write_table(list(results.values()), args.out / "learning.md"))


if __name__ == "__main__":
    main()
