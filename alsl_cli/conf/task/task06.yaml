# @package _global_
# Offline task task06: a dynamic encounter on a 6 s reference segment (planar UAV).
task:
  name: task06
  kind: dynamic
  horizon: 6.0
  dt: 0.002
  agent: {x0: [0.0, 0.0], radius: 0.5}
  reference:
    waypoints: [[0.000, 0.000, 0.000], [3.000, 0.699, 2.608], [6.000, 0.463, 5.298]]
  obstacle:
    name: uav
    kind: dynamic
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [2.582, 3.113], velocity: [-0.628, -0.168], amplitude: [0.311, -1.159], frequency: [0.35, 0.35], phase: [0.0, 0.0]}
  randomize: {speed_scale: [0.8, 1.2], phase: [0.0, 6.283185307179586], position_jitter: 0.3, initial_error: 0.2}
