# The paper's cost: Q = 1, R = 1.5 (scalars mean times the identity).
name: paper
Q: 1.0
R: 1.5
