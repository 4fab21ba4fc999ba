# @package _global_
# Offline task task08: a static encounter on a 6 s reference segment (planar UAV).
task:
  name: task08
  kind: static
  horizon: 6.0
  dt: 0.002
  agent: {x0: [0.0, 0.0], radius: 0.5}
  reference:
    waypoints: [[0.000, 0.000, 0.000], [3.000, 1.350, 2.338], [6.000, 2.273, 4.875]]
  obstacle:
    name: building
    kind: static
    shape: {type: box, width: 1.5, height: 2.5}
    motion: {type: static, position: [1.090, 2.488]}
  randomize: {speed_scale: [0.8, 1.2], phase: [0.0, 6.283185307179586], position_jitter: 0.3, initial_error: 0.2}
