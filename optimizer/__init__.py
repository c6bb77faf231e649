"""The paper's AO-SCA algorithm and its benchmark schemes (cvxpy + Clarabel): the oracle.

Not built yet: see issue 3. The package exists so that the layout is importable.
"""

__all__: list[str] = []
