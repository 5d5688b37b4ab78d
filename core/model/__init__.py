"""The model of Quennouelle & Gosselin (2011), Sect. 2-3, on SI floats.

Pure computation (numpy, numba or plain Python, ``jit``): no configuration parsing, units library,
file I/O or printing. Modules:

- ``design``    the design vector (geometry, stiffnesses, object) and ``FingerDesign``, whose
                fields are the parameter schema (``PARAMETERS``: order, unit, bound, config key)
- ``qg2011``    everything specific to the paper's finger (Eqs. 12-18, Sect. 3.3.1): the provider
- ``mechanism`` the single binding of the solvers to a provider, and the list of what one gives
- ``workspace`` the names (W_*, K_*, VEC_*) by which every module indexes the workspace
- ``dense``     the small dense solve of Newton, T and Eq. 22 for any number of unknowns
- ``statics``   S = tau_psi + G^T tau_lambda + H^T tau_rho - J^T f (Eqs. 2, 19, 21, 22), energy V
- ``stiffness`` K_psi, K_l, K_rho, K_Et, K_En, K_M, T (Eqs. 7, 11, 23-25, Sect. 3.2.6)
- ``ksm``       kinemastatic model: Newton + continuation + located contact events
- ``qsm``       quasi-static model as the paper runs it (Sect. 3.3.3)
- ``points``    derived quantities of a sweep row (forces, margins, K_M, T)
- ``api``       Python entry points that raise ``errors`` instead of status codes
- ``jit``       the kernels' decorator: numba's compiled code, or the same Python uncompiled
- ``grid``, ``variant_names``  the QSM grid and the variants' names, without the kernels

Glossary (paper symbol -> code name; units):

==============  =====================  ===================================
paper           code                   meaning [unit]
==============  =====================  ===================================
psi             (th_p, th_1), psi      generalized coordinates [rad]
th_p            theta_p, th_p          first phalanx angle [rad]
th_1..th_4      theta_1.., th_1..      four-bar joint angles [rad]
lambda          lam                    dependent joints (th_2, th_3, th_4) [rad]
th_q            theta_q, th_q          second phalanx relative to first, th_2 + phi - pi [rad]
rho, rho0       rho, rho0              actual / commanded actuator length [m]
G               G                      d lambda / d psi (Eq. 13) [1]
H               H                      d rho / d psi (Eq. 15) [m/rad]
eta             eta                    d th_q / d th_1 [1]
J_p, J_q        J                      contact Jacobians (Eqs. 16-18) [m/rad]
k_p, k_1..k_4   k_p, k_1..k_4          joint stiffnesses [N*m/rad]
k_rho           k_rho                  actuator spring [N/m]
k_c (k_p, k_q)  k_c_p, k_c_q           object stiffness at contact p, q [N/m]
p_c, q_c        (x_pc, y_pc), ...      contact points on the object [m]
th_pc, th_qc    th_pc, th_qc           contact angles (Sect. 3.2.3) [rad]
l_p, l_q        l_p, l_q               contact distances along the phalanges [m]
tau_rho         tau_rho                k_rho (rho - rho0) [N]
f_t, f_n        f_tp, f_np, f_tq, ...  contact forces in the phalanx frames (Eq. 19) [N]
S               S                      static equilibrium residual (Eq. 21) [N*m]
K_M             K_M                    generalized stiffness dS/dpsi [N*m/rad]
T               T                      transmission d psi / d rho0 [rad/m]
==============  =====================  ===================================
"""
