# The keys every method has, at alsl's settings; each method file composes this and states what it changes.
# (Files starting with `_` are building blocks, not options of the group.)
name: ???
critic_rate: 1.0     # alpha_V (the paper's 1e-3 is for its own normalisation; docs/THEORY.md §5)
actor_rate: 10.0     # alpha_u
lam: 0.1             # lambda of the consolidation term
m_sel: 2             # M_sel
consolidation: selected   # selected (Eq. 17) | all | random | exact | other | none
pool: all            # the memory pool: all | offline (the bank only) | online (the run's finished tasks only)
recall: pull         # pull (Eq. 22) | start (restart the critic at the recalled weights) | both
semi_implicit: true
hjb_threshold: 0.1   # delta_{i,HJB}
controller: learned  # learned (the actor) | nominal (u = u_ff - K e)
nominal_gain: 2.0    # K
shield: false        # the CBF-QP filter on the control
cbf_gamma: 2.0
cbf_margin: 0.1      # metres added to the agent radius in the filter's safe sets
