"""The public API of cc_torchrl: every public name has a page, every constant its own text.

* Coverage: the public names are those in the ``__all__`` of every module of the package (and
  the functions of a module without one). After all documents are read, each must be
  documented under some name -- at its package (``cc_torchrl.objectives.TD3Loss``) or at its
  module (``cc_torchrl.trainers.checkpoint.save_checkpoint``) -- or a warning names it.
* Constants: autodoc describes a module-level constant by its ``#:`` comment, looked up in the
  module the directive names. A constant re-exported by a package (``SD3_BETA``, defined in
  ``cc_torchrl.objectives.sd3`` and documented as ``cc_torchrl.objectives.SD3_BETA``) would get
  the docstring of its type (``dict``'s) instead; this takes the comment from the module that
  defines it, and warns about a constant that has none anywhere.
* Signatures: TorchRL's ``LossModule`` and tensordict's ``TensorDictModuleBase`` define a
  catch-all ``__new__(cls, *args, **kwargs)``, which autodoc takes for the class's signature;
  the signature shown is ``__init__``'s, the one users call.
* Bare names: a name in a docstring means what it means in the module that holds the
  docstring, also when the object is documented under its package.
* Inherited references: a docstring inherited from a base class (TorchRL's ``LossModule``
  documents ``out_keys`` with ``:meth:`select_out_keys```) refers to members by their bare
  names, which do not exist on the subclass's page. Such a reference is resolved where the
  member is defined: the base class's page, here or through intersphinx.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from types import ModuleType

from sphinx.application import Sphinx
from sphinx.pycode import ModuleAnalyzer
from sphinx.util import logging

logger = logging.getLogger(__name__)


def package_modules(package: str) -> list[ModuleType]:
    """The package and its modules, less the private ones (``cc_torchrl._lazy``)."""
    root = importlib.import_module(package)
    names = (m.name for m in pkgutil.walk_packages(root.__path__, f"{package}."))
    return [root, *(importlib.import_module(n) for n in names
                     if not any(part.startswith("_") for part in n.split(".")))]


def public_names(package: str) -> dict[str, object]:
    """``"module.name" -> object`` for every public name of every module of ``package``."""
    out: dict[str, object] = {}
    for module in package_modules(package):
        names = getattr(module, "__all__", None)
        if names is None:
            names = [n for n, v in vars(module).items()
                     if not n.startswith("_") and inspect.isfunction(v) and v.__module__ == module.__name__]
        for name in names:
            if name != "__version__":
                out[f"{module.__name__}.{name}"] = getattr(module, name)
    return out


def _resolve(fullname: str):
    module, _, attr = fullname.rpartition(".")
    while module:
        try:
            obj = importlib.import_module(module)
        except ImportError:
            module, _, head = module.rpartition(".")
            attr = f"{head}.{attr}"
            continue
        for part in attr.split("."):
            obj = getattr(obj, part, None)
        return obj
    return None


def check_coverage(app: Sphinx, env) -> None:
    documented = env.get_domain("py").objects
    seen = {id(_resolve(name)) for name in documented}
    for name, obj in sorted(public_names(app.config.public_api_package).items()):
        if name not in documented and id(obj) not in seen:
            logger.warning("public api: %s is public (in its module's __all__) but has no page; add it to "
                           "docs/api/index.rst", name, type="cc_api", subtype="undocumented")


def constant_comment(package: str, name: str, obj) -> list[str] | None:
    """The ``#:`` comment of the constant ``obj``, from the module of ``package`` defining it."""
    for module in package_modules(package):
        if vars(module).get(name) is not obj:
            continue
        comment = ModuleAnalyzer.for_module(module.__name__).find_attr_docs().get(("", name))
        if comment:
            return list(comment)
    return None


def prose_first_line(app: Sphinx, what: str, name: str, obj, options, lines: list[str]) -> None:
    """Undo napoleon's reading of an attribute's first line ``text: more`` as ``type: description``.

    The package's ``#:`` comments and property docstrings are prose: the types are in the
    signatures. So a colon in their first line is punctuation. Napoleon takes what is before the
    first colon of an attribute's first line for its type, and moves it to a ``:type:`` field;
    this puts it back.
    """
    if what not in ("data", "attribute", "property") or not name.startswith(app.config.public_api_package + "."):
        return
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].startswith(":type: "):
            head = lines[i][len(":type: "):]
            del lines[i]
            if i and not lines[i - 1].strip():
                del lines[i - 1]
            first = next((j for j, line in enumerate(lines) if line.strip()), None)
            if first is None:
                lines.append(head)
            else:
                lines[first] = f"{head}: {lines[first]}"
            return


def describe_constants(app: Sphinx, what: str, name: str, obj, options, lines: list[str]) -> None:
    if what != "data" or not name.startswith(app.config.public_api_package + "."):
        return
    type_doc = inspect.cleandoc(type(obj).__doc__ or "")
    if lines and "\n".join(lines).strip() != type_doc.strip():
        return  # autodoc found the comment itself
    comment = constant_comment(app.config.public_api_package, name.rsplit(".", 1)[1], obj)
    lines[:] = comment or []
    warned = app.env.__dict__.setdefault("cc_api_warned_constants", set())
    if not comment and name not in warned:  # autosummary and autodoc both ask: warn once
        warned.add(name)
        logger.warning("public api: the constant %s has no '#:' comment where it is defined; say what it "
                       "holds there", name, type="cc_api", subtype="undocumented")


def _documented_name(env, obj) -> str | None:
    """The name under which ``obj`` is documented, if it is."""
    for name in env.get_domain("py").objects:
        if name.startswith("cc_torchrl.") and _resolve(name) is obj:
            return name
    return None


def resolve_module_global(app: Sphinx, env, node, contnode):
    """Resolve a bare name as Python would: in the globals of the module that wrote the docstring.

    ``UpdateStep``'s docstring (in ``cc_torchrl.trainers.update``) says :class:`NonFiniteError`;
    ``UpdateStep`` is documented as ``cc_torchrl.trainers.UpdateStep``, where the name does not
    exist, but in ``update.py`` it is the class documented as
    ``cc_torchrl.trainers.update.NonFiniteError``.
    """
    target = node.get("reftarget", "")
    module, cls_name = node.get("py:module"), node.get("py:class")
    if node.get("refdomain") != "py" or not module or not module.startswith(app.config.public_api_package):
        return None
    context = _resolve(f"{module}.{cls_name}") if cls_name else importlib.import_module(module)
    source = importlib.import_module(getattr(context, "__module__", None) or module) \
        if not inspect.ismodule(context) else context
    obj = source
    for part in target.lstrip("~.").split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    name = _documented_name(env, obj)
    if name is None:
        return None
    new = node.deepcopy()
    new["reftarget"] = name
    return env.get_domain("py").resolve_xref(env, node["refdoc"], app.builder, node["reftype"], name, new, contnode)


def resolve_inherited(app: Sphinx, env, node, contnode):
    """Resolve a bare member name of a documented class to the base class that defines it."""
    target = node.get("reftarget", "")
    module, cls_name = node.get("py:module"), node.get("py:class")
    if node.get("refdomain") != "py" or not module or not cls_name or "." in target:
        return None
    owner = _resolve(f"{module}.{cls_name}")
    if not isinstance(owner, type):
        return None
    base = next((klass for klass in owner.__mro__ if target in vars(klass)), None)
    if base is None or base is owner:
        return None
    domain = env.get_domain("py")
    suffix = f".{base.__name__}.{target}"
    names = [f"{base.__module__}.{base.__qualname__}.{target}", *(n for n in domain.objects if n.endswith(suffix))]
    from sphinx.ext.intersphinx import missing_reference

    for name in names:
        new = node.deepcopy()
        new["reftarget"] = name
        found = domain.resolve_xref(env, node["refdoc"], app.builder, node["reftype"], name, new, contnode)
        if found is None:
            found = missing_reference(app, env, new, contnode)
        if found is not None:
            return found
    return None


def type_checking_imports(module: ModuleType) -> dict[str, str]:
    """``name -> dotted path`` of what ``module`` imports under ``if TYPE_CHECKING:`` only.

    ``cc_torchrl.algorithms.spec`` imports ``torch.nn`` there (a spec file imports no torch), so
    its annotations name ``nn.Parameter``, which no runtime global resolves.
    """
    import ast

    try:
        tree = ast.parse(inspect.getsource(module))
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    for block in tree.body:
        if isinstance(block, ast.If) and "TYPE_CHECKING" in ast.unparse(block.test):
            for stmt in block.body:
                if isinstance(stmt, ast.ImportFrom) and stmt.module:
                    out.update({a.asname or a.name: f"{stmt.module}.{a.name}" for a in stmt.names})
                elif isinstance(stmt, ast.Import):
                    out.update({a.asname or a.name: a.name for a in stmt.names})
    return out


def resolve_type_checking(app: Sphinx, env, node, contnode):
    """Resolve a name that the docstring's module imports under ``TYPE_CHECKING`` by its full path."""
    target = node.get("reftarget", "")
    module = node.get("py:module")
    if node.get("refdomain") != "py" or not module or not module.startswith(app.config.public_api_package):
        return None
    try:
        source = importlib.import_module(module)
    except ImportError:
        return None
    cls_name = node.get("py:class")
    context = _resolve(f"{module}.{cls_name}") if cls_name else None
    if context is not None and getattr(context, "__module__", None):
        source = importlib.import_module(context.__module__)
    head, _, rest = target.lstrip("~.").partition(".")
    full = type_checking_imports(source).get(head)
    if full is None:
        return None
    name = f"{full}.{rest}" if rest else full
    new = node.deepcopy()
    new["reftarget"] = name
    from sphinx.ext.intersphinx import missing_reference

    found = env.get_domain("py").resolve_xref(env, node["refdoc"], app.builder, node["reftype"], name, new, contnode)
    return found if found is not None else missing_reference(app, env, new, contnode)


def init_signature(app: Sphinx, what: str, name: str, obj, options, signature, return_annotation):
    """``__init__``'s signature for a class whose signature autodoc read from a catch-all ``__new__``."""
    if what != "class" or signature != "(*args, **kwargs)" or not name.startswith(app.config.public_api_package):
        return None
    init = vars(obj).get("__init__") or next(
        (vars(k)["__init__"] for k in obj.__mro__ if "__init__" in vars(k)), None)
    if init is None:
        return None
    from sphinx.util.inspect import signature as sphinx_signature
    from sphinx.util.inspect import stringify_signature

    sig = sphinx_signature(init, bound_method=True, type_aliases=app.config.autodoc_type_aliases)
    text = stringify_signature(sig, show_return_annotation=False,
                               unqualified_typehints=app.config.autodoc_typehints_format == "short")
    return text, return_annotation


def setup(app: Sphinx) -> dict:
    app.connect("autodoc-process-signature", init_signature)
    # after intersphinx (500) has tried the name as written
    app.connect("missing-reference", resolve_inherited, priority=600)
    app.connect("missing-reference", resolve_module_global, priority=610)
    app.connect("missing-reference", resolve_type_checking, priority=620)
    app.add_config_value("public_api_package", "cc_torchrl", "env")
    # before napoleon (priority 500) reads the docstring
    app.connect("autodoc-process-docstring", describe_constants, priority=400)
    # after napoleon (priority 500) has read it
    app.connect("autodoc-process-docstring", prose_first_line, priority=600)
    app.connect("env-check-consistency", check_coverage)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
