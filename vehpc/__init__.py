"""vehpc: uncertainty propagation for vehicle dynamics in JAX.

Monte Carlo (random, Latin hypercube, stratified, Sobol sampling) and generalised
polynomial chaos by collocation (ECM, Gauss, regression), on one vmapped and
jitted diffrax ensemble solve, differentiable end to end.
"""

import importlib.metadata

from . import (
    models as models,
    physics as physics,
    plot as plot,
    qoi as qoi,
    terrain as terrain,
)
from ._basis import PolynomialBasis as PolynomialBasis
from ._collocation import (
    ECM as ECM,
    AbstractCollocation as AbstractCollocation,
    Design as Design,
    Regression as Regression,
    SparseGrid as SparseGrid,
    TensorGauss as TensorGauss,
)
from ._dependence import (
    Conditional as Conditional,
    GaussianCopula as GaussianCopula,
)
from ._design import with_design as with_design
from ._distributions import (
    AbstractDistribution as AbstractDistribution,
    Beta as Beta,
    Gamma as Gamma,
    Normal as Normal,
    Uniform as Uniform,
    from_sigma_u as from_sigma_u,
)
from ._ensemble import SolveError as SolveError, solve_ensemble as solve_ensemble
from ._gpc import (
    Exceedance as Exceedance,
    GPCResult as GPCResult,
    gpc as gpc,
    gpc_design as gpc_design,
)
from ._io import load as load, save as save
from ._marginals import (
    Empirical as Empirical,
    Exponential as Exponential,
    GridDensity as GridDensity,
    LogNormal as LogNormal,
    LogUniform as LogUniform,
    Triangular as Triangular,
    TruncatedNormal as TruncatedNormal,
    Weibull as Weibull,
)
from ._megpc import (
    AdaptiveSplitting as AdaptiveSplitting,
    Element as Element,
    MEgPCResult as MEgPCResult,
    megpc as megpc,
)
from ._model import (
    AbstractHostModel as AbstractHostModel,
    AbstractModel as AbstractModel,
)
from ._montecarlo import (
    MonteCarloResult as MonteCarloResult,
    monte_carlo as monte_carlo,
)
from ._multiindex import (
    AbstractTruncation as AbstractTruncation,
    AdaptiveDegree as AdaptiveDegree,
    Hyperbolic as Hyperbolic,
    Terms as Terms,
    TotalDegree as TotalDegree,
    total_degree as total_degree,
)
from ._polynomials import (
    AbstractPolynomials as AbstractPolynomials,
    Hermite as Hermite,
    Jacobi as Jacobi,
    Laguerre as Laguerre,
    Legendre as Legendre,
    Tabulated as Tabulated,
    stieltjes as stieltjes,
)
from ._problem import Integrator as Integrator, Problem as Problem
from ._progress import (
    AbstractProgressMeter as AbstractProgressMeter,
    NoProgressMeter as NoProgressMeter,
    TextProgressMeter as TextProgressMeter,
    TqdmProgressMeter as TqdmProgressMeter,
)
from ._reliability import (
    Event as Event,
    FailureProbability as FailureProbability,
    FORMResult as FORMResult,
    form as form,
    importance_sampling as importance_sampling,
    monte_carlo_probability as monte_carlo_probability,
    reliability_index as reliability_index,
    subset_simulation as subset_simulation,
)
from ._sampling import (
    SAMPLERS as SAMPLERS,
    AbstractSampler as AbstractSampler,
    LatinHypercube as LatinHypercube,
    RandomSampler as RandomSampler,
    Sobol as Sobol,
    Stratified as Stratified,
    sample_unit as sample_unit,
)
from ._sparse import SparseRegression as SparseRegression
from ._statistics import SobolIndices as SobolIndices

try:
    __version__ = importlib.metadata.version("vehpc")
except importlib.metadata.PackageNotFoundError:  # a source tree, not installed
    __version__ = "unknown"

from ._cache import (  # noqa: E402
    enable_default as _enable_default_cache,
    use_cpu_kernel_emitters as _use_cpu_kernel_emitters,
)
from ._malloc import keep_freed_memory as _keep_freed_memory  # noqa: E402

# Importing vehpc compiles nothing, and XLA reads its flags at the first compile.
_use_cpu_kernel_emitters()
_enable_default_cache()
_keep_freed_memory()
