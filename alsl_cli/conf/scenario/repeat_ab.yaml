# Repeated encounters A, B, A, B, A, B, A on a straight eastward reference at 1 m/s (issue 4 item 5, docs/RESULTS.md §5):
# A = a UAV crossing the path from the north at 0.6 m/s, B = a 1 m square box 0.8 m north of the path (off-centre:
# a box centred on the path holds a barrier-driven agent in a head-on deadlock). Every A (and every B)
# meets the agent in the same geometry, so an earlier occurrence is exactly the memory worth recalling; neither
# kind's geometry is in the offline bank.
name: repeat_ab
horizon: 37.0
dt: 0.001
agent: {x0: [0.0, 0.0], radius: 0.5}
reference:
  waypoints: [[0.0, 0.0, 0.0], [4.0, 4.0, 0.0], [8.0, 8.0, 0.0], [12.0, 12.0, 0.0], [16.0, 16.0, 0.0], [20.0, 20.0, 0.0], [24.0, 24.0, 0.0], [28.0, 28.0, 0.0], [32.0, 32.0, 0.0], [36.0, 36.0, 0.0], [37.0, 37.0, 0.0]]   # [t, x, y]
obstacles:
  - name: A1
    kind: dynamic
    family: A
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [4.0, 2.4], velocity: [0.0, -0.6]}
  - name: B1
    kind: static
    family: B
    shape: {type: box, width: 1.0, height: 1.0}
    motion: {type: static, position: [9.0, 0.8]}
  - name: A2
    kind: dynamic
    family: A
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [14.0, 8.4], velocity: [0.0, -0.6]}
  - name: B2
    kind: static
    family: B
    shape: {type: box, width: 1.0, height: 1.0}
    motion: {type: static, position: [19.0, 0.8]}
  - name: A3
    kind: dynamic
    family: A
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [24.0, 14.4], velocity: [0.0, -0.6]}
  - name: B3
    kind: static
    family: B
    shape: {type: box, width: 1.0, height: 1.0}
    motion: {type: static, position: [29.0, 0.8]}
  - name: A4
    kind: dynamic
    family: A
    shape: {type: disk, radius: 0.5}
    motion: {type: drift_sine, start: [34.0, 20.4], velocity: [0.0, -0.6]}
