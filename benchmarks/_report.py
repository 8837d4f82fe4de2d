"""What the benchmark scripts share: the command line that ran them, and writing their results."""

from __future__ import annotations

import json
import shlex
import sys
from collections.abc import Callable, Sequence

#: the arguments the running benchmark was given (see :func:`parse_args`); None: this process's own
_argv: list[str] | None = None


def parse_args(parser, argv: Sequence[str] | None = None):
    """``parser.parse_args(argv)`` (``argv`` None: this process's arguments), remembered for :func:`command`,
    so that a benchmark's ``main(argv)`` called in-process heads its table with its own arguments."""
    global _argv
    _argv = list(sys.argv[1:] if argv is None else argv)
    return parser.parse_args(_argv)


def command(module: str) -> str:
    """The running benchmark's command line, as ``python -m <module> <arguments>``."""
    return shlex.join(["python", "-m", module, *(sys.argv[1:] if _argv is None else _argv)])


def write_results(json_path: str | None, data, markdown_path: str | None = None,
                  markdown: Callable[[], str] | None = None) -> None:
    """``data`` as JSON to ``json_path`` and ``markdown()`` to ``markdown_path``, each where given."""
    if json_path:
        with open(json_path, "w") as f:
            json.dump(data, f, indent=2)
    if markdown_path:
        with open(markdown_path, "w") as f:
            f.write(markdown())


def add_common_arguments(parser, markdown_help: str = "also write the table here") -> None:
    """The options every timing script takes: ``--threads``, ``--json`` and ``--markdown``."""
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--markdown", default=None, help=markdown_help)


def start(args) -> int:
    """Quiet the warnings, set ``--threads``, print what runs; the number of threads torch uses."""
    import platform
    import warnings

    import torch

    warnings.filterwarnings("ignore")
    if args.threads:
        torch.set_num_threads(args.threads)
    threads = torch.get_num_threads()
    print(f"torch {torch.__version__}, {threads} threads, {platform.processor() or platform.machine()}")
    return threads
