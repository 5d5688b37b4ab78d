"""The generic model: any planar linkage-driven finger (the paper's Sect. 2 formulation).

- ``arrays``     the compiled linkage (``Linkage``) and the per-configuration ``Work``
- ``refs``       how the kernels pass the linkage and its work to each other (one pointer each)
- ``kinematics`` poses along the spanning tree, loop closure, G and d2 lambda/d psi2
- ``statics``    V, S = dV/dpsi, K_M = d2V/dpsi2, T = K_M^-1 K*_0, contact forces
- ``ksm``        exact equilibria along a command sweep, contact events in any order
- ``qsm``        the paper's quasi-static update psi <- psi + T du
"""
