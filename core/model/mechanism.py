"""The one place where the solvers are bound to a finger: its provider's interface.

The solvers (``statics``, ``stiffness``, ``ksm``, ``qsm``, ``qsm_variants``,
``batch``, ``points``, ``api``) take everything finger-specific from the names
re-exported here and import no provider themselves. ``qg2011.py``, the closed
forms of the paper's finger (Eqs. 12-18), is the provider bound below; another
finger is another module with the same names, bound by changing this import.

What a provider gives (units: lengths [m], angles [rad]; ``p`` its design vector):

* sizes: N_PSI generalized coordinates, N_LAM dependent joints, N_ACT actuated
  coordinates, N_CONTACT contacts; the contact states NO_CONTACT, FIRST_CONTACT,
  BOTH_CONTACTS (Sect. 3.3.1);
* the workspace (layout and names in ``workspace.py``): ``new_workspace()``,
  ``fill_kinematics(th_p, th_1, p, l_q, ws)`` (False outside the workspace) and
  ``fill_springs(p, state, ws)``;
* the design's start and scales: ``rest_configuration_into(p, psi)``,
  ``torque_scale(p, rho0)`` [N*m], ``four_bar_workspace(p)`` (the th_1 range),
  ``actuator_length(th_p, th_1, p)`` [m];
* the contact rule: ``contact_rule``, ``event_values``, ``event_index``,
  ``state_after``, ``frozen_l_q``;
* the angles reported beside psi: ``four_bar(th_1, p)`` (th_2, th_3, th_4),
  ``distal_angle(th_2, p)`` (th_q) and ``second_contact_angle(th_p, p)`` (th_qc).
"""
from .qg2011 import (  # noqa: F401  (re-exported interface)
    BOTH_CONTACTS, FIRST_CONTACT, N_ACT, N_CONTACT, N_LAM, N_PSI, NO_CONTACT,
    actuator_length, contact_rule, distal_angle, event_index, event_values, fill_kinematics,
    fill_springs, four_bar, four_bar_workspace, frozen_l_q, new_workspace,
    rest_configuration_into, second_contact_angle, state_after, torque_scale,
)
