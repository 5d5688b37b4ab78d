"""The one place where the solvers are bound to a finger design.

The statics, stiffness, KSM and QSM modules take every finger-specific
quantity from the names re-exported here. A new finger is a new module with the
same functions (see ``qg2011.py`` for what each must provide); binding it means
changing the import below, not the solvers.
"""
from .qg2011 import (  # noqa: F401  (re-exported interface)
    BOTH_CONTACTS, FIRST_CONTACT, N_ACT, N_CONTACT, N_LAM, N_PSI, NO_CONTACT,
    contact_rule, event_index, event_values, fill_kinematics, fill_springs, four_bar_workspace,
    frozen_l_q, new_workspace, rest_configuration_into, state_after, torque_scale,
)
