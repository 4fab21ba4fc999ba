# @package _global_
# Offline task task05: a dynamic encounter on a 6 s reference segment (planar UAV).
task:
  name: task05
  kind: dynamic
  horizon: 6.0
  dt: 0.002
  agent: {x0: [0.0, 0.0], radius: 0.5}
  reference:
    waypoints: [[0.000, 0.000, 0.000], [3.000, -0.469, 2.659], [6.000, -0.234, 5.349]]
  obstacle:
    name: uav
    kind: dynamic
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [-1.433, 3.808], velocity: [0.321, -0.383], amplitude: [1.532, 1.286], frequency: [0.3, 0.3], phase: [0.0, 0.0]}
  randomize: {speed_scale: [0.8, 1.2], phase: [0.0, 6.283185307179586], position_jitter: 0.3, initial_error: 0.2}
