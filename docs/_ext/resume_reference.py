"""What a resumed run may change, rendered from :data:`cc_torchrl.configs.resume_keys.RESUME_FREE`.

Directive:

``.. cc-resume-free::``
    A bullet list of the keys a resume may change, one bullet per config group: the single keys
    of a group (``optim.lr``, ...), every key of a group that is free as a whole (``collector``,
    ...), then the free run-wide keys (``device``, ...). ``resume`` itself is left out. So the
    page lists what the code allows, and a key added to ``RESUME_FREE`` shows up here.
"""

from __future__ import annotations

import dataclasses
import typing

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective

from cc_torchrl._words import and_join


def free_bullets() -> list[str]:
    """The bullets' text, in the order of ``RESUME_FREE``."""
    from cc_torchrl.configs.schema import TrainConfig
    from cc_torchrl.configs.resume_keys import RESUME_FREE

    groups = {name for name, kind in typing.get_type_hints(TrainConfig).items() if dataclasses.is_dataclass(kind)}
    single: dict[str, list[str]] = {}
    whole, run_wide = [], []
    for key in RESUME_FREE:
        if key == "resume":
            continue
        if "." in key:
            single.setdefault(key.split(".")[0], []).append(f"``{key}``")
        elif key in groups:
            whole.append(f"``{key}``")
        else:
            run_wide.append(f"``{key}``")
    bullets = [and_join(keys) for keys in single.values()]
    if whole:
        bullets.append(f"every key under {and_join(whole)}")
    if run_wide:
        bullets.append(and_join(run_wide))
    return bullets


class ResumeFree(SphinxDirective):
    def run(self) -> list[nodes.Node]:
        from cc_torchrl.trainers import resume

        bullets = free_bullets()
        lines = [f"* {text}{';' if i < len(bullets) - 1 else '.'}" for i, text in enumerate(bullets)]
        self.env.note_dependency(resume.__file__)
        container = nodes.Element()
        self.state.nested_parse(StringList(lines, source="<cc-resume-free>"), self.content_offset, container)
        return container.children


def setup(app: Sphinx) -> dict:
    app.add_directive("cc-resume-free", ResumeFree)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
