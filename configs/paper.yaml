# The finger of Quennouelle & Gosselin (2011, doi:10.5194/ms-2-73-2011),
# Sects. 3.1-3.3, and the four mechanisms of Fig. 5. Every quantity carries its
# unit (parsed by pint); see configs/README.md for the keys. "RN" refers to
# reading RN of docs/reading.md (the project's reading of the paper).

finger:
  # Sect. 3.1: link lengths "(in mm)" and the angle phi of the second phalanx.
  # n appears in no equation: it is a drawing dimension of Fig. 2b (R9).
  geometry:
    e: 6 mm
    h: 54 mm
    g: 10 mm
    b: 8 mm
    c: 54 mm
    n: 30 mm
    l_x: 25 mm
    l_y: 20 mm
    d_1: 10 mm
    d_2: 9 mm
    phi: 134.5 deg

  # Sect. 3.3.2: undeformed angles of the compliant joints "(in rad)".
  # th_p0 = pi/4, th_10 = pi/2. th_20..th_40 do not close the four-bar at
  # th_10 = pi/2; they are the flexures' rest angles, kept as given (R8).
  rest_angles:
    th_p0: 45 deg
    th_10: 90 deg
    th_20: 1.437 rad
    th_30: 1.819 rad
    th_40: 1.457 rad

  # Sect. 3.3.2, Fig. 4 (= mechanism a). The paper prints every stiffness "in
  # N.m^-1"; the torsional ones are read as N*mm/rad (R2). The second
  # "k_p = 10^3" of the printed list is the actuator stiffness k_rho (R3).
  stiffness:
    k_p: 0 N*mm/rad
    k_1: 1 N*mm/rad
    k_2: 0 N*mm/rad
    k_3: 0 N*mm/rad
    k_4: 0 N*mm/rad
    k_rho: 1e3 N/m

  # Sect. 3.2.3 and 3.3.2: the fixed object, one isotropic spring of stiffness
  # k_c at each contact point (R6). p_c is on the first phalanx, q_c on
  # the second; coordinates in the base frame ("p_x = 15, p_y = 20, q_x = 15,
  # q_y = 65" in mm).
  object:
    k_c: 1e6 N/m
    p_c: [15 mm, 20 mm]
    q_c: [15 mm, 65 mm]

# Fig. 5 (a)-(d), Sect. 3.3.2 (R10). Each entry overrides keys of
# `finger` (same nesting); k_rho = 1e3 N/m in all of them.
mechanisms:
  a:
    description: "conventional UM with compliant actuator, rigid object (also Figs. 4 and 6)"
    stiffness: {k_p: 0 N*mm/rad, k_1: 1 N*mm/rad, k_2: 0 N*mm/rad, k_3: 0 N*mm/rad, k_4: 0 N*mm/rad}
    object: {k_c: 1e6 N/m}
  b:
    description: "mechanism (a) grasping a compliant object, k_c = k_rho / 2"
    stiffness: {k_p: 0 N*mm/rad, k_1: 1 N*mm/rad, k_2: 0 N*mm/rad, k_3: 0 N*mm/rad, k_4: 0 N*mm/rad}
    object: {k_c: 500 N/m}
  c:
    description: "compliant mechanism, rigid object: first phalanx softer than the second (slight coupling)"
    stiffness: {k_p: 1 N*mm/rad, k_1: 2 N*mm/rad, k_2: 1 N*mm/rad, k_3: 1 N*mm/rad, k_4: 1 N*mm/rad}
    object: {k_c: 1e6 N/m}
  d:
    description: "poor compliant design, rigid object: first phalanx too stiff, both phalanges close together"
    stiffness: {k_p: 4 N*mm/rad, k_1: 1 N*mm/rad, k_2: 0 N*mm/rad, k_3: 0 N*mm/rad, k_4: 0 N*mm/rad}
    object: {k_c: 1e6 N/m}

# Sect. 3.3.2, Fig. 4: commanded actuator length rho0 from 15 mm to 35 mm,
# starting open with no contact (R11). 201 points = 0.1 mm spacing.
sweep:
  rho0_start: 15 mm
  rho0_stop: 35 mm
  points: 201

# Sect. 3.3.3, Fig. 6: QSM increments of rho0 (100 to 1e5 iterations, R11).
qsm:
  steps: [0.2 mm, 20 um, 2 um, 0.2 um]

# Beyond the paper: the QSM variants `finger report` compares with the
# paper's QSM at every step of qsm.steps (figures of error against step and
# against wall time). The paper's algorithm stays the default everywhere
# (qsm.variant, not set here, is "paper").
report:
  variants: [paper, event, corrector, heun, event+corrector]
