"""GPU throughput: frames/s of ``cc-train`` for SAC and TD3 on HalfCheetah-v5 on a CUDA device, per update mode.

One prepared run for a machine with a GPU: each algorithm trains with ``device=cuda`` (the
replay storage, the networks, the update and the collector's batches on the GPU; the MuJoCo
environment on the CPU), 256-256 networks, batch 256, one update per collected frame, in four
modes: eager, ``compile=true`` (``torch.compile`` of the losses), ``cudagraphs=true`` (each
update pass captured in a CUDA graph) and both. The table puts each learning-phase rate (the
run's own ``train/fps`` rows after the warm-up, as in ``benchmarks/end_to_end.py``) next to the
published H100 figure for the same work: plain eager PyTorch SAC 127 and TD3 272 frames/s,
``torch.compile`` with CUDA graphs 725 and 936.

Each run is a ``cc-train`` process; with ``--run-timeout-s`` one that runs longer is stopped, and
its learning-phase rate is still read from the rows it logged (its whole-process rate is then
missing). A failed or stopped run is a row of the table that says so; the exit status is 1 if any
run failed or gave no figure. ``benchmarks.gpu_check`` runs this measurement, sized to a time
budget, after the device's facts and the CUDA graph tests: on a GPU machine, run that instead.

Refuses to run without a CUDA device (``--device cpu`` runs the same script on the CPU, to check
it; ``--hidden``, ``--batch-size`` and ``--log-every`` shrink such a check). Run from the
repository root::

    python -m benchmarks.gpu_throughput --markdown benchmarks/results/gpu_throughput.md
    python -m benchmarks.gpu_throughput --algos td3 --frames 10000 --warmup 2000
    python -m benchmarks.gpu_throughput --device cpu --algos td3 --modes eager --frames 300 --warmup 100 \\
        --log-every 100 --hidden 32 32 --batch-size 32 --json /tmp/gpu_throughput.json   # a check of the script
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _report
from benchmarks.end_to_end import learning_phase

#: published frames/s on an H100 at one update per frame: (eager, torch.compile + CUDA graphs)
PUBLISHED_H100 = {"sac": (127, 725), "td3": (272, 936)}

#: mode -> (compile, cudagraphs)
MODES = {"eager": (False, False), "compile": (True, False), "cudagraphs": (False, True),
         "compile+cudagraphs": (True, True)}

#: the sizes of the measured work (the published figures' own); other sizes are only for checking the script
HIDDEN, BATCH_SIZE, LOG_EVERY = [256, 256], 256, 500


def published(algo: str, mode: str) -> int | None:
    """The published H100 frames/s of the same work and mode, or None where none was published.

    >>> published("sac", "eager"), published("td3", "compile+cudagraphs"), published("td3", "compile")
    (127, 936, None)
    """
    eager, graphs = PUBLISHED_H100[algo]
    return {"eager": eager, "compile+cudagraphs": graphs}.get(mode)


def command(algo: str, device: str, mode: str, frames: int, warmup: int, run_dir: Path,
            hidden: list[int] = HIDDEN, batch_size: int = BATCH_SIZE, log_every: int = LOG_EVERY) -> list[str]:
    """The ``cc-train`` command of one run."""
    compile, cudagraphs = MODES[mode]
    return [sys.executable, "-m", "cc_torchrl.train", f"loss={algo}", "env=halfcheetah", f"device={device}",
            f"compile={str(compile).lower()}", f"cudagraphs={str(cudagraphs).lower()}",
            f"collector.total_frames={frames}", f"collector.init_random_frames={warmup}",
            f"network.hidden_sizes=[{','.join(map(str, hidden))}]", f"optim.batch_size={batch_size}",
            "optim.utd_ratio=1", "eval.episodes=0", "checkpoint.every=0", "checkpoint.final=false", "logger=csv",
            f"logger.every={log_every}", "health.enabled=false", f"hydra.run.dir={run_dir}"]


def check_commands(commands: list[list[str]]) -> None:
    """Compose and validate each ``cc-train`` command's config as cc-train would, without running it, so that a
    refused override fails here in a second and not minutes into a run.

    Raises:
        ValueError: one line naming the command's overrides and what cc-train said.
    """
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from cc_torchrl.configs import register_configs, validate

    register_configs()
    for cmd in commands:
        overrides = [a for a in cmd[3:] if not a.startswith("hydra.")]
        GlobalHydra.instance().clear()
        try:
            with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
                validate(compose("config", overrides=overrides))
        except Exception as err:  # noqa: BLE001 - Hydra's, OmegaConf's and cc-train's own errors alike
            reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise ValueError(f"cc-train refuses {' '.join(overrides)}: {reason}") from None
        finally:
            GlobalHydra.instance().clear()


def _stop(proc: subprocess.Popen) -> None:
    """End ``proc`` and whatever it started (its own process group), gently first."""
    for sig, wait in ((signal.SIGTERM, 5), (signal.SIGKILL, 5)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


def run_bounded(cmd: list[str], timeout_s: float | None) -> tuple[float, int | None, str]:
    """Run ``cmd`` for at most ``timeout_s`` seconds: ``(wall seconds, exit status or None if stopped, stderr tail)``.

    The command runs in its own process group, which is ended as a whole when its time is up.
    """
    start = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, text=True, start_new_session=True)
        try:
            code = proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            _stop(proc)
            code = None
        except BaseException:
            _stop(proc)
            raise
        wall = time.perf_counter() - start
        err.seek(0)
        return wall, code, err.read()[-3000:]


def measure(algo: str, mode: str, device: str, frames: int, warmup: int, run_dir: Path,
            timeout_s: float | None = None, hidden: list[int] = HIDDEN, batch_size: int = BATCH_SIZE,
            log_every: int = LOG_EVERY) -> dict:
    """One run and its row: whole-process and learning-phase frames/s, and what happened (``status``: ``done``,
    ``timed out`` or ``failed``, with ``detail``); a figure that could not be read is None."""
    cmd = command(algo, device, mode, frames, warmup, run_dir, hidden, batch_size, log_every)
    wall, code, stderr = run_bounded(cmd, timeout_s)
    wall = round(wall, 1)  # the row's figure and its detail text come from one number
    row = {"algo": algo, "mode": mode, "frames": frames, "warmup": warmup, "wall_s": wall,
           "fps": None, "learning_fps": None, "update_share": None, "published_h100": published(algo, mode)}
    if code == 0:
        row.update(status="done", detail=f"done in {wall:.0f} s", fps=frames / wall)
    elif code is None:
        row.update(status="timed out", detail=f"timed out after {timeout_s:.0f} s")
    else:
        lines = [line for line in stderr.strip().splitlines() if line.strip()]
        row.update(status="failed", detail=f"cc-train exited {code}: {lines[-1] if lines else 'no error output'}",
                   stderr=stderr)
        return row
    try:
        row["learning_fps"], row["update_share"] = learning_phase(run_dir, warmup)
    except (OSError, ValueError, ZeroDivisionError) as err:  # too few rows logged (a stopped run, or one too short)
        reason = (str(err).strip() or type(err).__name__).splitlines()[0].replace(str(run_dir), run_dir.name)
        row["detail"] += f"; no learning-phase figure ({reason})"
    else:
        if code is None:
            row["detail"] += " (learning-phase figure from the rows it logged)"
    return row


def table(rows: list[dict], compare: bool = True) -> list[str]:
    """The rows as a Markdown table, each learning-phase rate next to the published H100 figure of its mode (and,
    with ``compare``, their ratio: only for the published sizes on a CUDA device)."""
    lines = ["| algo | mode | frames | run | whole-process frames/s | learning-phase frames/s | update share | "
             "published H100 frames/s | learning phase / published |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]

    def num(value, fmt="{:.1f}"):
        return "–" if value is None else fmt.format(value)

    for r in rows:
        ref = r["published_h100"]
        ratio = r["learning_fps"] / ref if compare and ref and r["learning_fps"] is not None else None
        frames = f"{r['frames']} ({r['warmup']} warm-up)" if r["frames"] else "–"
        detail = r["detail"].replace("|", "/")  # a table cell
        lines.append(f"| {r['algo'].upper()} | {r['mode']} | {frames} | {detail} | {num(r['fps'])} | "
                     f"{num(r['learning_fps'])} | {num(r['update_share'], '{:.0%}')} | {num(ref, '{}')} | "
                     f"{num(ratio, '{:.2f}x')} |")
    return lines


def comparable(device: str, hidden: list[int], batch_size: int) -> bool:
    """Whether figures of this run compare with the published ones: the same sizes, on a CUDA device."""
    return device.startswith("cuda") and hidden == HIDDEN and batch_size == BATCH_SIZE


def work(hidden: list[int], batch_size: int) -> str:
    """The measured work in words, with a warning where the sizes are not the published figures'."""
    text = f"HalfCheetah-v5, {'-'.join(map(str, hidden))}, batch {batch_size}, one update per frame"
    if hidden != HIDDEN or batch_size != BATCH_SIZE:
        text += "; not the published figures' sizes (256-256, batch 256): a check of the script, not a measurement"
    return text


def markdown(rows: list[dict], device: str, device_name: str, hidden: list[int] = HIDDEN,
             batch_size: int = BATCH_SIZE) -> str:
    lines = [f"Command: `{_report.command('benchmarks.gpu_throughput')}` ({work(hidden, batch_size)}; "
             f"device: {device_name}).", "", *table(rows, comparable(device, hidden, batch_size))]
    return "\n".join(lines) + "\n"


def positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")
    return value


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.gpu_throughput", description=__doc__.splitlines()[0])
    p.add_argument("--algos", nargs="+", choices=sorted(PUBLISHED_H100), default=["sac", "td3"])
    p.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    p.add_argument("--device", default="cuda", help="cuda (default), cuda:N, or cpu to check the script")
    p.add_argument("--frames", type=positive, default=20_000)
    p.add_argument("--warmup", type=positive, default=5_000, help="random frames before learning")
    p.add_argument("--run-timeout-s", type=float, default=None, help="stop a run after so many seconds")
    p.add_argument("--hidden", type=positive, nargs="+", default=HIDDEN, help="network sizes (checks only)")
    p.add_argument("--batch-size", type=positive, default=BATCH_SIZE, help="(checks only)")
    p.add_argument("--log-every", type=positive, default=LOG_EVERY, help="frames between logged rows")
    p.add_argument("--json", default=None)
    p.add_argument("--markdown", default=None, help="also write the table here")
    return p


def check_sizes(p: argparse.ArgumentParser, frames: int, warmup: int, log_every: int, batch_size: int) -> None:
    """Refuse sizes that give no learning-phase figure: a warm-up shorter than a batch (the updates, and so the
    logged rows, start only once the replay holds one), or fewer than two logged rows after it."""
    if warmup < batch_size:
        p.error(f"--warmup={warmup} is shorter than a batch (--batch-size={batch_size}); the updates start only once "
                f"the replay holds one: expected --warmup >= {batch_size}")
    if frames < warmup + 2 * log_every:
        p.error(f"--frames={frames} leaves fewer than two logged rows after --warmup={warmup} "
                f"(a row every --log-every={log_every} frames); expected --frames >= {warmup + 2 * log_every}")


def cuda_problem(device: str) -> str | None:
    """Why ``device`` cannot be used here (None where it can, or where it is the CPU)."""
    if device == "cpu":
        return None
    if not re.fullmatch(r"cuda(:\d+)?", device):
        return f"--device={device!r} is not a device this benchmark runs on; expected cuda, cuda:N or cpu"
    import torch

    if not torch.cuda.is_available():
        return (f"--device={device} but torch {torch.__version__} sees no CUDA device; run it on a machine with a "
                "GPU (or --device cpu to check the script)")
    index = int(device.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        return f"--device={device} but torch sees {torch.cuda.device_count()} CUDA device(s); expected cuda:0 to " \
               f"cuda:{torch.cuda.device_count() - 1}"
    return None


def main(argv: list[str] | None = None) -> None:
    p = parser()
    args = _report.parse_args(p, argv)
    check_sizes(p, args.frames, args.warmup, args.log_every, args.batch_size)
    problem = cuda_problem(args.device)
    if problem:
        p.error(problem)
    import torch

    name = torch.cuda.get_device_name(args.device) if args.device.startswith("cuda") else "CPU"
    sizes = dict(hidden=args.hidden, batch_size=args.batch_size, log_every=args.log_every)
    try:
        check_commands([command(algo, args.device, mode, args.frames, args.warmup, Path("."), **sizes)
                        for algo in args.algos for mode in args.modes])
    except ValueError as err:
        p.error(str(err))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for algo in args.algos:
            for mode in args.modes:
                row = measure(algo, mode, args.device, args.frames, args.warmup, Path(tmp) / f"{algo}_{mode}",
                              args.run_timeout_s, **sizes)
                rows.append(row)
                print(f"{algo} {mode:<18} whole {row['fps'] or 0:.1f} frames/s, learning {row['learning_fps'] or 0:.1f}"
                      f" frames/s: {row['detail']}", flush=True)
    _report.write_results(args.json, rows, args.markdown,
                          lambda: markdown(rows, args.device, name, args.hidden, args.batch_size))
    bad = [f"{r['algo']} {r['mode']}: {r['detail']}" for r in rows if r["learning_fps"] is None]
    if bad:
        print(f"error: {len(bad)} run(s) gave no learning-phase figure: " + "; ".join(bad), file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
