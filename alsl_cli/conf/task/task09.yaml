# @package _global_
# Offline task task09: a static encounter on a 6 s reference segment (planar UAV).
task:
  name: task09
  kind: static
  horizon: 6.0
  dt: 0.002
  agent: {x0: [0.0, 0.0], radius: 0.5}
  reference:
    waypoints: [[0.000, 0.000, 0.000], [3.000, -0.923, 2.537], [6.000, -1.392, 5.196]]
  obstacle:
    name: building
    kind: static
    shape: {type: box, width: 2.0, height: 1.5}
    motion: {type: static, position: [-1.205, 2.435]}
  randomize: {speed_scale: [0.8, 1.2], phase: [0.0, 6.283185307179586], position_jitter: 0.3, initial_error: 0.2}
