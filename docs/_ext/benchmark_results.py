"""The benchmarks page: each script of ``benchmarks/``, its commands and its recorded results.

``.. cc-benchmarks::`` writes one section per ``benchmarks/<name>.py``: the script's module
docstring (what it measures and the commands that run it), then whatever the results folder
``benchmarks/results/`` holds for it:

* ``<name>.md``  -- a Markdown table (what ``benchmarks.learning`` writes), shown as a table;
* ``<name>_<variant>.md`` -- more tables of the same script (another machine, say), shown after it;
* ``<name>.png`` -- a figure;
* ``<name>.txt`` -- the script's printed output, shown as it is
  (``python -m benchmarks.<name> ... | tee benchmarks/results/<name>.txt``).

``benchmarks/results/machine.txt`` says which machine the results come from and is shown
above them. ``.. cc-benchmark-results:: <name>`` writes one script's results alone (the Results page). Nothing is measured during the docs build and no number is written here by
hand: a script without results says so.
"""

from __future__ import annotations

import ast
from pathlib import Path

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

REPO = Path(__file__).resolve().parents[2]
BENCHMARKS = REPO / "benchmarks"
RESULTS = BENCHMARKS / "results"
#: scripts whose runs another script records with its own results
RECORDED_BY = {"sb3_baseline": "learning", "gpu_check": "gpu_throughput"}


def _markdown_inline(text: str) -> str:
    """Markdown's ```code``` as reST's ````code````."""
    parts = text.split("`")
    return "".join(f"``{p}``" if i % 2 else p for i, p in enumerate(parts))


def markdown_tables(text: str) -> list[str]:
    """The pipe tables (and plain lines between them) of a Markdown file, as reST lines."""
    out: list[str] = []
    rows: list[list[str]] = []

    def flush():
        if rows:
            out.extend([".. list-table::", "   :header-rows: 1", ""])
            for row in rows:
                out.append(f"   * - {row[0] or '..'}")
                out.extend(f"     - {cell}" for cell in row[1:])
            out.append("")
            rows.clear()

    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("|"):
            cells = [_markdown_inline(c.strip()) for c in stripped.strip("|").split("|")]
            if all(set(c) <= set("-: ") for c in cells):
                continue  # the header separator
            rows.append(cells)
        else:
            flush()
            if stripped:
                out.extend([_markdown_inline(stripped.lstrip("#").strip()), ""])
    flush()
    return out


def literal_commands(doc: str) -> list[str]:
    """A docstring's lines, with an indented block after ``...:`` made a literal block.

    The scripts' docstrings introduce their commands with a colon (for ``--help``); in reST an
    indented block after a plain colon is a quotation, where ``--seeds`` would become a dash.
    """
    lines = doc.splitlines()
    out = []
    for i, line in enumerate(lines):
        following = next((nxt for nxt in lines[i + 1:] if nxt.strip()), "")
        if line.rstrip().endswith(":") and not line.rstrip().endswith("::") and following.startswith("    "):
            line = line.rstrip() + ":"
        out.append(line)
    return out


def section_lines(script: Path) -> list[str]:
    name = script.stem
    title = f"``benchmarks/{script.name}``"
    out = [title, "-" * len(title), ""]
    doc = ast.get_docstring(ast.parse(script.read_text())) or "(no description)"
    out += [*literal_commands(doc), ""]
    if name in RECORDED_BY:
        return out + [f"Its runs are recorded with those of ``benchmarks/{RECORDED_BY[name]}.py``.", ""]
    return out + results_lines(name)


def results_lines(name: str) -> list[str]:
    """What ``benchmarks/results/`` holds for the script ``name``: its table, figure and output, as reST."""
    out: list[str] = []
    found = False
    for table in [RESULTS / f"{name}.md", *sorted(RESULTS.glob(f"{name}_*.md"))]:
        if table.is_file():
            found = True
            out += [f"Results (``benchmarks/results/{table.name}``):", "", *markdown_tables(table.read_text())]
    figure = RESULTS / f"{name}.png"
    if figure.is_file():
        found = True
        # Sphinx resolves "/..." from the docs folder
        out += [f".. figure:: /../benchmarks/results/{figure.name}", "   :width: 100%", "",
                f"   ``benchmarks/results/{figure.name}``", ""]
    printed = RESULTS / f"{name}.txt"
    if printed.is_file():
        found = True
        out += [f"Output (``benchmarks/results/{printed.name}``):", "", "::", ""]
        out += [f"    {line}" for line in printed.read_text().rstrip().splitlines()] + [""]
    if not found:
        out += [".. note::", "",
                f"   No recorded results yet: ``benchmarks/results/`` holds no ``{name}.md``, ``{name}.png`` "
                f"or ``{name}.txt``. Run the command above and save its table or output there.", ""]
    return out


class Benchmarks(SphinxDirective):
    def run(self) -> list[nodes.Node]:
        lines: list[str] = []
        machine = RESULTS / "machine.txt"
        if machine.is_file():
            lines += ["The results below were measured on:", "", "::", ""]
            lines += [f"    {line}" for line in machine.read_text().rstrip().splitlines()] + [""]
        else:
            lines += [".. note::", "",
                      "   ``benchmarks/results/machine.txt`` is absent: the machine the results come from "
                      "is not recorded.", ""]
        for script in sorted(BENCHMARKS.glob("*.py")):
            if script.name.startswith("_"):
                continue
            lines += section_lines(script)
            self.env.note_dependency(str(script))
        if RESULTS.is_dir():
            for path in RESULTS.iterdir():
                self.env.note_dependency(str(path))
        container = nodes.Element()
        nested_parse_with_titles(self.state, StringList(lines, source="<cc-benchmarks>"), container)
        return container.children


class BenchmarkResults(SphinxDirective):
    """``.. cc-benchmark-results:: <name>``: the recorded results of ``benchmarks/<name>.py`` alone."""

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        name = self.arguments[0]
        if not (BENCHMARKS / f"{name}.py").is_file():
            raise self.error(f"cc-benchmark-results: benchmarks/{name}.py does not exist")
        for path in RESULTS.glob(f"{name}.*"):
            self.env.note_dependency(str(path))
        container = nodes.Element()
        nested_parse_with_titles(self.state, StringList(results_lines(name), source="<cc-benchmark-results>"),
                                 container)
        return container.children


# -- the learning table, row by row: algorithm pages, getting started ----------------------------

LEARNING = RESULTS / "learning.md"
LEARNING_JSON = RESULTS / "learning.json"
#: the columns of benchmarks/results/learning.md, by the short names the role and directives use
COLUMNS = {"env": "env", "loss": "loss", "variant": "variant", "seeds": "seeds", "frames": "frames",
           "final eval return (mean ± std)": "final", "best": "best",
           "Stable-Baselines3, same settings (seeds)": "sb3", "published at 100k": "published",
           "wall s": "wall_s", "frames/s": "fps"}


def learning_table() -> tuple[list[str], list[dict], dict[tuple[str, str, str], str]]:
    """``benchmarks/results/learning.md`` read back: its header, its rows and each row's command.

    A row is a dict keyed by the short names of :data:`COLUMNS`; the commands are keyed by
    ``(env, loss, variant)``, variant ``"–"`` for the plain runs, and hold only cc-train's.
    """
    header: list[str] = []
    rows: list[dict] = []
    commands: dict[tuple[str, str, str], str] = {}
    for line in LEARNING.read_text().splitlines():
        line = line.strip()
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if all(set(c) <= set("-: ") for c in cells):
                continue
            if not header:
                header = cells
                continue
            rows.append({COLUMNS.get(h, h): c for h, c in zip(header, cells)})
        elif line.startswith("- ") and ": `" in line and "(Stable-Baselines3)" not in line:
            label, _, command = line[2:].partition(": `")
            env, loss, *variant = label.split(" ")
            commands[(env, loss, variant[0] if variant else "–")] = command.rstrip("`")
    return header, rows, commands


def learning_row(env: str, loss: str, variant: str = "–") -> dict:
    for row in learning_table()[1]:
        if (row["env"], row["loss"], row["variant"]) == (env, loss, variant):
            return row
    raise KeyError(f"benchmarks/results/learning.md has no row {env} {loss} {variant}")


def _mean(cell: str) -> float:
    return float(cell.split("±")[0])


def learning_value(env: str, loss: str, field: str, variant: str = "–") -> str:
    """One figure of the learning table, as a page states it.

    ``final``, ``best``, ``sb3``: the mean, rounded to a whole return; ``seeds``, ``frames``,
    ``published``, ``fps``: as in the table (``frames`` with a thousands separator);
    ``std``: the standard deviation over seeds of the final return; ``minutes``: the wall time in whole minutes; ``hours``: in hours, one decimal;
    ``million_hours``: the hours a million frames take at the row's frames/s.
    """
    row = learning_row(env, loss, variant)
    if field in ("final", "best", "sb3") and row[field] != "–":
        return f"{_mean(row[field]):.0f}"
    if field == "frames":
        return f"{int(row['frames']):,}"
    if field == "std":  # the spread over seeds of the final return
        return f"{float(row['final'].split('±')[1]):.0f}"
    if field == "minutes":
        return f"{float(row['wall_s']) / 60:.0f}"
    if field == "hours":
        return f"{float(row['wall_s']) / 3600:.1f}"
    if field == "million_hours":  # a million frames at the row's frames/s
        return f"{1e6 / float(row['fps']) / 3600:.0f}"
    return row[field]


def learning_role(name, rawtext, text, lineno, inliner, options=None, content=None):
    """``:cc-learning:`HalfCheetah-v5 td3 final``` (variant optional, last): one figure of the table."""
    parts = text.split()
    try:
        env, loss, field, *variant = parts
        value = learning_value(env, loss, field, *variant)
    except (ValueError, KeyError) as error:
        msg = inliner.reporter.error(f"cc-learning: {text!r}: {error}", line=lineno)
        return [inliner.problematic(rawtext, rawtext, msg)], [msg]
    env_ = inliner.document.settings.env
    env_.note_dependency(str(LEARNING))
    return [nodes.Text(value)], []


class LearningRows(SphinxDirective):
    """``.. cc-learning-rows:: <loss>``: that loss's rows of the learning table, with the commands.

    The rows are those of ``benchmarks/results/learning.md`` without a variant; the sentence
    above the table says how many frames, seeds and MuJoCo tasks the figures rest on.
    """

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        loss = self.arguments[0]
        self.env.note_dependency(str(LEARNING))
        header, rows, commands = learning_table()
        rows = [r for r in rows if r["loss"] == loss and r["variant"] == "–"]
        if not rows:
            raise self.error(f"cc-learning-rows: benchmarks/results/learning.md has no row for {loss}")
        shown = ["env", "seeds", "frames", "final", "best", "sb3", "published", "wall_s"]
        titles = {v: k for k, v in COLUMNS.items()}
        mujoco = [r for r in rows if r["env"] not in ("Pendulum-v1", "InvertedPendulum-v5")]
        lines: list[str] = []
        if mujoco:
            seeds = sorted({int(r["seeds"]) for r in mujoco})
            seeds_text = str(seeds[0]) if len(seeds) == 1 else f"{seeds[0]} to {seeds[-1]}"
            frames = sorted({int(r["frames"]) for r in mujoco})
            tasks = " and ".join(r["env"] for r in mujoco)
            lines += [f"The MuJoCo figures are short runs: {frames[-1]:,} frames, {seeds_text} seeds, on two tasks "
                      f"({tasks}). They are a check on short runs, not a full benchmark.", ""]
        lines += [".. list-table::", "   :header-rows: 1", ""]
        lines.append(f"   * - {titles[shown[0]]}")
        lines += [f"     - {titles[c]}" for c in shown[1:]]
        for row in rows:
            lines.append(f"   * - {row[shown[0]]}")
            lines += [f"     - {row[c]}" for c in shown[1:]]
        lines += ["", "The commands, each seed in braces:", ""]
        for row in rows:
            command = commands.get((row["env"], loss, "–"))
            if command:
                lines += [f"* {row['env']}: ``{command}``"]
        lines += ["", f"From ``benchmarks/results/learning.md``; :doc:`/results` has every algorithm side by side "
                  "and how the runs were made.", ""]
        container = nodes.Element()
        nested_parse_with_titles(self.state, StringList(lines, source="<cc-learning-rows>"), container)
        return container.children


def composed_config(command: str) -> dict:
    """The resolved config that ``command`` (``cc-train <overrides>``) runs, flattened as
    ``cc-report`` reads a run's ``.hydra/config.yaml``."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from cc_torchrl._dotted import flatten
    from cc_torchrl.configs import register_configs

    register_configs()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=command.split()[1:])
    return flatten(OmegaConf.to_container(cfg, resolve=True))


class ReportExample(SphinxDirective):
    """``.. cc-report-example:: <env> <loss> [<loss> ...]``: what ``cc-report`` makes of the
    benchmark's runs of those losses on ``env``.

    The runs are those recorded in ``benchmarks/results/learning.json`` (cc_torchrl's, without a
    variant), numbered as the jobs of one sweep. Their summaries and curves go through
    :mod:`cc_torchrl.report`'s own functions, so the table and the plot are the ones ``cc-report``
    writes for such a sweep. The plot is written into the build's image folder.
    """

    required_arguments = 2
    final_argument_whitespace = True

    def run(self) -> list[nodes.Node]:
        import json

        from cc_torchrl.report import ReportedRun, group_runs, markdown_report, plot_groups

        env, *losses = self.arguments[0].split() + self.arguments[1].split()
        self.env.note_dependency(str(LEARNING_JSON))
        recorded = [r for r in json.loads(LEARNING_JSON.read_text())
                    if r["impl"] == "cc_torchrl" and not r["tag"] and r["env"] == env and r["loss"] in losses]
        recorded.sort(key=lambda r: (losses.index(r["loss"]), r["seed"]))
        if not recorded:
            raise self.error(f"cc-report-example: learning.json has no run of {losses} on {env}")
        sweep = Path("multirun") / "<date>" / "<time>"
        runs = [ReportedRun(sweep / str(i), composed_config(r["command"]),
                    {k: r[k] for k in ("seed", "env", "loss", "frames", "fps", "eval_return_mean",
                                       "best_eval_return")},
                    tuple((int(f), float(v)) for f, v in r["curve"]))
                for i, r in enumerate(recorded)]
        keys, groups = group_runs(runs)
        name = f"report_{env}_{'_'.join(losses)}.png"
        images = Path(self.env.app.outdir) / "_images"
        images.mkdir(parents=True, exist_ok=True)
        # the figure directive copies the image from the source tree: write it under generated/
        figure = Path(self.env.srcdir) / "generated" / name
        figure.parent.mkdir(parents=True, exist_ok=True)
        if not figure.is_file() or figure.stat().st_mtime < LEARNING_JSON.stat().st_mtime:
            plot_groups(groups, figure)
        report = markdown_report(keys, groups, plot=None)
        lines = ["``report.md``:", "", *markdown_tables("\n".join(
            line for line in report.splitlines() if not line.startswith("# "))),
                 f".. figure:: /generated/{name}", "   :width: 100%", "", "   ``report.png``", ""]
        container = nodes.Element()
        nested_parse_with_titles(self.state, StringList(lines, source="<cc-report-example>"), container)
        return container.children


def setup(app: Sphinx) -> dict:
    app.add_directive("cc-benchmarks", Benchmarks)
    app.add_directive("cc-benchmark-results", BenchmarkResults)
    app.add_directive("cc-learning-rows", LearningRows)
    app.add_directive("cc-report-example", ReportExample)
    app.add_role("cc-learning", learning_role)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
