"""The public names of heightrecon, for type checkers and for the lazy loader of `__init__.py`
(which reads this file: each name is imported from its submodule on first use)."""

from . import conventions as conventions, io as io, surfaces as surfaces
from ._camera import (
    Camera as Camera,
    DepthReconstruction as DepthReconstruction,
    normals_from_depth as normals_from_depth,
    reconstruct_depth as reconstruct_depth,
)
from ._devices import (
    shard_batch as shard_batch,
    shard_rows as shard_rows,
)
from ._discretization import (
    Discretization as Discretization,
    seed_example as seed_example,
)
from ._encoding import (
    compress as compress,
    decode as decode,
    decompress as decompress,
    encode as encode,
    quantization_step as quantization_step,
)
from ._forward import (
    height_gradient as height_gradient,
    intensity as intensity,
    normals_from_height as normals_from_height,
    normals_from_slopes as normals_from_slopes,
)
from ._gradient import (
    divergence as divergence,
    gradient_matrix as gradient_matrix,
    gradient_operator as gradient_operator,
)
from ._identify import (
    Identification as Identification,
    identify as identify,
)
from ._metrics import (
    error_modulo_null_space as error_modulo_null_space,
    rmse as rmse,
    rmse_modulo_null_space as rmse_modulo_null_space,
)
from ._null_space import (
    NullSpace as NullSpace,
    null_space as null_space,
)
from ._objective import (
    default_weight as default_weight,
)
from ._problem import (
    Problem as Problem,
)
from ._reconstruct import (
    METHODS as METHODS,
    SlopesWarning as SlopesWarning,
    choose_method as choose_method,
    reconstruct as reconstruct,
    reconstruct_slopes as reconstruct_slopes,
    slopes_from_normals as slopes_from_normals,
)
from ._solution import (
    AbstractMethod as AbstractMethod,
    CheckerboardWarning as CheckerboardWarning,
    NotConvergedError as NotConvergedError,
    Reconstruction as Reconstruction,
)
from ._solvers import (
    CG as CG,
    DCT as DCT,
    DST as DST,
    FFT as FFT,
    Bilateral as Bilateral,
    Consistent as Consistent,
    NumericalPrecisionWarning as NumericalPrecisionWarning,
    Reweighted as Reweighted,
    Robust as Robust,
    Telescoping as Telescoping,
)
from ._validate import (
    HalfPrecisionWarning as HalfPrecisionWarning,
    SteepNormalsWarning as SteepNormalsWarning,
)

__version__: str
__all__: list[str]
