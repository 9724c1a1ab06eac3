plant:
  ros__parameters:
    mass: 1.0
    initial_position: [-7.0, -2.0, 0.0]
    expect_torque: false
    duration: 3.0
translational_controller:
  ros__parameters:
    mass: 1.0
    k_q: 7.0
trajectory_manager:
  ros__parameters:
    law: field
    segments: [start, blob]
    start: {shape: circle, center: [-7.0, -5.0], radius: 2.5, switch: time, duration: 1.0}
    blob:  {shape: expression, expression: "(x+7)**2 + 2*(y+5)**2 - 9"}
