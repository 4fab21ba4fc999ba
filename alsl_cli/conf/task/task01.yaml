# @package _global_
# Offline task task01: a dynamic encounter on a 6 s reference segment (planar UAV).
task:
  name: task01
  kind: dynamic
  horizon: 6.0
  dt: 0.002
  agent: {x0: [0.0, 0.0], radius: 0.5}
  reference:
    waypoints: [[0.000, 0.000, 0.000], [3.000, 1.350, 2.338], [6.000, 2.049, 4.946]]
  obstacle:
    name: uav
    kind: dynamic
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [2.175, 3.767], velocity: [-0.275, -0.476], amplitude: [1.299, -0.750], frequency: [0.3, 0.3], phase: [0.0, 0.0]}
  randomize: {speed_scale: [0.8, 1.2], phase: [0.0, 6.283185307179586], position_jitter: 0.3, initial_error: 0.2}
