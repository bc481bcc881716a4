"""heightrecon: reconstruct a height field from its normal map.

The normal map and its inverse share one `Discretization` (D. Eberly, "Reconstructing a Height
Field from a Normal Map", Sections 2–3): the forward model makes maps, `reconstruct` inverts them.

The public names are imported on first use (PEP 562), so that ``import heightrecon`` and the
command line start without loading JAX until a name that needs it is used.
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("heightrecon")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"

#: Each public name and the submodule that defines it; a submodule maps to itself.
_SOURCES = {
    "conventions": "conventions",
    "io": "io",
    "surfaces": "surfaces",
    "Discretization": "_discretization",
    "seed_example": "_discretization",
    "compress": "_encoding",
    "decode": "_encoding",
    "decompress": "_encoding",
    "encode": "_encoding",
    "quantization_step": "_encoding",
    "height_gradient": "_forward",
    "intensity": "_forward",
    "normals_from_height": "_forward",
    "normals_from_slopes": "_forward",
    "divergence": "_gradient",
    "gradient_matrix": "_gradient",
    "gradient_operator": "_gradient",
    "error_modulo_null_space": "_metrics",
    "rmse_modulo_null_space": "_metrics",
    "NullSpace": "_null_space",
    "null_space": "_null_space",
    "default_weight": "_objective",
    "Problem": "_problem",
    "METHODS": "_reconstruct",
    "choose_method": "_reconstruct",
    "reconstruct": "_reconstruct",
    "slopes_from_normals": "_reconstruct",
    "CG": "_solvers",
    "DCT": "_solvers",
    "FFT": "_solvers",
    "NumericalPrecisionWarning": "_solvers",
    "Telescoping": "_solvers",
    "AbstractMethod": "_solution",
    "CheckerboardWarning": "_solution",
    "NotConvergedError": "_solution",
    "Reconstruction": "_solution",
    "HalfPrecisionWarning": "_validate",
    "SteepNormalsWarning": "_validate",
}

__all__ = sorted(_SOURCES)  # pyright: ignore[reportUnsupportedDunderAll]  (lazy: see _SOURCES)


def __getattr__(name: str):
    """Import the submodule that defines public `name` on first use, and keep the value."""
    source = _SOURCES.get(name)
    if source is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = import_module(f"{__name__}.{source}")
    value = module if source == name else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
