"""heightrecon: reconstruct a height field from its normal map.

The normal map and its inverse share one `Discretization` (D. Eberly, "Reconstructing a Height
Field from a Normal Map", Sections 2–3): the forward model makes maps, `reconstruct` inverts them.

The public names, listed in ``__init__.pyi``, are imported on first use (PEP 562), so that
``import heightrecon`` and the command line start without loading JAX until a name needs it.
"""

import ast as _ast
from importlib import import_module as _import_module
from importlib.metadata import PackageNotFoundError as _PackageNotFoundError, version as _version
from pathlib import Path as _Path

try:
    __version__ = _version("heightrecon")
except _PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"


def _public_sources() -> dict[str, str]:
    """Each public name and the submodule that defines it (a submodule maps to itself), read
    from the imports of ``__init__.pyi``: one list serves type checkers and this lazy loader."""
    stub = _ast.parse((_Path(__file__).parent / "__init__.pyi").read_text(encoding="utf-8"))
    sources = {}
    for statement in stub.body:
        if isinstance(statement, _ast.ImportFrom):
            for alias in statement.names:
                sources[alias.asname or alias.name] = statement.module or alias.name
    return sources


_SOURCES = _public_sources()

__all__ = sorted(_SOURCES)  # pyright: ignore[reportUnsupportedDunderAll]  (__init__.pyi lists them)


def __getattr__(name: str):
    """Import the submodule that defines public `name` on first use, and keep the value."""
    source = _SOURCES.get(name)
    if source is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = _import_module(f"{__name__}.{source}")
    value = module if source == name else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The public names and the module's own dunders, not the helpers this file imports."""
    return sorted({*__all__, *(name for name in globals() if name.startswith("__"))})
