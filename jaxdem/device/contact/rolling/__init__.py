"""Rolling-resistance laws (torques against the relative rolling of two bodies), one per file; importing
the package registers every file's law."""
import importlib
import pkgutil

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")
