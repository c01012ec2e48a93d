"""Modules imported on first use: a heavy library a module needs on some paths only.

``pd = lazy_module("pandas")`` binds ``pd`` to a stand-in that imports pandas at its first
attribute access and then forwards to it, so that importing the module that says it (e.g.
for a parameter class) costs nothing until pandas is really used. Unlike
:class:`importlib.util.LazyLoader`, the stand-in is not put into ``sys.modules``: other
libraries that look there to see whether pandas is loaded (pyarrow does) are not misled
into loading it.

>>> json = lazy_module("json")
>>> json.dumps([1])
'[1]'
"""

from __future__ import annotations

import importlib
import sys
from types import ModuleType
from typing import Any

__all__ = ["lazy_module"]


class _Lazy(ModuleType):
    def __getattr__(self, attr: str) -> Any:
        module = importlib.import_module(self.__name__)
        self.__dict__.update(module.__dict__)  # later lookups skip __getattr__
        return getattr(module, attr)


def lazy_module(name: str) -> ModuleType:
    """``name``, imported when one of its attributes is first used (at once if it is
    imported already)."""
    if name in sys.modules:
        return sys.modules[name]
    return _Lazy(name)
