"""Multi-element generalised polynomial chaos (paper section 3.2).

The random space is cut into boxes of the unit cube of probabilities
`u_i = CDF_i(X_i)` (`_element`), each with its own local gPC (`_local`); the
global moments are recombined from the local ones (eqs 18-20, `_result`), and
elements split adaptively during the time integration (eqs 21-24,
`_splitting`; the loop in `_adaptive`).
"""

from ._element import Element as Element
from ._megpc import megpc as megpc
from ._result import MEgPCResult as MEgPCResult
from ._splitting import AdaptiveSplitting as AdaptiveSplitting
