"""Intersphinx inventories of Python, torch, tensordict, torchrl and gymnasium, from the installed packages.

The published inventories (``objects.inv``) sit on the projects' web sites, which the
machines that build these docs cannot reach. Rather than leave references to those projects
unresolved (or silence them), this extension writes an inventory per project from the
packages that are installed -- the very versions ``pyproject.toml`` pins -- and points
intersphinx at it. The links go to the projects' published pages; the check that a name
exists is made against the installed code, so a misspelt or removed target fails the build
under ``-n -W`` as it would with the published inventory.

Each project's inventory lists the public names of a few of its modules (``__all__``, or the
public attributes where there is none), each also under the path of the module that defines
it (``torchrl.objectives.common.LossModule`` for ``torchrl.objectives.LossModule``), which is
the name autodoc writes in signatures and base-class lists. Members of the listed classes are
included. The page of a name follows the project's documentation layout, ``PAGES`` below.
gymnasium's documentation has no such layout: ``EXPLICIT`` lists the few of its names these
docs use, each with its page (and the build fails if one of them no longer exists).

On a machine with network access, ``python docs/_ext/offline_inventory.py`` compares the
pages written here with the published inventories and lists every name linked to another page
than its project's own inventory says (the defining-module aliases, which no published
inventory holds, are skipped).
"""

from __future__ import annotations

import builtins
import importlib
import inspect
import tempfile
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

from sphinx.application import Sphinx
from sphinx.config import Config
from sphinx.util import logging

logger = logging.getLogger(__name__)

#: The modules whose public names each project's inventory lists.
MODULES: dict[str, tuple[str, ...]] = {
    "python": (
        "abc",
        "collections",
        "collections.abc",
        "dataclasses",
        "enum",
        "functools",
        "json",
        "logging",
        "math",
        "os",
        "pathlib",
        "typing",
    ),
    "torch": ("torch", "torch.nn", "torch.nn.functional", "torch.optim", "torch.distributions"),
    "tensordict": ("tensordict", "tensordict.nn"),
    "torchrl": (
        "torchrl.collectors",
        "torchrl.data",
        "torchrl.envs",
        "torchrl.modules",
        "torchrl.objectives",
        "torchrl.record.loggers",
    ),
}

#: Projects whose documentation has no regular layout: name -> page, for the names used here.
EXPLICIT: dict[str, dict[str, str]] = {
    "gymnasium": {
        "gymnasium.Env": "api/env/",
        "gymnasium.make": "api/registry/",
        "gymnasium.spec": "api/registry/",
        "gymnasium.register": "api/registry/",
        "gymnasium.envs.registration.EnvSpec": "api/registry/",
        "gymnasium.spaces.Box": "api/spaces/fundamental/",
    },
}

# Python's pages for the builtins: most are described in functions.html, the container types
# in stdtypes.html, the exceptions in exceptions.html and None & co. in constants.html.
_STDTYPES = {"str", "bytes", "bytearray", "memoryview", "list", "tuple", "range", "dict", "set", "frozenset"}
_CONSTANTS = {"None", "True", "False", "Ellipsis", "NotImplemented"}

# torch documents a few core classes on hand-written pages instead of generated ones.
_TORCH_PAGES = {
    "torch.Tensor": "tensors.html",
    "torch.Size": "size.html",
    "torch.device": "tensor_attributes.html",
    "torch.dtype": "tensor_attributes.html",
    "torch.layout": "tensor_attributes.html",
    "torch.memory_format": "tensor_attributes.html",
}


def _python_page(name: str, module: str) -> str:
    if module != "builtins":
        return f"library/{module}.html"
    if name in _CONSTANTS:
        return "library/constants.html"
    obj = getattr(builtins, name)
    if isinstance(obj, type) and issubclass(obj, BaseException):
        return "library/exceptions.html"
    return "library/stdtypes.html" if name in _STDTYPES else "library/functions.html"


def _torch_page(name: str, module: str) -> str:
    return _TORCH_PAGES.get(name, f"generated/{name}.html")


def _generated_page(name: str, module: str) -> str:
    return f"reference/generated/{name}.html"  # autosummary's layout (tensordict, torchrl)


#: project -> (public name, its module) -> the page that documents it, relative to the project's root.
PAGES: dict[str, Callable[[str, str], str]] = {
    "python": _python_page,
    "torch": _torch_page,
    "tensordict": _generated_page,
    "torchrl": _generated_page,
}


def _public_names(module) -> list[str]:
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in vars(module) if not n.startswith("_")]
    return [n for n in names if hasattr(module, n)]


def _role(obj) -> str:
    if inspect.ismodule(obj):
        return "module"
    if isinstance(obj, type):
        return "exception" if issubclass(obj, BaseException) else "class"
    if inspect.isroutine(obj) or callable(obj):
        return "function"
    return "data"


def _members(cls: type) -> Iterator[tuple[str, str]]:
    for attr, value in vars(cls).items():
        if attr.startswith("_"):
            continue
        if isinstance(value, property):
            yield attr, "property"
        elif isinstance(value, (staticmethod, classmethod)) or inspect.isroutine(value):
            yield attr, "method"
        elif not inspect.isclass(value):
            yield attr, "attribute"


def _entries(project: str) -> Iterator[tuple[str, str, str]]:
    """``(name, role, uri)`` for every public name, alias and class member of ``project``."""
    page_of = PAGES.get(project)
    seen: set[str] = set()

    def emit(name: str, role: str, page: str, anchor: str | None = None):
        # the anchor is the documented (public) name; "$" stands for the entry's own name
        if name not in seen:
            seen.add(name)
            if role == "module":
                yield name, role, page
            else:
                yield name, role, f"{page}#{'$' if anchor in (None, name) else anchor}"

    if project in EXPLICIT:
        for name, page in EXPLICIT[project].items():
            module_name, _, short = name.rpartition(".")
            obj = getattr(importlib.import_module(module_name), short)  # fails loudly if it is gone
            yield from emit(name, _role(obj), page)
            if isinstance(obj, type):
                for attr, member_role in _members(obj):
                    yield from emit(f"{name}.{attr}", member_role, page)
        return
    modules = ["builtins", *MODULES[project]] if project == "python" else list(MODULES[project])
    for module_name in modules:
        module = importlib.import_module(module_name)
        if project == "python" and module_name != "builtins":
            yield from emit(module_name, "module", f"library/{module_name}.html")
        for short in _public_names(module):
            obj = getattr(module, short)
            role = _role(obj)
            if role == "module":
                continue
            public = short if module_name == "builtins" else f"{module_name}.{short}"
            page = page_of(public, module_name)
            yield from emit(public, role, page)
            names = [public]
            defining, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
            if role != "data" and isinstance(defining, str) and isinstance(qualname, str):
                # the name autodoc writes: where the object is defined, within the same package
                alias = qualname if defining == "builtins" else f"{defining}.{qualname}"
                if defining.split(".")[0] == module_name.split(".")[0]:
                    names.append(alias)
                    yield from emit(alias, role, page, public)
            if isinstance(obj, type):
                for attr, member_role in _members(obj):
                    for owner in names:
                        yield from emit(f"{owner}.{attr}", member_role, page, f"{public}.{attr}")


def write_inventory(project: str, version: str, path: Path) -> int:
    """Write ``project``'s inventory (Sphinx's format version 2) to ``path``; returns its size."""
    lines = [f"{name} py:{role} 1 {uri} -\n" for name, role, uri in _entries(project)]
    header = (
        "# Sphinx inventory version 2\n"
        f"# Project: {project}\n"
        f"# Version: {version}\n"
        "# The remainder of this file is compressed using zlib.\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header.encode() + zlib.compress("".join(lines).encode()))
    return len(lines)


def _version(project: str) -> str:
    if project == "python":
        import platform

        return platform.python_version()
    return getattr(importlib.import_module(project), "__version__", "")


def use_offline_inventories(app: Sphinx, config: Config) -> None:
    """Point every project of ``MODULES`` and ``EXPLICIT`` in ``intersphinx_mapping`` at its written inventory."""
    folder = Path(app.doctreedir) / "offline_inventories"
    mapping = dict(config.intersphinx_mapping)
    for project in [*MODULES, *EXPLICIT]:
        if project not in mapping:
            continue
        url = mapping[project][0]
        path = folder / f"{project}.inv"
        count = write_inventory(project, _version(project), path)
        mapping[project] = (url, (str(path),))
        logger.info("offline_inventory: %s, %d names from the installed package", project, count)
    config.intersphinx_mapping = mapping


def compare(project: str, url: str, published: bytes) -> list[str]:
    """The names whose page here differs from the one in ``published`` (an ``objects.inv``)."""
    from sphinx.util.inventory import InventoryFile

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "ours.inv"
        write_inventory(project, _version(project), path)
        ours = InventoryFile.loads(path.read_bytes(), uri=url)
    real = InventoryFile.loads(published, uri=url)
    real_uris = {name: item.uri for items in real.data.values() for name, item in items.items()}
    problems = []
    for items in ours.data.values():
        for name, item in items.items():
            if name in real_uris and real_uris[name] != item.uri:
                problems.append(f"{name}: linked to {item.uri}, documented at {real_uris[name]}")
    return sorted(problems)


def main() -> int:
    """Compare every written inventory with the published one (needs the network)."""
    import runpy
    import urllib.request

    mapping = runpy.run_path(str(Path(__file__).resolve().parents[1] / "conf.py"))["intersphinx_mapping"]
    status = 0
    for project in [*MODULES, *EXPLICIT]:
        url = mapping[project][0].rstrip("/") + "/"
        try:
            with urllib.request.urlopen(url + "objects.inv", timeout=60) as response:
                published = response.read()
        except OSError as err:
            print(f"{project}: could not fetch {url}objects.inv ({err})")
            status |= 2
            continue
        problems = compare(project, url, published)
        print(f"{project}: {len(problems)} page(s) differ from {url}objects.inv")
        for line in problems:
            print("   ", line)
        status |= bool(problems)
    return status



def setup(app: Sphinx) -> dict:
    app.setup_extension("sphinx.ext.intersphinx")
    # before intersphinx validates the mapping (priority 800)
    app.connect("config-inited", use_offline_inventories, priority=400)
    return {"parallel_read_safe": True, "parallel_write_safe": True}


if __name__ == "__main__":
    raise SystemExit(main())
