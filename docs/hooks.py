"""mkdocs hook: every public function and class of the package has a docstring.

Under ``mkdocs build --strict`` a warning fails the build, so an undocumented public name fails CI
the same way a broken link does.
"""

import importlib
import inspect
import logging
import pkgutil

import jaxsph

log = logging.getLogger("mkdocs.plugins.jaxsph")


def _public_members(module):
    for name, obj in vars(module).items():
        if name.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue
        if getattr(obj, "__module__", None) == module.__name__:
            yield name, obj


def on_pre_build(config):
    for info in pkgutil.walk_packages(jaxsph.__path__, prefix="jaxsph."):
        if info.name.rsplit(".", 1)[-1].startswith("_"):
            continue
        module = importlib.import_module(info.name)
        if not inspect.getdoc(module):
            log.warning("module %s has no docstring", info.name)
        for name, obj in _public_members(module):
            if not obj.__doc__:
                log.warning("%s.%s has no docstring", info.name, name)
