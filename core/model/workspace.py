"""Names of the workspace's arrays: the layout every solver and provider indexes by.

A workspace is a tuple of arrays (views of one buffer, see the provider's
``new_workspace``) holding what the general formulation of Section 2 needs at
one configuration psi, the springs of the current contact state, and the
solvers' scratch. The solvers and the provider (``mechanism.py``) index it only
by the names below; numba reads a module-level integer as a constant, so
``ws[W_G]`` compiles to the same static tuple access as ``ws[1]``.

Shapes are in brackets, with n = N_PSI generalized coordinates, N_LAM dependent
joints, N_ACT actuated coordinates and N_CONTACT contacts of the provider.
"""
from __future__ import annotations

# --- kinematics at psi (filled by the provider's ``fill_kinematics``) ------------
W_LAM = 0  # lambda [N_LAM], dependent joint angles [rad]
W_G = 1  # G = d lambda / d psi [N_LAM, n]
W_DG = 2  # d2 lambda / d psi2 [N_LAM, n, n]
W_RHO = 3  # rho [N_ACT], actuated coordinates [m]
W_H = 4  # H = d rho / d psi [N_ACT, n] [m/rad]
W_DH = 5  # d2 rho / d psi2 [N_ACT, n, n]
W_X = 6  # contact points x_i [N_CONTACT, 2] [m]
W_J = 7  # their Jacobians [N_CONTACT, 2, n]
W_DJ = 8  # their second derivatives [N_CONTACT, 2, n, n]
W_FRAME = 9  # angle of each contact's tangent t^i [N_CONTACT] [rad]
W_DFRAME = 10  # its derivatives [N_CONTACT, n]
# --- springs of the contact state (filled by the provider's ``fill_springs``) ------
W_KPSI = 11  # k_psi [n], stiffness of the psi joints [N*m/rad]
W_PSI0 = 12  # psi_0 [n], their rest angles [rad]
W_KLAM = 13  # k_lambda [N_LAM] [N*m/rad]
W_LAM0 = 14  # lambda_0 [N_LAM] [rad]
W_KACT = 15  # k_rho [N_ACT] [N/m]
W_KCON = 16  # object stiffness of each contact [N_CONTACT] [N/m], 0 when not established
W_ANCHOR = 17  # the object's contact points x_ic [N_CONTACT, 2] [m]
# --- solver scratch: a Newton iteration or a QSM step allocates nothing ------------
W_KTERMS = 18  # the terms of K_M [N_KTERMS, n, n] (``stiffness.stiffness_terms_into``)
W_VEC = 19  # scratch vectors [N_VEC, n] (rows VEC_*)
W_CSYS = 20  # the augmented system of Eq. (22) [N_CONTACT, N_CONTACT + 1]
W_FRAME_CS = 21  # cos and sin of each frame angle [N_CONTACT, 2], so that S, K_M and Eq. 22 need no trig
N_FIELDS = 22

# Rows of W_KTERMS, in the order of Sect. 3.2.6's sum.
K_PSI, K_LAM, K_RHO, K_ET, K_EN, K_M = range(6)
N_KTERMS = 6

# Rows of W_VEC.
VEC_TRIAL = 0  # Newton's trial point (``ksm.newton``, ``ksm.polish``)
VEC_T = 1  # the predictor's tangent T (``ksm._predict``)
VEC_GUESS = 2  # the continuation's guess (``ksm._solve_from``)
VEC_SUBSTEP = 3  # the sub-stepping point (``ksm._solve_from``)
VEC_RHS = 4  # right-hand side of Eq. (22) (``statics.ejection_normal_forces_into``)
VEC_STEP = 5  # Newton's step, K_M^-1 S with its sign reversed (``ksm.newton``, ``ksm.polish``)
N_VEC = 6


def field_sizes(n_psi: int, n_lam: int, n_act: int, n_contact: int) -> tuple[int, ...]:
    """Number of floats of each field, in field order, for the given provider sizes."""
    sizes = (
        n_lam, n_lam * n_psi, n_lam * n_psi * n_psi, n_act, n_act * n_psi, n_act * n_psi * n_psi,
        n_contact * 2, n_contact * 2 * n_psi, n_contact * 2 * n_psi * n_psi, n_contact, n_contact * n_psi,
        n_psi, n_psi, n_lam, n_lam, n_act, n_contact, n_contact * 2,
        N_KTERMS * n_psi * n_psi, N_VEC * n_psi, n_contact * (n_contact + 1), n_contact * 2,
    )
    assert len(sizes) == N_FIELDS
    return sizes
