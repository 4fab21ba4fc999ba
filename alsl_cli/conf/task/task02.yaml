# @package _global_
# Offline task task02: a dynamic encounter on a 6 s reference segment (planar UAV).
task:
  name: task02
  kind: dynamic
  horizon: 6.0
  dt: 0.002
  agent: {x0: [0.0, 0.0], radius: 0.5}
  reference:
    waypoints: [[0.000, 0.000, 0.000], [3.000, 0.000, 2.700], [6.000, 0.469, 5.359]]
  obstacle:
    name: uav
    kind: dynamic
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [1.800, 2.700], velocity: [-0.600, 0.000], amplitude: [-0.000, -0.800], frequency: [0.4, 0.4], phase: [0.0, 0.0]}
  randomize: {speed_scale: [0.8, 1.2], phase: [0.0, 6.283185307179586], position_jitter: 0.3, initial_error: 0.2}
