# x' = A x + B u; validated against scipy.linalg.solve_continuous_are.
name: linear
A: [[0.0, 1.0], [-1.0, -2.0]]
B: [[0.0], [1.0]]
