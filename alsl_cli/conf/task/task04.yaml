# @package _global_
# Offline task task04: a dynamic encounter on a 6 s reference segment (planar UAV).
task:
  name: task04
  kind: dynamic
  horizon: 6.0
  dt: 0.002
  agent: {x0: [0.0, 0.0], radius: 0.5}
  reference:
    waypoints: [[0.000, 0.000, 0.000], [3.000, 1.909, 1.909], [6.000, 3.818, 3.818]]
  obstacle:
    name: uav
    kind: dynamic
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [3.938, 2.453], velocity: [-0.676, -0.181], amplitude: [0.129, -0.483], frequency: [0.4, 0.4], phase: [0.0, 0.0]}
  randomize: {speed_scale: [0.8, 1.2], phase: [0.0, 6.283185307179586], position_jitter: 0.3, initial_error: 0.2}
