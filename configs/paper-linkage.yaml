# The finger of Quennouelle & Gosselin (2011), doi:10.5194/ms-2-73-2011,
# written as a linkage for the generic model (docs/linkage.md). It is the
# same finger as configs/paper.yaml, which runs the paper's closed forms
# (Eqs. 12-18); the tests check that the two give the same equilibria,
# contact events, K_M and T.
#
# Geometry of Sect. 3.1 (lengths in mm: e = 6, h = 54, g = 10, b = 8, c = 54,
# l_x = 25, l_y = 20, d_1 = 10, d_2 = 9; phi = 134.5 deg), laid out as
# Eq. (14) requires (docs/reading.md, R12): the pivot of link d at (e, g) in
# the first phalanx's frame, link d turned clockwise by th_1 from link a, the
# actuator's attachment on d's line at d_1 from the pivot, away from d's far
# end, and its fixed end at l from O at polar angle 2 alpha - gamma. Each
# body's points are in its own frame, x along the body's axis:
#   phalanx_1: x along the first phalanx (angle th_p);
#   phalanx_2: x along the second phalanx (angle th_p + th_q), so b_c lies at
#     b (cos, sin)(-atan(g/h) - phi);
#   crank (link d): x from its pivot to its far end c_d;
#   coupler (link c): x from c_d to b_c.
# The joint angles are the paper's: th_p from the base x axis, and th_1 ..
# th_4 the interior angles of the four-bar (pivot_d, joint_q, b_c, c_d), each
# measured counter-clockwise from the ray to the first point to the ray to the
# second (the `angle:` of each joint).

linkage:
  bodies:
    ground:
      points:
        O: [0 mm, 0 mm]
        x_axis: [10 mm, 0 mm]
        actuator_base: [5.88235294117647 mm, 31.4705882352941 mm]   # l (cos, sin)(2 alpha - gamma)
    phalanx_1:
      points:
        O: [0 mm, 0 mm]
        pivot_d: [6 mm, 10 mm]     # (e, g)
        joint_q: [60 mm, 0 mm]     # m = h + e
    phalanx_2:
      points:
        joint_q: [0 mm, 0 mm]
        b_c: [-6.55253370659299 mm, -4.58958625847284 mm]
        tip: [100 mm, 0 mm]        # the contact segment's far end (beyond q_c's reach)
    crank:
      points:
        pivot: [0 mm, 0 mm]
        c_d: [19 mm, 0 mm]         # d = d_1 + d_2
        attach: [-10 mm, 0 mm]     # d_1 from the pivot, away from c_d
    coupler:
      points:
        c_d: [0 mm, 0 mm]
        b_c: [54 mm, 0 mm]         # c

  joints:
    th_p: {connects: [ground.O, phalanx_1.O], angle: [ground.x_axis, phalanx_1.joint_q],
           stiffness: 0 N*mm/rad, rest: 45 deg}
    th_1: {connects: [phalanx_1.pivot_d, crank.pivot], angle: [crank.c_d, phalanx_1.joint_q],
           stiffness: 1 N*mm/rad, rest: 90 deg}
    th_2: {connects: [phalanx_1.joint_q, phalanx_2.joint_q], angle: [phalanx_1.pivot_d, phalanx_2.b_c],
           stiffness: 0 N*mm/rad, rest: 1.437 rad}
    th_3: {connects: [phalanx_2.b_c, coupler.b_c], angle: [phalanx_2.joint_q, coupler.c_d],
           stiffness: 0 N*mm/rad, rest: 1.819 rad}
    th_4: {connects: [coupler.c_d, crank.c_d], angle: [coupler.b_c, crank.pivot],
           stiffness: 0 N*mm/rad, rest: 1.457 rad}

  # Sect. 3.2.2: the compliant prismatic actuator, rho0 in series with k_rho.
  actuator:
    kind: prismatic
    between: [ground.actuator_base, crank.attach]
    stiffness: 1e3 N/m

  # Sect. 3.2.3: the fixed object, an isotropic spring k_c at each contact
  # point (Eq. 19); the contact lines are the phalanx axes.
  contacts:
    p: {phalanx: phalanx_1, segment: [phalanx_1.O, phalanx_1.joint_q], side: left,
        object_point: [15 mm, 20 mm], stiffness: 1e6 N/m, model: stick}
    q: {phalanx: phalanx_2, segment: [phalanx_2.joint_q, phalanx_2.tip], side: left,
        object_point: [15 mm, 65 mm], stiffness: 1e6 N/m, model: stick}

  coordinates: [th_p, th_1]
  phalanges: [phalanx_1, phalanx_2]

# Fig. 5 (a)-(d): the stiffnesses of each mechanism (torsional ones in N*mm/rad).
mechanisms:
  a:
    description: "conventional UM with compliant actuator, rigid object (also Figs. 4 and 6)"
  b:
    description: "mechanism (a) grasping a compliant object, k_c = k_rho / 2"
    contacts: {p: {stiffness: 500 N/m}, q: {stiffness: 500 N/m}}
  c:
    description: "compliant mechanism, rigid object: first phalanx softer than the second"
    joints:
      th_p: {stiffness: 1 N*mm/rad}
      th_1: {stiffness: 2 N*mm/rad}
      th_2: {stiffness: 1 N*mm/rad}
      th_3: {stiffness: 1 N*mm/rad}
      th_4: {stiffness: 1 N*mm/rad}
  d:
    description: "poor compliant design, rigid object: first phalanx too stiff"
    joints:
      th_p: {stiffness: 4 N*mm/rad}
      th_1: {stiffness: 1 N*mm/rad}

sweep:
  start: 15 mm
  stop: 35 mm
  points: 201

qsm:
  steps: [0.2 mm, 20 um, 2 um, 0.2 um]
