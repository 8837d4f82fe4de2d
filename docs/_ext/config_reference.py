"""The configuration reference, generated from the schemas and the YAML options at build time.

Directives:

``.. cc-config-group:: <group>``
    One table per schema of the group (:data:`cc_torchrl.configs.GROUP_SCHEMAS`): key, type,
    default and meaning, the meaning being the field's ``#:`` comment in
    ``cc_torchrl/configs/schema.py`` (inherited from the parent schema where the child only
    changes the default). Then one row per YAML option of ``conf/<group>/``: the schema it
    extends, the values it sets and its comment.

``.. cc-config-toplevel::``
    The run-wide keys of :class:`cc_torchrl.configs.TrainConfig` and its nested groups
    without YAML options (``eval``, ``checkpoint``), and the default option of every group.

``.. cc-config-experiments::``
    Every preset of ``conf/experiment/``: the options it selects and the values it sets.

``.. cc-config-schema:: <dataclass>``
    The keys of one schema, for its API page (where napoleon would read the ``#:`` comments
    as Google-style attribute docstrings, taking the text before a colon for a type).

``.. cc-composed-config:: <override> [<override> ...]``
    The config that ``cc-train <overrides>`` runs, composed by Hydra itself, as YAML.

A field without a ``#:`` comment, a YAML key that its schema lacks or a group without a page
section is reported as a warning, so ``-W`` keeps the reference complete.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from omegaconf import MISSING, OmegaConf
from sphinx.application import Sphinx
from sphinx.pycode import ModuleAnalyzer
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

from cc_torchrl.configs import schema

logger = logging.getLogger(__name__)

SCHEMA_MODULE = schema.__name__


def conf_dir() -> Path:
    """The ``conf/`` folder that cc-train reads (shipped as ``cc_torchrl.conf``)."""
    return Path(str(importlib.resources.files("cc_torchrl.conf")))


def _schema_modules() -> list[str]:
    """The modules that define a schema: the schema module, the loss base, each algorithm's file."""
    modules = {SCHEMA_MODULE, "cc_torchrl.configs.loss"}
    for schemas in schema.GROUP_SCHEMAS.values():
        for cls in schemas.values():
            for klass in cls.__mro__:
                if dataclasses.is_dataclass(klass):
                    modules.add(klass.__module__)
    return sorted(modules)


def _attr_docs() -> dict[tuple[str, str], str]:
    out = {}
    for module in _schema_modules():
        docs = ModuleAnalyzer.for_module(module).find_attr_docs()
        out.update({key: " ".join(line for line in lines if line).strip() for key, lines in docs.items()})
    return out


def class_ref(cls: type) -> str:
    """Where a schema class is documented: ``cc_torchrl.algorithms`` for the loss schemas, else ``cc_torchrl.configs``."""
    package = "cc_torchrl.algorithms" if cls.__module__.startswith("cc_torchrl.algorithms") else "cc_torchrl.configs"
    return f"{package}.{cls.__name__}"


def _schema_of_entry(entry) -> str | None:
    """The schema a YAML defaults entry extends: ``/schema/<group>/<name>@_here_`` (or the older ``base_<name>``)."""
    if not isinstance(entry, str):
        return None
    if entry.startswith("base_"):
        return entry[len("base_"):]
    if entry.startswith("/schema/"):
        return entry.split("@", 1)[0].rsplit("/", 1)[-1]
    return None


def meaning(cls: type, field: str, docs: dict[tuple[str, str], str]) -> str | None:
    """The ``#:`` comment of ``field``, from ``cls`` or the nearest schema it extends."""
    for klass in cls.__mro__:
        text = docs.get((klass.__name__, field))
        if text:
            return text
    return None


def yaml_value(value: Any) -> str:
    """A value as it is written in YAML and on the command line."""
    if value is MISSING or value == MISSING:
        return "??? (required)"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(yaml_value(v) for v in value) + "]"
    return str(value)


def field_default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return field.default_factory()  # type: ignore[misc]
    return MISSING


def _type_name(field: dataclasses.Field) -> str:
    kind = field.type if isinstance(field.type, str) else getattr(field.type, "__name__", str(field.type))
    if kind.startswith("Optional[") and kind.endswith("]"):
        kind = f"{kind[len('Optional['):-1]} | None"
    return kind


def _literal(text: str) -> str:
    return f"``{text}``" if text else ""


def _plain(text: str) -> str:
    """A ``#:`` comment as reST text: ``|`` and ``*`` stand for themselves there."""
    return text.replace("\\", "\\\\").replace("|", "\\|").replace("*", "\\*")


def allowed(cls: type, name: str) -> str:
    """What the schema accepts for the field ``name`` of ``cls``: its ``ranged`` check, or the
    check of the field it overrides (as validation does), or ``""``."""
    for klass in cls.__mro__:
        if not dataclasses.is_dataclass(klass):
            continue
        field = next((f for f in dataclasses.fields(klass) if f.name == name), None)
        check = field.metadata.get("check") if field is not None else None
        describe = getattr(check, "describe", None)
        if callable(describe):
            return _plain(describe())
    return ""


HEADER = ["key", "type", "default", "allowed", "meaning"]
WIDTHS = "20 12 14 20 34"


def _table(header: list[str], rows: list[list[str]], widths: str) -> list[str]:
    out = [".. list-table::", "   :header-rows: 1", f"   :widths: {widths}", ""]
    for row in [header, *rows]:
        out.append(f"   * - {row[0]}")
        out.extend(f"     - {cell}" for cell in row[1:])
    out.append("")
    return out


def schema_rows(cls: type, prefix: str, docs, *, only=None, parent: type | None = None) -> list[list[str]]:
    """Rows ``[key, type, default, allowed, meaning]`` of ``cls``'s fields (``only``: a subset)."""
    rows = []
    parent_fields = {f.name: f for f in dataclasses.fields(parent)} if parent else {}
    for field in dataclasses.fields(cls):
        if only is not None and field.name not in only:
            continue
        text = meaning(cls, field.name, docs)
        if text is None:
            logger.warning(
                "config reference: %s.%s has no '#:' comment in %s; say what the key means there",
                cls.__name__, field.name, SCHEMA_MODULE, type="cc_config", subtype="undocumented",
            )
            text = ""
        default = yaml_value(field_default(field))
        if (field.name != "name" and field.name in parent_fields
                and field_default(parent_fields[field.name]) != field_default(field)):
            default += " (overrides the shared default)"
        rows.append([_literal(f"{prefix}{field.name}"), _literal(_type_name(field)), _literal(default),
                     allowed(cls, field.name), _plain(text)])
    return rows


def _comments(path: Path) -> str:
    """The ``#`` comment lines of a YAML file (Hydra's ``# @package`` header left out)."""
    lines = []
    for line in path.read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("#") and not stripped.startswith("# @package"):
            lines.append(stripped.lstrip("#").strip())
    return " ".join(lines)


def _flatten(node: Any, prefix: str = "") -> list[tuple[str, Any]]:
    if isinstance(node, dict):
        out = []
        for key, value in node.items():
            out.extend(_flatten(value, f"{prefix}{key}."))
        return out
    return [(prefix[:-1], node)]


def yaml_option(path: Path) -> tuple[str | None, list[tuple[str, Any]], list[str]]:
    """``(schema option, [(key, value)], [defaults entries])`` of one YAML option file."""
    data = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    defaults = data.pop("defaults", []) or []
    base = None
    others = []
    for entry in defaults:
        if _schema_of_entry(entry) is not None:
            base = _schema_of_entry(entry)
        elif entry != "_self_":
            others.append(entry if isinstance(entry, str) else ", ".join(f"{k}: {v}" for k, v in entry.items()))
    return base, _flatten(data), others


def default_options() -> dict[str, str]:
    """``group -> option`` chosen by ``conf/config.yaml``'s defaults list."""
    data = OmegaConf.to_container(OmegaConf.load(conf_dir() / "config.yaml"), resolve=False)
    out = {}
    for entry in data["defaults"]:
        if isinstance(entry, dict):
            out.update({k: yaml_value(v) for k, v in entry.items()})
    return out


class _GeneratedRst(SphinxDirective):
    """A directive whose body is reST text generated by :meth:`lines`."""

    def lines(self) -> list[str]:
        raise NotImplementedError

    def run(self) -> list[nodes.Node]:
        container = nodes.Element()
        source = f"<{self.name} {' '.join(self.arguments)}>"
        nested_parse_with_titles(self.state, StringList(self.lines(), source=source), container)
        self.env.note_dependency(schema.__file__)
        for path in conf_dir().rglob("*.yaml"):
            self.env.note_dependency(str(path))
        return container.children


class ConfigGroup(_GeneratedRst):
    required_arguments = 1

    def lines(self) -> list[str]:
        group = self.arguments[0]
        if group not in schema.GROUP_SCHEMAS:
            raise self.error(f"{group!r} is not a config group; known: {sorted(schema.GROUP_SCHEMAS)}")
        _documented(self.env).add(group)
        docs = _attr_docs()
        schemas = schema.GROUP_SCHEMAS[group]
        folder = conf_dir() / group
        options = sorted(p.stem for p in folder.glob("*.yaml"))
        default = default_options().get(group)
        out = [
            "Options: " + ", ".join(
                _literal(o) + (" (default)" if o == default else "") for o in options
            ) + f". Choose one with ``{group}=<option>``; set any key with ``{group}.<key>=<value>``.",
            "",
        ]
        header, widths = HEADER, WIDTHS
        bases = {cls.__mro__[1] for cls in schemas.values()} - {object}
        shared = next(iter(bases)) if len(schemas) > 1 and len(bases) == 1 else None
        if shared is not None:
            shared_names = {f.name for f in dataclasses.fields(shared)}
            out += [f"Keys of every ``{group}`` option (:class:`~{class_ref(shared)}`):", ""]
            out += _table(header, schema_rows(shared, f"{group}.", docs), widths)
        for name, cls in schemas.items():
            only = None
            title = f"Schema ``schema/{group}/{name}`` (:class:`~{class_ref(cls)}`)"
            if shared is not None:
                own = [f.name for f in dataclasses.fields(cls)
                       if f.name not in shared_names
                       or field_default(f) != field_default(next(g for g in dataclasses.fields(shared) if g.name == f.name))]
                only = set(own)
                title += ", on top of the keys above"
            out += [title + ":", ""]
            out += _table(header, schema_rows(cls, f"{group}.", docs, only=only, parent=shared), widths)
        rows = []
        for option in options:
            path = folder / f"{option}.yaml"
            base, values, others = yaml_option(path)
            cls = schemas.get(base) if base else None
            if cls is None:
                logger.warning("config reference: %s extends no schema of group %r", path, group,
                               type="cc_config", subtype="schema")
            else:
                known = {f.name for f in dataclasses.fields(cls)}
                for key, _ in values:
                    if key.split(".")[0] not in known:
                        logger.warning("config reference: %s sets %r, which %s does not have", path, key,
                                       cls.__name__, type="cc_config", subtype="schema")
            sets = ", ".join(f"``{group}.{k}={yaml_value(v)}``" for k, v in values) or "the schema's defaults"
            rows.append([
                _literal(option), _literal(f"schema/{group}/{base}") if base else "", sets, _plain(_comments(path)),
            ])
        out += [f"YAML options in ``conf/{group}/``:", ""]
        out += _table(["option", "extends", "sets", "note"], rows, "14 16 35 35")
        return out


class ConfigToplevel(_GeneratedRst):
    def lines(self) -> list[str]:
        docs = _attr_docs()
        top = schema.TrainConfig
        groups = set(schema.GROUP_SCHEMAS)
        plain, nested = [], []
        for field in dataclasses.fields(top):
            if field.name in groups:
                continue
            default = field_default(field)
            (nested if dataclasses.is_dataclass(default) else plain).append(field.name)
        out = ["Run-wide keys (:class:`~cc_torchrl.configs.TrainConfig`):", ""]
        out += _table(HEADER, schema_rows(top, "", docs, only=set(plain)), WIDTHS)
        missing = groups - set(default_options())
        for group in sorted(missing):
            logger.warning("config reference: group %r has no default in conf/config.yaml", group,
                           type="cc_config", subtype="schema")
        rows = [[_literal(g), _literal(o), f":ref:`config-{g}`" if g in groups or g == "experiment" else ""]
                for g, o in default_options().items()]
        out += ["The defaults list of ``conf/config.yaml``, in order:", ""]
        out += _table(["group", "default option", "reference"], rows, "25 25 50")
        for name in nested:
            cls = type(field_default(next(f for f in dataclasses.fields(top) if f.name == name)))
            title = f"``{name}``"
            out += [f".. _config-{name}:", "", title, "~" * len(title), "",
                    f":class:`~cc_torchrl.configs.{cls.__name__}`; no YAML options: set its keys directly, "
                    f"``{name}.<key>=<value>``.", ""]
            out += _table(HEADER, schema_rows(cls, f"{name}.", docs), WIDTHS)
        return out


def schema_group(cls: type) -> tuple[str, str | None]:
    """``(key prefix, group)`` of a schema: ``("loss.", "loss")``, ``("eval.", None)``, ``("", None)``."""
    for group, schemas in schema.GROUP_SCHEMAS.items():
        if cls in schemas.values() or any(issubclass(s, cls) for s in schemas.values()):
            return f"{group}.", group
    for field in dataclasses.fields(schema.TrainConfig):
        if type(field_default(field)) is cls:
            return f"{field.name}.", None
    return "", None


class ConfigSchema(_GeneratedRst):
    required_arguments = 1

    def lines(self) -> list[str]:
        loss_schemas = {c.__name__: c for c in schema.GROUP_SCHEMAS["loss"].values()}
        cls = getattr(schema, self.arguments[0], None) or loss_schemas.get(self.arguments[0])
        if not dataclasses.is_dataclass(cls):
            raise self.error(f"{self.arguments[0]!r} is not a schema of {SCHEMA_MODULE} or an algorithm's loss schema")
        prefix, group = schema_group(cls)
        fields = dataclasses.fields(cls)
        nested = [f for f in fields if dataclasses.is_dataclass(field_default(f))]
        fields = [f for f in fields if f.name not in schema.GROUP_SCHEMAS and f not in nested]
        where = f" See :ref:`config-{group}` for its YAML options." if group else ""
        out = [f"Keys (set with ``{prefix}<key>=<value>`` on the command line).{where}", ""]
        if cls is schema.TrainConfig:
            groups = ", ".join(f":ref:`{g} <config-{g}>`" for g in schema.GROUP_SCHEMAS)
            subs = ", ".join(f"``{f.name}`` (:class:`~cc_torchrl.configs.{type(field_default(f)).__name__}`)"
                             for f in nested)
            out = [f"The groups {groups} hold one option each; {subs} are nested keys without YAML "
                   "options. The run-wide keys:", ""]
        rows = schema_rows(cls, prefix, _attr_docs(), only={f.name for f in fields})
        return out + _table(HEADER, rows, WIDTHS)


class ConfigExperiments(_GeneratedRst):
    def lines(self) -> list[str]:
        rows = []
        for path in sorted((conf_dir() / "experiment").glob("*.yaml")):
            _, values, others = yaml_option(path)
            selects = ", ".join(
                f"``{entry.replace('override /', '').replace(': ', '=')}``" for entry in others
            )
            sets = ", ".join(f"``{k}={yaml_value(v)}``" for k, v in values)
            rows.append([_literal(path.stem), selects, sets, _plain(_comments(path))])
        return _table(["preset", "selects", "sets", "source"], rows, "14 26 30 30")


class ComposedConfig(_GeneratedRst):
    required_arguments = 0
    optional_arguments = 20

    def lines(self) -> list[str]:
        from hydra import compose, initialize_config_module
        from hydra.core.global_hydra import GlobalHydra

        from cc_torchrl.configs import register_configs

        register_configs()
        GlobalHydra.instance().clear()
        with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
            cfg = compose("config", overrides=list(self.arguments))
        text = OmegaConf.to_yaml(cfg).rstrip().splitlines()
        command = "cc-train " + " ".join(self.arguments) + " --cfg job"
        return [".. code-block:: yaml", f"   :caption: ``{command.replace('  ', ' ')}``", "",
                *(f"   {line}" for line in text), ""]


def _documented(env) -> set[str]:
    if not hasattr(env, "cc_config_groups"):
        env.cc_config_groups = set()
    return env.cc_config_groups


def _merge(app: Sphinx, env, docnames, other) -> None:
    _documented(env).update(_documented(other))


def _check_all_groups(app: Sphinx, env) -> None:
    for group in sorted(set(schema.GROUP_SCHEMAS) - _documented(env)):
        logger.warning("config reference: group %r has no '.. cc-config-group:: %s' section", group, group,
                       type="cc_config", subtype="group")


def setup(app: Sphinx) -> dict:
    app.connect("env-merge-info", _merge)
    app.connect("env-check-consistency", _check_all_groups)
    app.add_directive("cc-config-group", ConfigGroup)
    app.add_directive("cc-config-toplevel", ConfigToplevel)
    app.add_directive("cc-config-experiments", ConfigExperiments)
    app.add_directive("cc-config-schema", ConfigSchema)
    app.add_directive("cc-composed-config", ComposedConfig)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
