# A third scenario of the uav3 schema, written to check that the defaults transfer without retuning (issue 14):
# the reference heads east, then north-east; a long thin wall across it, a larger UAV crossing from the south, a
# small UAV coming head-on along the reference (a waypoint motion), and a square box at the end.
name: gauntlet
horizon: 20.0
dt: 0.001
agent: {x0: [0.0, 0.0], radius: 0.5}
reference:
  waypoints: [[0.0, 0.0, 0.0], [5.0, 5.0, 1.0], [10.0, 10.0, 0.5], [15.0, 14.0, 4.0], [20.0, 16.0, 9.0]]   # [t, x, y]
obstacles:
  - name: wall
    kind: static
    shape: {type: box, width: 3.0, height: 0.6}
    motion: {type: static, position: [5.2, 1.1]}
  - name: crosser
    kind: dynamic
    shape: {type: disk, radius: 0.8}
    motion: {type: drift_sine, start: [10.0, -7.5], velocity: [0.0, 0.8], amplitude: [0.6, 0.0],
             frequency: [0.25, 0.0], phase: [0.0, 0.0]}
  - name: oncoming
    kind: dynamic
    shape: {type: disk, radius: 0.4}
    motion: {type: waypoints, points: [[0.0, 19.0, 12.0], [9.0, 16.5, 8.0], [14.0, 13.6, 3.6], [20.0, 11.0, -1.0]]}
  - name: block
    kind: static
    shape: {type: box, width: 0.8, height: 0.8}
    motion: {type: static, position: [15.5, 7.2]}
