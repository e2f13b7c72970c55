"""The documentation: every public function and class documented, and the site built with no warning.

The site (mkdocs + mkdocstrings, ``make docs``) reads the docstrings from the source without importing
jaxdem and generates the case-file and CLI pages from the SCHEMA and the parsers (tools/docs_pages.py), so
a key, an option or a docstring that breaks the build fails here.
"""
import ast
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _public_definitions():
    """(file, name, node) of every public module-level function and class, and of their public methods, in the
    modules the site gives an API page (``tools/docs_pages.public_modules``: one notion of public for both)."""
    sys.path.insert(0, str(ROOT / "tools"))
    from docs_pages import public_modules
    for module in public_modules():
        path = ROOT.joinpath(*module.split("."))
        path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
                yield path, node.name, node
                if isinstance(node, ast.ClassDef):
                    for m in node.body:
                        if isinstance(m, ast.FunctionDef) and not m.name.startswith("_"):
                            yield path, f"{node.name}.{m.name}", m


def test_every_public_function_and_class_has_a_docstring():
    found = list(_public_definitions())
    assert len(found) > 400  # the walk sees the packages
    missing = [f"{p.relative_to(ROOT)}: {name}" for p, name, node in found if not ast.get_docstring(node)]
    assert not missing, "public names without a docstring:\n" + "\n".join(missing)


def test_the_site_builds_with_no_warning(tmp_path):
    mkdocs = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")]
    run = subprocess.run(mkdocs, cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert run.returncode == 0, run.stdout + run.stderr
    site = tmp_path / "site"
    for page in ("index.html", "physics/index.html", "results/index.html", "case_file/index.html",
                 "cli/index.html", "api/jaxdem.device.step/index.html", "api/calibration.bulk/index.html"):
        assert (site / page).is_file(), page
    step = (site / "api/jaxdem.device.step/index.html").read_text()
    assert "jaxdem.device.step.make_step" in step and "jaxdem.device.step.SimState" in step  # docstrings rendered
    cli = (site / "cli/index.html").read_text()
    assert "--no-progress" in cli and "--observable" in cli  # both commands' options
    keys = (site / "case_file/index.html").read_text()
    assert "surface_energy" in keys and "size_distribution" in keys


def _actions(parser, prog):
    import argparse
    yield prog, parser, None
    for action in parser._actions:  # argparse keeps its options and subcommands here
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _actions(sub, f"{prog} {name}")
        elif action.dest != "help" and not isinstance(action, argparse._VersionAction):
            yield prog, parser, action


def test_every_cli_option_has_help_and_shows_its_default():
    from calibration.cli import parser as calibrate_parser
    from jaxdem.host.cli import ShowDefaults
    from jaxdem.host.cli import parser as jaxdem_parser
    seen = 0
    for top, prog in ((jaxdem_parser(), "jaxdem"), (calibrate_parser(), "jaxdem-calibrate")):
        for where, parser, action in _actions(top, prog):
            if action is None:
                assert parser.formatter_class is ShowDefaults, where
                continue
            seen += 1
            assert action.help, f"{where}: {action.option_strings or action.dest} has no help"
            shown = parser.formatter_class(prog)._get_help_string(action) % vars(action)
            if action.option_strings and not action.required and action.default not in (None, False, []):
                assert "default" in shown, (where, action.option_strings, shown)
    assert seen > 80
    help_text = " ".join(calibrate_parser()._subparsers._group_actions[0].choices["fit"].format_help().split())
    assert "(default: 0.01)" in help_text and "(default: pair_impact)" in help_text
