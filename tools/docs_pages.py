"""The generated pages of the documentation site (an mkdocs hook, named in mkdocs.yml).

- ``index.md``: the README;
- ``case_file.md``: every case-file key, from the SCHEMA (``jaxdem.host.config.reference_markdown``);
- ``cli.md``: the help of every command of ``jaxdem`` and ``jaxdem-calibrate``, from their parsers;
- ``api/<module>.md``: one page per public module of jaxdem and calibration (mkdocstrings renders the
  docstrings of its public functions and classes).

The pages exist only in the built site: the README, the SCHEMA and the parsers stay the one source.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys

from mkdocs.structure.files import File

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("jaxdem", "calibration")


def public_modules():
    """Dotted names of the modules of jaxdem and calibration whose path has no part starting with ``_``
    (the bundled examples folder, jaxdem/examples/, left out)."""
    names = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[:2] == ("jaxdem", "examples"):  # the bundled case files and notebooks (a build's copy)
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if any(p.startswith("_") for p in parts):
                continue
            names.append(".".join(parts))
    return names


def _help_pages(parser: argparse.ArgumentParser, prog: str):
    """(title, help text) of a parser and of each of its subcommands."""
    yield prog, parser.format_help()
    for action in parser._actions:  # argparse keeps its subcommands here; there is no public accessor
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield f"{prog} {name}", sub.format_help()


def cli_markdown():
    """The CLI page: each command's help as argparse prints it."""
    os.environ["COLUMNS"] = "110"  # the help's line width, the same on every machine
    sys.path.insert(0, str(ROOT))
    from calibration.cli import parser as calibrate_parser
    from jaxdem.host.cli import parser as jaxdem_parser
    lines = ["# Command line", "",
             "Every command and option, as `--help` prints it (generated from the parsers).", ""]
    for parser, prog in ((jaxdem_parser(), "jaxdem"), (calibrate_parser(), "jaxdem-calibrate")):
        for title, text in _help_pages(parser, prog):
            lines += [f"## `{title}`", "", "```text", text.rstrip(), "```", ""]
    return "\n".join(lines)


def case_file_markdown():
    """The case-file page: the reference table of every key (the README holds the same table)."""
    sys.path.insert(0, str(ROOT))
    from jaxdem.host.config import reference_markdown
    return "# Case-file keys\n\nEvery key of a case file, its default and what it means (from the SCHEMA).\n\n" + \
        reference_markdown() + "\n"


def api_markdown(module):
    return f"# `{module}`\n\n::: {module}\n"


def on_config(config, **kwargs):
    api = [{m: f"api/{m}.md"} for m in public_modules()]
    config["nav"] = [{"Home": "index.md"}, {"Physics": "physics.md"}, {"Results": "results.md"},
                     {"Case file": "case_file.md"}, {"Command line": "cli.md"}, {"API": api}]
    return config


def on_files(files, config, **kwargs):
    pages = {"index.md": (ROOT / "README.md").read_text(), "case_file.md": case_file_markdown(),
             "cli.md": cli_markdown()}
    pages.update({f"api/{m}.md": api_markdown(m) for m in public_modules()})
    for path, text in pages.items():
        files.append(File.generated(config, path, content=text))
    return files
