"""Names of a package imported when first used (PEP 562), so that importing it costs nothing."""

from __future__ import annotations

import importlib


def lazy_names(package: str, namespace: dict, api: dict):
    """A module's ``__getattr__`` and ``__dir__`` for ``api`` ({name: module path}): a name is
    imported from its module when first asked for and kept in ``namespace`` (the package's
    ``globals()``)."""

    def __getattr__(name: str):
        module = api.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(api))

    return __getattr__, __dir__
