# The ten offline tasks: seven dynamic-UAV and three static-box encounters.
name: default
tasks: [task01, task02, task03, task04, task05, task06, task07, task08, task09, task10]
shrinkage: null      # Ledoit-Wolf intensity when null
fisher: raw          # raw (Eq. 21) | normalised (each state's sigma over (1 + |sigma|^2)^(1/2): no handful of
                     # states pins a weight; the run's own tasks use the bank's form)
frozen_test: true    # cost of each task's mean weights frozen vs the init frozen vs learning from the init
frozen_episodes: 8   # randomised episodes of the task, the same for the three
overwrite: false     # build-task-bank: true replaces a complete bank.h5 built with another config (else exit 2)
