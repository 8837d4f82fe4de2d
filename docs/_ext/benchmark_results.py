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


def setup(app: Sphinx) -> dict:
    app.add_directive("cc-benchmarks", Benchmarks)
    app.add_directive("cc-benchmark-results", BenchmarkResults)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
