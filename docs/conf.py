"""Sphinx configuration of the cc_torchrl documentation.

Build (from the repository root)::

    pip install -e ".[docs]"
    sphinx-build -W --keep-going -n -b html docs docs/_build/html

The build runs offline: see ``_ext/offline_inventory.py`` for how the references to Python,
torch, tensordict, torchrl and gymnasium are resolved without the network.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cc_torchrl

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))

project = "cc_torchrl"
author = "the cc_torchrl developers"
copyright = "the cc_torchrl developers"  # noqa: A001 (Sphinx's name)
release = cc_torchrl.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.doctest",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "sphinx_gallery.gen_gallery",
    # this project's own, in _ext/
    "offline_inventory",
    "config_reference",
    "loss_reference",
    "benchmark_results",
    "health_reference",
    "resume_reference",
    "public_api",
]

templates_path = ["_templates"]
exclude_patterns = ["_build", "tutorials/README.rst"]
nitpicky = True
nitpick_ignore = [
    # omegaconf documents its API in prose only: no inventory, online or offline, holds
    # DictConfig, which cc_torchrl.trainers.train and cc-train's main take.
    ("py:class", "omegaconf.dictconfig.DictConfig"),
]

# -- autodoc / autosummary / napoleon --------------------------------------------------------

autosummary_generate = True
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_preserve_defaults = True
autodoc_type_aliases = {
    # torchrl's SoftUpdate (PairSoftUpdate's base) annotates its argument with this bare name
    "LossModule": "torchrl.objectives.LossModule",
}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = False  # the types are in the signatures

# -- intersphinx -----------------------------------------------------------------------------
# offline_inventory writes these projects' inventories from the installed packages and
# points intersphinx at them, so references are checked against the code that runs, offline;
# `python docs/_ext/offline_inventory.py` (online) compares its pages with the published ones.

intersphinx_mapping = {
    "python": ("https://docs.python.org/3", None),
    "torch": ("https://docs.pytorch.org/docs/stable", None),
    "tensordict": ("https://docs.pytorch.org/tensordict/stable", None),
    "torchrl": ("https://docs.pytorch.org/rl/stable", None),
    "gymnasium": ("https://gymnasium.farama.org", None),
}

# -- doctest ---------------------------------------------------------------------------------
# ``sphinx-build -b doctest`` runs the ``.. doctest::`` blocks of these pages. The docstrings'
# examples run under pytest (``--doctest-modules``, in their own module's namespace), so the
# builder leaves the plain ``>>>`` blocks that autodoc copies into the API pages alone.

doctest_test_doctest_blocks = ""
doctest_global_setup = "import torch"

# -- sphinx-gallery: the tutorials in tutorials/ are executed on every build -------------------

sphinx_gallery_conf = {
    "examples_dirs": "tutorials",
    "gallery_dirs": "generated/tutorials",
    "filename_pattern": r"\.py$",  # execute every tutorial
    "abort_on_example_error": True,
    "download_all_examples": False,
    "reference_url": {"cc_torchrl": None},  # link cc_torchrl's names in the code to this API
}

# -- HTML ------------------------------------------------------------------------------------

html_theme = "furo"
html_title = f"cc_torchrl {release}"
