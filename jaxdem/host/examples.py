"""Where the examples are: the case files (``cases/``), the notebooks and the saved mini results
(``docs/mini_results/``). From a checkout (the source tree, an editable install) they are the checkout's; a
non-editable install carries a read-only copy inside the package (``jaxdem/examples/``, bundled by
setup.py's build step), which ``jaxdem examples DIR`` copies into a folder of the user's, where the notebooks
then find them. No JAX here: the CLI resolves a bundled case's name before it starts JAX."""
from __future__ import annotations

import os
import shutil
from importlib import resources

FOLDERS = ("cases", "notebooks", os.path.join("docs", "mini_results"))
CASE_FOLDERS = ("", "mini", "paper")  # where a case name is looked for under cases/


def _is_examples(folder) -> bool:
    return os.path.isdir(os.path.join(folder, "cases", "mini")) and os.path.isdir(os.path.join(folder, "notebooks"))


def checkout_root():
    """The checkout this package runs from (jaxdem/host/examples.py -> three levels up), or None when it is
    an installed copy without one."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return root if _is_examples(root) else None


def bundled_root():
    """The read-only copy of the examples inside an installed package, or None (a checkout has none)."""
    path = str(resources.files("jaxdem") / "examples")
    return path if _is_examples(path) else None


def examples_root(start=None):
    """The examples' folder: the checkout's, else a copy made by ``jaxdem examples`` that the working directory
    (``start``) is in, else the installed package's read-only one. FileNotFoundError if there is none."""
    found = checkout_root()
    if found:
        return found
    here = os.path.abspath(start or os.getcwd())
    while True:
        if _is_examples(here):
            return here
        parent = os.path.dirname(here)
        if parent == here:
            break
        here = parent
    found = bundled_root()
    if found:
        return found
    raise FileNotFoundError("no jaxdem examples here: this install carries none and the working directory is not "
                            "in a folder made by `jaxdem examples DIR`")


def writable_root(start=None):
    """``examples_root`` where runs may be written: never the installed package's copy."""
    root = examples_root(start)
    if root == bundled_root():
        raise PermissionError(f"the examples at {root} are the installed package's (read only): copy them with "
                              "`jaxdem examples DIR` and work in DIR")
    return root


def bundled_case(name):
    """The path of the example case ``name`` ("4_1_1_at_once_dense", "mini/4_1_1_at_once_dense", with or
    without .toml), or None."""
    try:
        root = examples_root()
    except FileNotFoundError:
        return None
    stem = name if name.endswith(".toml") else name + ".toml"
    for sub in CASE_FOLDERS:
        path = os.path.join(root, "cases", sub, stem)
        if os.path.isfile(path):
            return path
    return None


def case_names():
    """The example cases by name (relative to cases/, without .toml)."""
    try:
        base = os.path.join(examples_root(), "cases")
    except FileNotFoundError:
        return []
    return sorted(os.path.relpath(os.path.join(d, f), base)[:-5] for d, _, files in os.walk(base)
                  for f in files if f.endswith(".toml"))


def copy_examples(dest):
    """Copy the case files, notebooks and saved results into ``dest`` (new, or without any of them); return the
    folders written. FileExistsError naming what is there already (nothing is overwritten)."""
    source = examples_root()
    there = [f for f in FOLDERS if os.path.exists(os.path.join(dest, f))]
    if there:
        raise FileExistsError(f"{dest} already holds {', '.join(there)}: give a new folder (nothing was copied)")
    out = []
    for folder in FOLDERS:
        src = os.path.join(source, folder)
        if os.path.isdir(src):
            shutil.copytree(src, os.path.join(dest, folder),
                            ignore=shutil.ignore_patterns("*.png", "*.h5", "__pycache__", ".ipynb_checkpoints"))
            out.append(os.path.join(dest, folder))
    return out
