"""Learning benchmark: the four losses on fixed budgets and seeds, through cc-train itself.

Each run is ``cc-train loss=<loss> env.name=<env> collector.total_frames=<budget> seed=<s>``
in its own process; the script gathers every ``summary.json`` and evaluation curve and writes

* ``<out>/learning.md``   a table: final and best evaluation return, wall time, frames/s;
* ``<out>/learning.json`` the same numbers, and the curves;
* ``<out>/learning.png``  evaluation return against frames, one panel per environment.

Not a test: it takes minutes to hours. Run from the repository root, for example::

    python -m benchmarks.learning --out benchmarks/results            # the defaults below
    python -m benchmarks.learning --losses sac td3 --envs Pendulum-v1 --seeds 0 1 2 --jobs 2
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

DEFAULT_BUDGETS = {"Pendulum-v1": 8_000, "InvertedPendulum-v5": 10_000}


def run_one(loss: str, env: str, frames: int, seed: int, out: Path, extra: list[str], threads: int | None) -> dict:
    run_dir = out / "runs" / f"{env}_{loss}_seed{seed}"
    cmd = [
        sys.executable, "-m", "cc_torchrl.train", f"loss={loss}", f"env.name={env}",
        f"collector.total_frames={frames}", f"seed={seed}", f"eval.every={max(frames // 8, 1)}",
        "checkpoint.every=0", f"hydra.run.dir={run_dir}", *extra,
    ]
    env_vars = dict(os.environ)
    if threads:
        env_vars.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    start = time.perf_counter()
    result = subprocess.run(cmd, env=env_vars, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{result.stderr[-4000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    curve_file = run_dir / "logs" / "scalars" / "eval" / "return_mean.csv"
    with open(curve_file) as f:
        summary["curve"] = [(int(float(r[0])), float(r[1])) for r in csv.reader(f)]
    summary["process_s"] = round(time.perf_counter() - start, 1)
    summary["command"] = "cc-train " + " ".join(cmd[3:])
    return summary


def write_table(results: list[dict], path: Path) -> str:
    rows = ["| env | loss | seeds | frames | final eval return (mean ± std over seeds) | best | wall s | frames/s |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((r["env"], r["loss"]), []).append(r)
    for (env, loss), runs in sorted(groups.items()):
        finals = [r["eval_return_mean"] for r in runs]
        mean = sum(finals) / len(finals)
        std = math.sqrt(sum((x - mean) ** 2 for x in finals) / len(finals))
        best = max(r["best_eval_return"] for r in runs)
        wall = sum(r["wall_time_s"] for r in runs) / len(runs)
        fps = sum(r["fps"] for r in runs) / len(runs)
        rows.append(f"| {env} | {loss} | {len(runs)} | {runs[0]['frames']} | {mean:.1f} ± {std:.1f} | "
                    f"{best:.1f} | {wall:.0f} | {fps:.0f} |")
    table = "\n".join(rows) + "\n"
    path.write_text(table)
    return table


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({r["env"] for r in results})
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for r in sorted((r for r in results if r["env"] == env), key=lambda r: (r["loss"], r["seed"])):
            frames, returns = zip(*r["curve"], strict=True)
            ax.plot(frames, returns, marker=".", label=f"{r['loss']} seed {r['seed']}")
        ax.set_title(env)
        ax.set_xlabel("environment frames")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--losses", nargs="+", default=["ddpg", "td3", "sac", "sd3"])
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_BUDGETS))
    parser.add_argument("--frames", type=int, default=None, help="one budget for every env (default: per env)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel (each then gets one thread)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("extra", nargs="*", help="further cc-train overrides, after --")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    threads = 1 if args.jobs > 1 else None
    jobs = [(loss, env, args.frames or DEFAULT_BUDGETS.get(env, 10_000), seed)
            for env in args.envs for loss in args.losses for seed in args.seeds]
    results = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(run_one, *job, args.out, args.extra, threads): job for job in jobs}
        for future in concurrent.futures.as_completed(futures):
            r = future.result()
            results.append(r)
            print(f"{r['env']:<22} {r['loss']:<5} seed {r['seed']}  final {r['eval_return_mean']:8.1f}  "
                  f"best {r['best_eval_return']:8.1f}  {r['wall_time_s']:.0f} s", flush=True)
    (args.out / "learning.json").write_text(json.dumps(results, indent=2))
    print(write_table(results, args.out / "learning.md"))
    plot(results, args.out / "learning.png")


if __name__ == "__main__":
    main()
