"""GPU throughput: frames/s of ``cc-train`` for SAC and TD3 on HalfCheetah-v5 on a CUDA device, per update mode.

One prepared run for a machine with a GPU: each algorithm trains with ``device=cuda`` (the
replay storage, the networks, the update and the collector's batches on the GPU; the MuJoCo
environment on the CPU), 256-256 networks, batch 256, one update per collected frame, in four
modes: eager, ``compile=true`` (``torch.compile`` of the losses), ``cudagraphs=true`` (each
update pass captured in a CUDA graph) and both. The table puts each learning-phase rate (the
run's own ``train/fps`` rows after the warm-up, as in ``benchmarks/end_to_end.py``) next to the
published H100 figures for the same work: plain eager PyTorch SAC 127 and TD3 272 frames/s,
``torch.compile`` with CUDA graphs 725 and 936.

Refuses to run without a CUDA device (``--device cpu`` runs the same script on the CPU, to check
it). On the device, ``python -m pytest tests/trainers/test_cudagraphs.py -k on_cuda`` first checks
the captures themselves (captured steps equal to the checked ones, a NaN skipped in a replay,
cc-train with ``cudagraphs=true``); those tests are skipped where there is no CUDA device. Run from
the repository root::

    python -m benchmarks.gpu_throughput --markdown benchmarks/results/gpu_throughput.md
    python -m benchmarks.gpu_throughput --algos td3 --frames 10000 --warmup 2000
    python -m benchmarks.gpu_throughput --device cpu --frames 1200 --warmup 400   # a check of the script
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from benchmarks import _report
from benchmarks.end_to_end import learning_fps, run

#: published frames/s on an H100 at one update per frame: (eager, torch.compile + CUDA graphs)
PUBLISHED_H100 = {"sac": (127, 725), "td3": (272, 936)}


#: mode -> (compile, cudagraphs)
MODES = {"eager": (False, False), "compile": (True, False), "cudagraphs": (False, True),
         "compile+cudagraphs": (True, True)}


def command(algo: str, device: str, mode: str, frames: int, warmup: int, run_dir: Path) -> list[str]:
    compile, cudagraphs = MODES[mode]
    return [sys.executable, "-m", "cc_torchrl.train", f"loss={algo}", "env=halfcheetah", f"device={device}",
            f"compile={str(compile).lower()}", f"cudagraphs={str(cudagraphs).lower()}",
            f"collector.total_frames={frames}", f"collector.init_random_frames={warmup}",
            "network.hidden_sizes=[256,256]", "optim.batch_size=256", "optim.utd_ratio=1", "eval.episodes=0",
            "checkpoint.every=0", "checkpoint.final=false", "logger=csv", "logger.every=500", "health.enabled=false",
            f"hydra.run.dir={run_dir}"]


def markdown(rows: list[dict], device_name: str) -> str:
    lines = [
        f"Command: `{_report.command('benchmarks.gpu_throughput')}` (HalfCheetah-v5, 256-256, batch 256, one update "
        f"per frame; device: {device_name}).",
        "",
        "| algo | mode | frames | whole-process frames/s | learning-phase frames/s | published H100 eager | "
        "published H100 compile + CUDA graphs |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        eager, graphs = PUBLISHED_H100[r["algo"]]
        lines.append(f"| {r['algo'].upper()} | {r['mode']} | {r['frames']} ({r['warmup']} warm-up) | "
                     f"{r['fps']:.1f} | {r['learning_fps']:.1f} | {eager} | {graphs} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", choices=sorted(PUBLISHED_H100), default=["sac", "td3"])
    parser.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--warmup", type=int, default=5_000)
    parser.add_argument("--json", default=None)
    parser.add_argument("--markdown", default=None)
    args = parser.parse_args()
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error(f"--device={args.device} but torch sees no CUDA device; run it on a machine with a GPU "
                     "(or --device cpu to check the script)")
    name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "CPU"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for algo in args.algos:
            for mode in args.modes:
                run_dir = Path(tmp) / f"{algo}_{mode}"
                wall, _ = run(command(algo, args.device, mode, args.frames, args.warmup, run_dir))
                row = {"algo": algo, "mode": mode, "frames": args.frames,
                       "warmup": args.warmup, "fps": args.frames / wall,
                       "learning_fps": learning_fps(run_dir, args.warmup)}
                rows.append(row)
                print(f"{algo} {row['mode']:<18} {row['fps']:.1f} frames/s whole, {row['learning_fps']:.1f} learning",
                      flush=True)
    _report.write_results(args.json, rows, args.markdown, lambda: markdown(rows, name))


if __name__ == "__main__":
    main()
