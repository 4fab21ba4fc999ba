# The paper's Eq. 29 (one input): f = [-x1 + x2^2/2, -0.6 x2^2], g = [0, 1.2]^T.
name: eq29
