"""The build step that bundles the examples (pyproject.toml holds everything else): the case files, the
notebooks and the saved mini results (their JSON) of the checkout are copied into the package as
``jaxdem/examples/``, so that a non-editable install carries them (``jaxdem examples DIR`` copies them out,
``jaxdem info NAME`` finds a bundled case by name). An editable install reads them from the checkout."""
import os
import shutil

from setuptools import setup
from setuptools.command.build_py import build_py

EXAMPLES = ("cases", "notebooks", os.path.join("docs", "mini_results"))
SKIP = shutil.ignore_patterns("*.png", "*.h5", ".ipynb_checkpoints", "__pycache__", "runs")


class BuildWithExamples(build_py):
    def run(self):
        super().run()
        here = os.path.dirname(os.path.abspath(__file__))
        for folder in EXAMPLES:
            source = os.path.join(here, folder)
            if os.path.isdir(source):
                shutil.copytree(source, os.path.join(self.build_lib, "jaxdem", "examples", folder), ignore=SKIP,
                                dirs_exist_ok=True)


setup(cmdclass={"build_py": BuildWithExamples})
