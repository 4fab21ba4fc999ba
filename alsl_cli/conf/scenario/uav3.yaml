# The paper's Section IV: two moving UAVs (Eq. 30-31 in closed form) and a building.
name: uav3
horizon: 20.0
dt: 0.001
agent: {x0: [6.5, 3.0], radius: 0.5}
reference:
  waypoints: [[0.0, 6.5, 3.0], [4.0, 8.0, 5.916], [8.0, 10.6, 7.6], [11.0, 11.5, 9.5],
              [13.5, 9.4, 12.9], [16.0, 6.8, 15.73], [20.0, 4.6, 18.5]]   # [t, x, y]
obstacles:
  - name: uav1
    kind: dynamic
    family: uav   # the two UAVs are occurrences of one task: task 3 may recall online task 1
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [10.0, 3.0], velocity: [-0.5, 0.03], amplitude: [0.0, 3.0],
             frequency: [0.0, 0.3], phase: [0.0, 0.0]}
  - name: building
    kind: static
    shape: {type: box, width: 1.5, height: 2.5}
    motion: {type: static, position: [11.5, 9.5]}
  - name: uav2
    kind: dynamic
    family: uav
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [16.0, 13.5], velocity: [-0.6, 0.15], amplitude: [0.0, -1.5],
             frequency: [0.0, 0.4], phase: [0.0, 0.0]}
