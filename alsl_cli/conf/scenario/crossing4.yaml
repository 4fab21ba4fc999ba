# A second scenario of the uav3 schema, for checking that the defaults transfer without retuning:
# another reference (south-east to north-west, then north), two UAVs crossing at other angles, two boxes.
name: crossing4
horizon: 20.0
dt: 0.001
agent: {x0: [14.0, 2.0], radius: 0.5}
reference:
  waypoints: [[0.0, 14.0, 2.0], [4.0, 12.0, 4.5], [8.0, 9.0, 6.0], [12.0, 6.5, 8.5],
              [16.0, 5.5, 12.0], [20.0, 6.5, 16.0]]   # [t, x, y]
obstacles:
  - name: uav_east
    kind: dynamic
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [9.06, 2.88], velocity: [0.45, 0.25], amplitude: [0.0, 1.0],
             frequency: [0.0, 0.35], phase: [0.0, 0.5]}
  - name: tower
    kind: static
    shape: {type: box, width: 1.2, height: 1.8}
    motion: {type: static, position: [9.3, 6.6]}
  - name: uav_south
    kind: dynamic
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [5.3, 17.85], velocity: [0.1, -0.5], amplitude: [1.2, 0.0],
             frequency: [0.3, 0.0], phase: [0.0, 0.0]}
  - name: depot
    kind: static
    shape: {type: box, width: 2.0, height: 1.0}
    motion: {type: static, position: [5.2, 12.4]}
