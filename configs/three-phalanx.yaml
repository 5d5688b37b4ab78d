# A classic three-phalanx linkage-driven underactuated finger (Birglen,
# Laliberte & Gosselin, "Underactuated Robotic Hands", 2008): one four-bar per
# phalanx, each stacked on the previous phalanx, driven by a rotary motor on
# the first crank through a torsional compliance, held open by two return
# springs, closing on a fixed object with a point in reach of each phalanx.
# Not in Quennouelle & Gosselin (2011): the generic model (docs/linkage.md)
# runs it with the same KSM, QSM and studies as the paper's finger.
#
# Every body's points are given in one drawing of the open finger, straight
# along x (all body frames at the base frame in that pose), so each joint's
# angle is its body's rotation from the drawing and the rest pose is the
# drawing: the loops close there exactly.
#   phalanx_1: O_1 (base joint) to O_2, 50 mm; phalanx_2: O_2 to O_3, 35 mm;
#   phalanx_3: O_3 to the tip, 25 mm. Crank_1 (the motor's) turns about O_1,
#   link_2 about O_2 (output of the first four-bar, input of the second);
#   coupler_1 joins crank_1 to link_2, coupler_2 joins link_2 to phalanx_3.

linkage:
  bodies:
    ground:
      points: {O_1: [0 mm, 0 mm]}
    phalanx_1:
      points: {O_1: [0 mm, 0 mm], O_2: [50 mm, 0 mm], spring_2: [42 mm, 6 mm]}
    phalanx_2:
      points: {O_2: [50 mm, 0 mm], O_3: [85 mm, 0 mm], spring_2: [58 mm, 6 mm],
               spring_3: [77 mm, 5 mm]}
    phalanx_3:
      points: {O_3: [85 mm, 0 mm], tip: [110 mm, 0 mm], B_2: [87.7362 mm, -7.5175 mm],
               spring_3: [93 mm, 5 mm]}
    crank_1:
      points: {O_1: [0 mm, 0 mm], A_1: [-2.6047 mm, -14.7721 mm]}
    coupler_1:
      points: {A_1: [-2.6047 mm, -14.7721 mm], B_1: [54.1042 mm, -11.2763 mm]}
    link_2:
      points: {O_2: [50 mm, 0 mm], B_1: [54.1042 mm, -11.2763 mm], A_2: [46.5798 mm, -9.3969 mm]}
    coupler_2:
      points: {A_2: [46.5798 mm, -9.3969 mm], B_2: [87.7362 mm, -7.5175 mm]}

  joints:
    theta_1: {connects: [ground.O_1, phalanx_1.O_1]}
    motor: {connects: [ground.O_1, crank_1.O_1]}
    theta_2: {connects: [phalanx_1.O_2, phalanx_2.O_2]}
    theta_3: {connects: [phalanx_2.O_3, phalanx_3.O_3]}
    link_2: {connects: [phalanx_1.O_2, link_2.O_2]}
    A_1: {connects: [crank_1.A_1, coupler_1.A_1]}
    B_1: {connects: [coupler_1.B_1, link_2.B_1]}
    A_2: {connects: [link_2.A_2, coupler_2.A_2]}
    B_2: {connects: [coupler_2.B_2, phalanx_3.B_2]}

  # Return springs across the two distal joints, unstretched in the open pose.
  springs:
    return_2: {between: [phalanx_1.spring_2, phalanx_2.spring_2], stiffness: 200 N/m, free_length: 16 mm}
    return_3: {between: [phalanx_2.spring_3, phalanx_3.spring_3], stiffness: 200 N/m, free_length: 16 mm}

  # The motor turns crank_1 to its commanded angle through a torsional compliance.
  actuator: {kind: rotary, joint: motor, stiffness: 0.2 N*m/rad}

  contacts:
    c_1: {phalanx: phalanx_1, segment: [phalanx_1.O_1, phalanx_1.O_2], side: left,
          object_point: [25 mm, 20 mm], stiffness: 1e5 N/m, model: stick}
    c_2: {phalanx: phalanx_2, segment: [phalanx_2.O_2, phalanx_2.O_3], side: left,
          object_point: [42.3 mm, 47.9 mm], stiffness: 1e5 N/m, model: stick}
    c_3: {phalanx: phalanx_3, segment: [phalanx_3.O_3, phalanx_3.tip], side: left,
          object_point: [40.1 mm, 76 mm], stiffness: 1e5 N/m, model: stick}

  coordinates: [motor, theta_1, theta_2]
  phalanges: [phalanx_1, phalanx_2, phalanx_3]

mechanisms:
  stick:
    description: "stick contacts (the paper's isotropic object springs)"
  frictionless:
    description: "frictionless contacts: each object point slides along its phalanx"
    contacts:
      c_1: {model: frictionless}
      c_2: {model: frictionless}
      c_3: {model: frictionless}

sweep:
  start: 0 deg
  stop: 110 deg
  points: 111

qsm:
  steps: [1 deg, 0.1 deg]
