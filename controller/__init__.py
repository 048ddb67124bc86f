"""Controller design for the saucer UAV.

Generic LMI state-feedback synthesis (H-infinity, H2, mixed H2/H-infinity, polytopic robust
versions, pole regions) lives in `controller.synthesis`, its LMI building blocks in
`controller.lmi`; solver-independent norms in `controller.norms`; exact Riccati references in
`controller.references`; exceptions in `controller.exceptions`.  Nothing is imported here so
that ``import controller`` stays cheap.
"""

import plant._jit  # noqa: F401,E402  (numba cache keyed by source; before numba)
