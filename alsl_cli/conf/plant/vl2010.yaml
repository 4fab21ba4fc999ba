# Vamvoudakis & Lewis (Automatica 2010) benchmark; known optimum V* = x1^2/2 + x2^2 with Q = I, R = 1.
name: vl2010
